"""``python -m benchmarks``: the command line of :mod:`benchmarks.study`."""
import sys

from .study import main

sys.exit(main())
