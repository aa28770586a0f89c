"""`python -m sitl.montecarlo`: same as `attctl montecarlo`."""

import sys

from sitl.montecarlo.cli import main

if __name__ == "__main__":
    sys.exit(main())
