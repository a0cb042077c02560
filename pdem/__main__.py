"""``python -m pdem``: see pdem.app.cli."""
import os
import sys

# One rank per core: a multi-threaded BLAS or OpenMP pool in every MPI rank oversubscribes the
# cores (measured: on 2 ranks of a 2-core machine, OpenBLAS threads took the diagnostics from
# 0.1 % to 14 % of the step). Set before NumPy loads; a user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pdem.app.cli import main  # noqa: E402

sys.exit(main())
