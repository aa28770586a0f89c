"""`python -m attctl.telemetry`: the same as `attctl telemetry`."""

import sys

from attctl.telemetry.cli import main

sys.exit(main())
