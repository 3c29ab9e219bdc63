"""python -m benchmarks: every registered section (simulator, dataset builder, VAE, closed loop, methods)."""
import sys

from . import __doc__ as DOC
from . import learning, sim  # noqa: F401  (importing them registers their sections)
from .core import main

if __name__ == "__main__":
    sys.exit(main(description=DOC))
