"""``python -m micro_platform_control.cli`` = the ``micro-platform`` console script."""

import sys

from micro_platform_control.cli import main

sys.exit(main())
