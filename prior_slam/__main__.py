import sys

from prior_slam.cli import main

sys.exit(main())
