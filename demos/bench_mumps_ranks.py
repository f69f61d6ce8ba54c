"""Benchmark: the MUMPS LDL^T factorization and back-substitution of one planar DEA tangent
on 1 and on 2 ranks -- the part of the design loop that does not get faster with ranks.

Builds a scene (default: the full 40x40 optimization scene, on its in-plane subspace),
assembles the tangent of the static solver at the scene's reference state and, for the
right-hand-side formats ICNTL(20) = (PETSc's choice, 0 centralized, 10 distributed),
times one factorization and the mean of 50 back-substitutions of a random right-hand
side.  Run it once per rank count and compare::

    python demos/bench_mumps_ranks.py
    mpiexec -n 2 python demos/bench_mumps_ranks.py
    python demos/bench_mumps_ranks.py --scene planar_dea.toml --divisions 80

Measured (2026-12-24, one idle 2-core machine, 40x40: 20,172 unknowns): factorization
54-63 ms on 1 rank and 54-57 ms on 2, a back-substitution 3.0-3.7 ms on 1 and 4.1-4.3 ms
on 2 whatever ICNTL(20) (PETSc passes distributed right-hand sides and solutions, ICNTL(20) =
10 and ICNTL(21) = 1, on 2 ranks already); the tangent action, a cell loop, takes
8.4 ms on 1 rank and 4.3 on 2.  So at this size every Krylov iteration of the design
loop has a serial part of at least its back-substitution (docs/performance.md).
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
    from dea_fenicsx.solve import problem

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
    K = problem.static_solver(setup).tangent()
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        print(f"{args.scene}: {K.getSize()[0]} unknowns, {comm.size} rank(s)")
    for icntl20 in (None, 0, 10):
        ksp = PETSc.KSP().create(K.getComm())
        ksp.setOperators(K, K)
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        pc.setFactorSetUpSolverType()
        F = pc.getFactorMatrix()
        if icntl20 is not None:
            F.setMumpsIcntl(20, icntl20)
        comm.Barrier()
        t = time.perf_counter()
        ksp.setUp()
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
        if comm.rank == 0:
            asked = "PETSc's" if icntl20 is None else str(icntl20)
            print(f"  ICNTL(20) {asked:>6} -> {F.getMumpsIcntl(20)}, ICNTL(21) "
                  f"{F.getMumpsIcntl(21)}: factorization {t_factor * 1e3:7.1f} ms, "
                  f"back-substitution {t_solve * 1e3:6.2f} ms")
        for obj in (ksp, b, x):
            obj.destroy()


if __name__ == "__main__":
    main()
