"""The ``maglev-opt`` command line: ``main`` and one module per sub-command (each has ``add_parser``)."""

import os

# The matrices are 3-30 states: OpenBLAS's threads only contend with the pool's workers (one per core), and make the
# rounding, so an optimizer's path, depend on the thread count. Set before numpy loads; a user's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["main"]
