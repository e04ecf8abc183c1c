import sys

from planner.node import main

sys.exit(main())
