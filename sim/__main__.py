import sys

from sim.node import main

sys.exit(main())
