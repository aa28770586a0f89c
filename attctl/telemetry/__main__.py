"""`python -m attctl.telemetry`: the same as `attctl telemetry`."""

import sys

from attctl.telemetry.tool.cli import main

sys.exit(main())
