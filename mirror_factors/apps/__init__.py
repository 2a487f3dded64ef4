"""Applications on the library: command line, report, simulation study, demo, data.

Importing this package (the command line does, first) sets BLAS to one thread unless the
user chose otherwise: the calibration's linear algebra is small matrices in bulk, where
OpenBLAS worker threads only spin (on 2 cores they took 0.5 s of CPU from a 0.7 s
calibration). It must happen before numpy loads BLAS; ``mirror_factors.core`` and
``mirror_factors.calibration`` used as a library leave the setting alone.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
