"""``python -m hil.hub``: kept for scripts written against the old layout; the hub is
:mod:`trms_rt.emulator.hub` (``trms-rt hub``)."""

import sys

from trms_rt.emulator.hub import LOOPBACK, free_port, main, make_hub  # noqa: F401  (the old names)

if __name__ == "__main__":
    sys.exit(main())
