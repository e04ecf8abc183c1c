import sys

from patrol.runtime.radio.node import main

sys.exit(main())
