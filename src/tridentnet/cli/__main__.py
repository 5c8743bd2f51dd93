"""``python -m tridentnet.cli``."""

import sys

from tridentnet.cli import main

sys.exit(main())
