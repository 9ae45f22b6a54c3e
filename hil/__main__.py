"""``python -m hil``: kept for scripts written against the old layout; the same as ``trms-rt emulate``."""

import sys

from trms_rt.cli import main

sys.exit(main(["emulate", *sys.argv[1:]]))
