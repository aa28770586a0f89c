"""`python -m sitl`: the plant emulator, same as `attctl sitl`."""

import sys

from sitl.cli import main

if __name__ == "__main__":
    sys.exit(main())
