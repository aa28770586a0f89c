import sys

from attctl.cli import main

sys.exit(main())
