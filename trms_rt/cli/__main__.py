"""``python -m trms_rt.cli``: the same as ``trms-rt``."""

import sys

from trms_rt.cli import main

sys.exit(main())
