"""``python -m cavshield``: the same as the ``cavshield`` console script."""

import sys

from cavshield.cli import main

sys.exit(main())
