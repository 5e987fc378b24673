"""The command line (console script ``roa``): one module per command; only this package prints.

Small dense linear algebra (characteristic roots, Floquet multipliers) is slower with
multi-threaded OpenBLAS on a busy 2-core machine than with one thread, and the engine's own
parallelism is numba's; so the CLI asks for one BLAS thread unless the user set otherwise.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
