"""pcle: robot-assisted pCLE scanning of the retina (hybrid control, auto-focus, simulation)."""

import os as _os

__version__ = "0.1.0"

# One BLAS thread unless the user asks otherwise (set before NumPy loads OpenBLAS): pcle's linear
# algebra is 3-vectors and 5 x 5 matrices, where BLAS threads never help, and their spin-waiting
# after each call cost a short `pcle run` a quarter of a second of CPU (1.65 against 1.40 s,
# issue 15); with one thread the small products are also the same on every machine.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
del _var
