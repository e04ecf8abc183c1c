import sys

from onboard.node import main

sys.exit(main())
