import sys

from live.node import main

sys.exit(main())
