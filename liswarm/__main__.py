import sys

from liswarm.cli import main

sys.exit(main())
