"""exoserve: robot model and natural-stiffness planner of a pneumatic-muscle exoskeleton arm."""

import os as _os

__version__ = "0.1.0"

# One BLAS thread. Every matrix here is 3x3 to 4x8 (or a batch of them): a second OpenBLAS
# thread does no useful work, yet it spins on the other core after each call. Measured on 2
# cores (bench/bench_responsive.py): a 2000-point trajectory took 5.4 s instead of 2.0 s, and
# /v1/health's p99 under that load was 6.5 ms instead of 1.9 ms. It must be set before NumPy
# is first imported, hence here; a value already in the environment wins.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")
