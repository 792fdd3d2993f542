"""``python -m benchmarks.study``."""

import sys

from ._cli import main

sys.exit(main())
