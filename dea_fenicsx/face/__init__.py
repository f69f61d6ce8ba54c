"""Face: the ``dea-fenicsx`` command line (``cli``), result directories (``outdir``: manifest,
lock, checkpoints), the output writer (``writer``), figures (``figures``, pyvista; the RSSR
mechanism's in ``figures_mechanism``) and the comparison of two results (``crosscheck``).
"""

import os as _os

# The service runs BLAS (MUMPS's dense kernels, NumPy) single-threaded unless the caller
# says otherwise: its parallelism is MPI ranks, and on a loaded 2-core machine the
# default threads made the main job 6x slower (239 s against 37 s) and its last digits
# vary from run to run.  Set here, before the CLI module loads NumPy or PETSc.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")
