from trms_rt.cli import main
import sys

sys.exit(main())
