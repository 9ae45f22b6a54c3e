"""``python -m hil``: run the emulated TRMS I/O node on the configured bus (same as ``trms-rt emulate``)."""

import sys

from trms_rt.cli import main

sys.exit(main(["emulate", *sys.argv[1:]]))
