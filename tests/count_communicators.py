"""A pytest plugin that counts the MPI communicators a test session leaves free.

After every test (and Python's cycle collection) it duplicates ``MPI.COMM_SELF`` until
the MPI library refuses, frees the duplicates, and appends ``<free> <test id>`` to the
file ``$COUNT_COMMUNICATORS_OUT`` (default ``communicators.txt``).  MPICH gives a process
2,046; a session that leaks them aborts when they run out (see docs/performance.md, "The
ESL loops").  Run, e.g. the test files up to ``test_sweep.py`` in the suite's order::

    PYTHONPATH=.:tests OMP_NUM_THREADS=1 python -m pytest -q -p no:cacheprovider \\
        -p count_communicators $(ls tests/test_*.py | sort | awk '$0<="tests/test_sweep.py"')
    sort -n communicators.txt | head -1      # the fewest left, and after which test
"""

from __future__ import annotations

import gc
import os


def free_communicators(limit: int = 100_000) -> int:
    """How many more communicators this process can create now."""
    from mpi4py import MPI

    made = []
    try:
        while len(made) < limit:
            made.append(MPI.COMM_SELF.Dup())
    except MPI.Exception:
        pass
    for c in made:
        c.Free()
    return len(made)


def pytest_runtest_logfinish(nodeid, location):
    gc.collect()
    with open(os.environ.get("COUNT_COMMUNICATORS_OUT", "communicators.txt"), "a") as f:
        f.write(f"{free_communicators()} {nodeid}\n")
