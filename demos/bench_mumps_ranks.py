"""Benchmark: the MUMPS LDL^T factorization and back-substitution of one planar DEA tangent
on 1 and on 2 ranks, of the whole matrix against its free rows alone.

Builds a scene (default: the full 40x40 optimization scene, on its in-plane subspace),
assembles the tangent of the static solver at the scene's reference state and, for the
whole constrained matrix (``linsolve.FREE_ROWS = False``: MUMPS on every row, the
Dirichlet and frozen out-of-plane rows included) and for its free block
(``linsolve.FreeRowsCholesky``, the default), times one factorization (with its analysis)
and the mean of 50 back-substitutions of a random right-hand side.  Run it once per rank
count and compare::

    python demos/bench_mumps_ranks.py
    mpiexec -n 2 python demos/bench_mumps_ranks.py
    python demos/bench_mumps_ranks.py --scene planar_dea.toml --divisions 80

Measured (2026-12-24, idle 2-core machine, ``--scene planar_dea.toml``): at 40x40 (20,172
unknowns, 11,119 free) the back-substitution takes 3.57 ms (1 rank) and 4.24 ms (2 ranks)
with the whole matrix, 1.49 and 1.01 ms with the free rows; the factorization 63.7 and
56.2 ms against 50.0 and 42.4 ms.  At 80x80 (78,732 unknowns, 44,639 free):
back-substitution 22.8 / 20.2 ms against 15.5 / 8.6 ms, factorization 364 / 257 ms against
323 / 224 ms.  MUMPS makes each fixed row (whose only nonzero is its diagonal) a root of
its own in the elimination forest, and those roots cost more than the rest of the solve: a
diagonal matrix of 78,732 rows takes 13.8 ms to solve on 1 rank and 27 ms on 2
(docs/performance.md, "MPI: MUMPS on the free rows alone").
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401  (must precede dolfinx)

from mpi4py import MPI
from petsc4py import PETSc

SCENES = Path(__file__).parent / "scenes"


def main() -> None:
    from dea_fenicsx.base import scene
    from dea_fenicsx.solve import linsolve, problem

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="planar_dea_optimize_full.toml",
                    help="a scene file of demos/scenes")
    ap.add_argument("--divisions", type=int, default=None,
                    help="override geometry.divisions (n x n)")
    ap.add_argument("--solves", type=int, default=50, help="back-substitutions timed")
    args = ap.parse_args()
    raw = tomllib.loads((SCENES / args.scene).read_text())
    if args.divisions:
        raw["geometry"]["divisions"] = [args.divisions, args.divisions]
    setup = problem.build(scene.validate(raw))
    solver = problem.static_solver(setup)
    K = solver.tangent()
    comm = MPI.COMM_WORLD
    n_free = K.getSize()[0] - comm.allreduce(len(solver.bc_global))
    if comm.rank == 0:
        print(f"{args.scene}: {K.getSize()[0]} unknowns, {n_free} free, {comm.size} rank(s)")
    for free_rows in (False, True):
        linsolve.FREE_ROWS = free_rows
        ksp = PETSc.KSP().create(K.getComm())
        ksp.setType("preonly")
        linsolve.direct_solver(ksp, K, solver.bc_global, comm.size)
        ksp.setOperators(K, K)
        comm.Barrier()
        t = time.perf_counter()
        ksp.setUp()
        comm.Barrier()
        t_factor = time.perf_counter() - t
        b = K.createVecRight()
        b.setRandom()
        x = b.duplicate()
        ksp.solve(b, x)
        comm.Barrier()
        t = time.perf_counter()
        for _ in range(args.solves):
            ksp.solve(b, x)
        comm.Barrier()
        t_solve = (time.perf_counter() - t) / args.solves
        negative = linsolve.negative_pivots(ksp.getPC())
        if comm.rank == 0:
            label = "free rows" if free_rows else "whole matrix"
            print(f"  {label:12s}: factorization {t_factor * 1e3:7.1f} ms, "
                  f"back-substitution {t_solve * 1e3:6.2f} ms, negative pivots {negative}")
        for obj in (ksp, b, x):
            obj.destroy()


if __name__ == "__main__":
    main()
