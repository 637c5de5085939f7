"""``python -m benchmarks``: the whole benchmark suite (see :mod:`benchmarks.suite`)."""

import sys

from .suite import main

sys.exit(main())
