"""`python -m app` runs the hmcl console script."""

import sys

from app.cli import main

sys.exit(main())
