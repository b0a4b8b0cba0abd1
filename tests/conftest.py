"""Test-session setup.

The arch solvers do many small dense solves; a multi-threaded BLAS spends more time
synchronising threads than computing on them (3-25x slower under load, measured by the
nonlinear solver's bench). Pin BLAS to one thread before numpy is imported anywhere.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
