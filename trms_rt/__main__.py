import sys

from trms_rt.cli import main

sys.exit(main())
