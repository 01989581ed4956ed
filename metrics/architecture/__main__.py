"""`python -m metrics.architecture` (metrics.architecture.cli)."""

import sys

from metrics.architecture.cli import main

sys.exit(main())
