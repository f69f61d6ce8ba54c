"""Linear-solver choices of the Newton solver: the PETSc options of its MUMPS factorization.

:func:`solver_options` returns the PETSc options (without prefix) that
:class:`solve.newton.NewtonSolver` sets for its SNES's KSP: ``preonly`` + MUMPS
:math:`LDL^T` (``pc_type cholesky``) at every Newton iteration -- the exact Newton step,
quadratic convergence, and the inertia of each factorized tangent (INFOG(12)) that the
acceptance test needs.  With the default :data:`settings` the options are exactly the
historical ones.  The MUMPS controls themselves are set on the factor matrix by
:func:`configure_factor` (NewtonSolver clears its prefixed options before MUMPS would read
them).

What MUMPS factorizes is the free block of the constrained tangent alone
(:class:`FreeRowsCholesky`, :func:`direct_solver`; switch :data:`FREE_ROWS`): the
Dirichlet rows, and on the in-plane subspace the frozen out-of-plane unknowns (5 of 12 per
vertex), are decoupled rows with a positive diagonal, solved by a division.  The answer is
the same (the whole matrix's to round-off), the inertia too; the back-substitutions are
1.5-2.4 times faster on one rank and 2.3-4.2 times faster on two, where MUMPS spent more on
the fixed rows than on the rest (see the class).

MUMPS settings: the ordering ``mat_mumps_icntl_7`` (``"metis"``, ``"pord"``, ``"amd"``,
``"amf"``, ``"scotch"``, ``"qamd"``, ``"auto"``), parallel analysis with ParMETIS or
PT-Scotch on more than one process (``icntl_28 = 2``, ``icntl_29``), block low-rank
factorization (``icntl_35 = 2``, ``cntl_7`` = its dropping tolerance) and the workspace
relaxation ``icntl_14`` [percent].  ``icntl_13 = 1`` is never set (it would make the
inertia that of the root only).

Measured on the planar DEA at 80x80 (78,732 unknowns, one core, see
``docs/performance.md``): the numerical factorization takes 1.9-2.2 s for 1.7-2.2e10 flops
whatever the ordering (METIS 1.85e10, PORD 1.74e10, AMF 1.78e10, AMD 2.18e10, SCOTCH
2.04e10), i.e. about 9 GFlop/s against 71 GFlop/s of a dense dgemm on the same core; BLR
saves < 15 % of the time there (the largest front has 1,692 rows) while the relative
residual of a solve grows from 2e-10 to 7e-7 (cntl_7 = 1e-10) or 8e-5 (1e-8), so it is off
by default.  At 160x160 (311,052 unknowns, fronts up to 2,904) BLR pays more: the CPU time
of two factorizations falls from 40 s to 23 s (cntl_7 = 1e-10, residual 1.5e-6) or 21 s
(1e-8, residual 2e-4); on the whole 80x80 analysis cntl_7 = 1e-10 kept the Newton
iterations, inertias and probes (1e-15) and saved 10 % of the factorization time.

With ``solver.newton = 'reuse'`` (the default) a factorization only preconditions GMRES on
the exact, matrix-free tangent, so an approximate one leaves the converged state: the scene
key ``solver.blr_tolerance`` (``LinearSolverSettings.blr_tolerance``, passed by
``NewtonOptions.linear``) compresses the kept factorization alone, the SNES's stay exact.
MUMPS compresses only the blocks of large fronts: below 40x40 it changes nothing, and the
in-plane subspace's factorizations are cheap next to the rest of the analysis (see
``docs/performance.md``, "Static analysis against size, and MPI").  A Krylov method
preconditioned by a lagged factorization (``snes_lag_preconditioner``) is *not* offered:
SNES then marks the preconditioner for reuse, so the refactorization of the acceptance test
(``converged_inertia``) is skipped and its inertia would be stale (measured: a different
stepping and 3x the run time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ORDERINGS = {"amd": 0, "amf": 2, "scotch": 3, "pord": 4, "metis": 5, "qamd": 6, "auto": 7}
PARALLEL_ORDERINGS = {"ptscotch": 1, "parmetis": 2}


@dataclass
class LinearSolverSettings:
    """What :func:`solver_options` builds when called without arguments.

    ``ordering`` one of ORDERINGS or None (MUMPS's own
    choice, ``icntl_7 = 7``); ``parallel_ordering`` one of PARALLEL_ORDERINGS or None;
    ``blr_tolerance`` > 0 switches BLR on (``cntl_7``); ``memory_relaxation`` [%]
    (``icntl_14``) or None.
    """

    ordering: str | None = None
    parallel_ordering: str | None = None
    blr_tolerance: float = 0.0
    memory_relaxation: int | None = None


settings = LinearSolverSettings()
"""The process-wide defaults (benchmarks change them before building a solver)."""


def mumps_options(n_unknowns: int | None = None, n_ranks: int = 1, ordering: str | None = None,
                  parallel_ordering: str | None = None, blr_tolerance: float = 0.0,
                  memory_relaxation: int | None = None) -> dict:
    """PETSc options (no prefix) of the MUMPS factorization.

    ``n_unknowns`` and ``n_ranks`` are accepted for size-dependent choices; none is made
    at present (the measured orderings differ by < 10 % in flops up to 306k unknowns).
    Raises ValueError for an unknown ordering or a negative tolerance.
    """
    opts = {"pc_factor_mat_solver_type": "mumps"}
    if ordering is not None:
        if ordering not in ORDERINGS:
            raise ValueError(f"unknown MUMPS ordering '{ordering}' (expected one of "
                             f"{sorted(ORDERINGS)})")
        opts["mat_mumps_icntl_7"] = ORDERINGS[ordering]
    if parallel_ordering is not None and n_ranks > 1:
        if parallel_ordering not in PARALLEL_ORDERINGS:
            raise ValueError(f"unknown parallel ordering '{parallel_ordering}' (expected one "
                             f"of {sorted(PARALLEL_ORDERINGS)})")
        opts["mat_mumps_icntl_28"] = 2
        opts["mat_mumps_icntl_29"] = PARALLEL_ORDERINGS[parallel_ordering]
    if blr_tolerance < 0:
        raise ValueError(f"BLR tolerance must be >= 0, got {blr_tolerance}")
    if blr_tolerance > 0:
        opts["mat_mumps_icntl_35"] = 2  # BLR factorization (and solve)
        opts["mat_mumps_cntl_7"] = blr_tolerance
    if memory_relaxation is not None:
        opts["mat_mumps_icntl_14"] = int(memory_relaxation)
    return opts


def solver_options(n_unknowns: int | None = None, n_ranks: int = 1,
                   config: LinearSolverSettings | None = None) -> dict:
    """PETSc options (no prefix) of the Newton solver's KSP and PC for ``config``
    (default: the module's :data:`settings`): ``preonly``, ``cholesky``, MUMPS and
    :func:`mumps_options`.  With the default settings these are exactly the historical
    options (``ksp_type preonly``, ``pc_type cholesky``, MUMPS with its own defaults)."""
    c = config or settings
    return {"ksp_type": "preonly", "pc_type": "cholesky",
            **mumps_options(n_unknowns, n_ranks, c.ordering, c.parallel_ordering,
                            c.blr_tolerance, c.memory_relaxation)}


def configure_factor(ksp, K, n_ranks: int = 1, config: LinearSolverSettings | None = None) -> None:
    """Set the MUMPS controls of :func:`mumps_options` on the factor matrix of ``ksp``'s PC.

    The options database cannot carry them: :class:`NewtonSolver` removes its prefixed
    options right after ``setFromOptions``, before the first factorization, which is when
    MUMPS reads its ``mat_mumps_*`` options.  So with non-default settings the factor matrix
    is created here (``PCFactorSetUpMatSolverType`` on the operator ``K``) and its
    ICNTL/CNTL are set directly (MUMPS applies them at its initialisation).  With the
    default settings nothing is done.
    """
    if not mumps_controls(n_ranks, config):
        return
    ksp.setOperators(K, K)
    set_controls(ksp.getPC(), n_ranks, config)


def mumps_controls(n_ranks: int = 1, config: LinearSolverSettings | None = None) -> dict:
    """The ``mat_mumps_*`` entries of :func:`mumps_options` for ``config`` (empty with the
    default settings)."""
    c = config or settings
    opts = mumps_options(None, n_ranks, c.ordering, c.parallel_ordering, c.blr_tolerance,
                         c.memory_relaxation)
    return {k: v for k, v in opts.items() if k.startswith("mat_mumps_")}


def set_controls(pc, n_ranks: int = 1, config: LinearSolverSettings | None = None) -> None:
    """Set :func:`mumps_controls` on the factor matrix of ``pc`` (whose operators are set,
    before its first factorization); nothing with the default settings."""
    controls = mumps_controls(n_ranks, config)
    if not controls:
        return
    pc.setFactorSetUpSolverType()
    F = pc.getFactorMatrix()
    for key, val in controls.items():
        kind, idx = key.split("_")[-2], int(key.split("_")[-1])
        if kind == "icntl":
            F.setMumpsIcntl(idx, int(val))
        else:
            F.setMumpsCntl(idx, float(val))



# -- the factorization of the free rows -------------------------------------------------------
FREE_ROWS = True
"""Factorize only the free block of a constrained tangent (:class:`FreeRowsCholesky`);
False: MUMPS on the whole matrix, Dirichlet rows included (the former solver)."""

FREE_ROWS_MIN_FRACTION = 0.1
"""... and only where the fixed rows are at least this fraction of the matrix: the free
block is a copy of most of the matrix, extracted at every factorization, which pays where
many rows are fixed (the in-plane subspace: 43 % at 80x80) and not where few are (the RSSR
coupler: its full run took 71.9 s and 969 MB against 66.7 s and 833 MB with the whole
matrix)."""


class FreeRowsCholesky:
    r"""PETSc python PC: :math:`LDL^T` (MUMPS) of the free block of a constrained matrix.

    The solvers' tangent :math:`K` has its Dirichlet rows and columns zeroed but for a
    positive diagonal :math:`d` (``zeroRowsColumns``; on the in-plane subspace the frozen
    out-of-plane unknowns too: 5 of 12 per vertex).  So, with :math:`f` the free and
    :math:`c` the fixed rows,

    .. math::  K = \begin{pmatrix} K_{ff} & 0 \\ 0 & D \end{pmatrix},\qquad
               x_f = K_{ff}^{-1} b_f,\quad x_c = b_c / d_c,

    and by Sylvester the inertia of :math:`K` is that of :math:`K_{ff}` plus the
    negative entries of :math:`d` (none for the solvers' :math:`d` = ``bc_scale`` > 0).
    The result is the solve of :math:`K` itself; only :math:`K_{ff}` goes to MUMPS, which
    otherwise treats each fixed row as a root of its own elimination forest, at a cost
    above that of the rest of a back-substitution.  Measured on the planar DEA's tangent
    (``demos/bench_mumps_ranks.py``): at 80x80 (78,732 unknowns, 44,639 free) a
    back-substitution 22.8 -> 15.5 ms on 1 rank and 20.2 -> 8.6 ms on 2, a factorization
    364 -> 323 ms and 257 -> 224 ms; at 40x40 the back-substitution 3.57 -> 1.49 ms
    (1 rank) and 4.24 -> 1.01 ms (2 ranks).

    ``fixed``: the owned global row indices of the fixed rows (the same set at every
    setup); ``config``: the MUMPS controls (:func:`set_controls`).
    """

    def __init__(self, fixed: np.ndarray, config: LinearSolverSettings | None = None):
        self.fixed = np.unique(np.asarray(fixed, dtype=np.int64))
        self.config = config
        self.ksp = None  # the inner KSP: preonly + MUMPS Cholesky on K_ff
        self.K_ff = self.is_free = self.scatter = self.b_f = self.x_f = None

    def setUp(self, pc) -> None:
        from petsc4py import PETSc

        _, P = pc.getOperators()
        comm = P.getComm()
        if self.ksp is None:
            lo, hi = P.getOwnershipRange()
            free = np.setdiff1d(np.arange(lo, hi, dtype=np.int64), self.fixed)
            self.is_free = PETSc.IS().createGeneral(free.astype(PETSc.IntType), comm=comm)
            self.fixed_local = (self.fixed - lo).astype(np.int32)
        self.K_ff = P.createSubMatrix(self.is_free, self.is_free, submat=self.K_ff)
        d = P.getDiagonal()
        self.d_fixed = d.array_r[self.fixed_local].copy()
        self.negative_fixed = int(comm.tompi4py().allreduce(int(np.sum(self.d_fixed < 0))))
        if self.ksp is None:
            ksp = PETSc.KSP().create(comm)
            ksp.setType("preonly")
            inner = ksp.getPC()
            inner.setType("cholesky")
            inner.setFactorSolverType("mumps")
            ksp.setOperators(self.K_ff, self.K_ff)
            set_controls(inner, comm.getSize(), self.config)
            self.ksp = ksp
            self.b_f, self.x_f = self.K_ff.createVecRight(), self.K_ff.createVecRight()
            self.scatter = PETSc.Scatter().create(d, self.is_free, self.b_f, None)
        d.destroy()
        self.ksp.setOperators(self.K_ff, self.K_ff)
        self.ksp.setUp()
        # a failed factorization fails the outer PC (the KSP says so), a good one clears it
        pc.setFailedReason(self.ksp.getPC().getFailedReason())

    def apply(self, pc, b, x) -> None:
        from petsc4py import PETSc

        insert, fwd = PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD
        self.scatter.scatter(b, self.b_f, insert, fwd)
        self.ksp.solve(self.b_f, self.x_f)
        self.scatter.scatter(self.x_f, x, insert, PETSc.ScatterMode.REVERSE)
        x.array[self.fixed_local] = b.array_r[self.fixed_local] / self.d_fixed

    def factor(self):
        """The MUMPS factor matrix of :math:`K_{ff}` (for its INFOG/RINFOG)."""
        return self.ksp.getPC().getFactorMatrix()

    def destroy(self, pc=None) -> None:
        for obj in (self.ksp, self.K_ff, self.b_f, self.x_f, self.scatter, self.is_free):
            if obj is not None:
                obj.destroy()
        self.ksp = self.K_ff = self.is_free = self.scatter = self.b_f = self.x_f = None


def direct_solver(ksp, K, fixed: np.ndarray, n_ranks: int = 1,
                  config: LinearSolverSettings | None = None) -> None:
    """Make ``ksp``'s PC the MUMPS :math:`LDL^T` of the constrained matrix ``K``, with the
    MUMPS controls of ``config``: with :data:`FREE_ROWS` a :class:`FreeRowsCholesky` of its
    free rows (``fixed``: the owned global indices of its Dirichlet rows) if they are at
    least :data:`FREE_ROWS_MIN_FRACTION` of the rows, else Cholesky of the whole matrix
    (:func:`configure_factor`).  The KSP type is left as it is.  Collective."""
    pc = ksp.getPC()
    n_fixed = K.getComm().tompi4py().allreduce(len(fixed))
    if not FREE_ROWS or n_fixed < FREE_ROWS_MIN_FRACTION * K.getSize()[0]:
        pc.setType("cholesky")
        pc.setFactorSolverType("mumps")
        configure_factor(ksp, K, n_ranks, config)
        return
    pc.setType("python")
    pc.setPythonContext(FreeRowsCholesky(fixed, config))
    ksp.setOperators(K, K)


def factor_matrix(pc):
    """The MUMPS factor matrix behind ``pc`` (Cholesky, or :class:`FreeRowsCholesky`)."""
    if pc.getType() == "python":
        return pc.getPythonContext().factor()
    return pc.getFactorMatrix()


def negative_pivots(pc) -> int:
    """Negative eigenvalues of the matrix factorized by ``pc`` (Sylvester): MUMPS's
    INFOG(12), plus :class:`FreeRowsCholesky`'s negative fixed diagonal entries."""
    if pc.getType() == "python":
        ctx = pc.getPythonContext()
        return int(ctx.factor().getMumpsInfog(12)) + ctx.negative_fixed
    return int(pc.getFactorMatrix().getMumpsInfog(12))
