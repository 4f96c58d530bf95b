import sys

from graspstate.cli import main

sys.exit(main())
