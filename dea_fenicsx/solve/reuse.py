"""Newton-Krylov with a reused factorization: solves near a known state at back-solve cost.

In a design loop (and in the ESL problems, the load steps of a stage and the time steps
of a dynamic analysis) a sequence of nonlinear problems :math:`R_k(q) = 0` is solved whose
tangents change little from one to the next.  A MUMPS factorization costs tens of
back-solves (33 at 40x40 ANCF), and the tangent matrix assembly as much again, so
:class:`FactorReuse` keeps one factorization :math:`P = LDL^T` of a tangent
:math:`K(q_P)` and solves every Newton correction of the later problems by GMRES on the
current tangent, preconditioned by it (right preconditioning, so GMRES minimises the
true residual):

.. math::  K(q_k)\\,\\delta q = -R(q_k) \\quad\\text{by GMRES on } K(q_k)P^{-1},

with :math:`K(q_k)v` *matrix-free* -- the directional derivative of the residual form,
:math:`T^T\\,\\partial R_b/\\partial w[Tv]`, one vector assembly (``ufl.derivative`` of
the same residual with a function as direction; 8.6 ms against 193 ms for the matrix at
40x40).

Inner tolerances: Eisenstat-Walker's :math:`\\eta_k = 0.9(\\|R_k\\|/\\|R_{k-1}\\|)^2`
(1e-2 for the first correction), an inexact Newton method whose outer iteration keeps
its rate up to the inner accuracy; the correction expected to reach the residual
tolerance :math:`\\tau` is solved to :math:`10^{-4}\\tau/\\|R_k\\|` (:data:`LAND`,
:func:`forcing`), so the state lands as far below the tolerance as a full Newton step.
A solve with an objective goal (a dual-weighted residual bound, ``goal`` of
:meth:`FactorReuse.solve`) stops at the goal instead, and its last correction is solved
only to what the goal still needs (``ReuseOptions.goal_eta``).

When to factorize anew (:meth:`FactorReuse.end_problem`): when the last problem's Krylov
iterations exceed the running average cost per problem of the factorization's cycle,
the factorization counted as ``factor_cost`` iterations; also when a Krylov solve fails
(then at once, at the current iterate).  The decisions count iterations, not seconds,
and GMRES orthogonalizes by modified Gram-Schmidt, so a run gives the same answers
every time; :meth:`FactorReuse.snapshot` / :meth:`FactorReuse.restore` carry the
factorization through a checkpoint.

Stability (the inertia of the tangent, see :mod:`base.stepping`).  Every factorization
gives the exact number of negative eigenvalues of :math:`K(q_P)` (MUMPS INFOG(12)).
Between factorizations, :math:`K(q) = P + (K(q) - P)` keeps the inertia of :math:`P` as
long as :math:`P + t(K - P) = P(I + t(P^{-1}K - I))` is nonsingular for
:math:`t \\in [0, 1]`, i.e. as long as no eigenvalue of :math:`P^{-1}K` lies on the
non-positive real axis.  The Ritz values of every GMRES solve estimate that spectrum
(its extreme, isolated eigenvalues first, which an approaching instability produces);
:meth:`FactorReuse.suspect` reports a Ritz value with real part below ``ritz_floor``,
and the callers then factorize at the converged state for the exact count.  The
acceptance test of a load step (:func:`newton.run_stage`) always factorizes at the
converged state: the exact count, and the factorization of the next step.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import numpy as np

from dea_fenicsx.solve import linsolve

# The correction that reaches the residual tolerance is solved to LAND times it: the
# last correction lands well below the tolerance, as a quadratically converging full
# Newton step does, and the state errors stay those of the full Newton (with the
# tolerance alone, a soft system's state error K^-1 R was measured 20x the full Newton's).
LAND = 1e-4


def forcing(eta: float, norm: float, target: float, options, land: float = LAND) -> float:
    """The relative tolerance of the next correction: ``eta`` (Eisenstat-Walker's, or
    the first one's), unless that correction may reach the residual tolerance ``target``
    (its inner accuracy within 100 times it) -- then it is the one that lands ``land``
    times the target below it."""
    eta = min(options.eta_first, max(eta, options.eta_min))
    if eta * norm <= 100.0 * target:
        eta = max(land * target / norm, options.eta_min)
    return min(eta, options.eta_first)


@dataclass
class ReuseOptions:
    """Settings of :class:`FactorReuse`.

    ``refactor_after``: a Krylov solve needing more iterations than this factorizes anew
    (and the next solves start from the new factorization); ``max_krylov``: GMRES
    iterations (and restart length) before a solve counts as failed; ``eta_first``: the
    relative inner tolerance of the first correction (then Eisenstat-Walker's
    :math:`\\eta_k = 0.9(\\|R_k\\|/\\|R_{k-1}\\|)^2`, bounded by it), ``eta_min``: the
    tightest; ``adjoint_rtol``: that of adjoint solves (1e-6: the design gradient's
    measured relative error is then at most 1.4e-6 on the coarse loop of
    ``tests/test_reuse.py``, against 6e-8 at 1e-8 and 7.5e-6 at 1e-5, a 70th of the
    design loop's 1e-4 stopping tolerance; the 40x40 loop ends at the same design
    in 80 iterations with 238 adjoint Krylov iterations instead of 366); ``max_it``:
    Newton corrections per solve; ``factor_cost``: a factorization with its tangent
    assembly in Krylov iterations (measured: 20 at 20x20 ANCF, 26 at 40x40, 2 cores);
    ``ritz_floor``: a Ritz value of :math:`K P^{-1}` with real part below this is an
    inertia suspect; ``goal_eta``: with an objective goal (:meth:`FactorReuse.solve`), a
    correction below the goal's residual bound whose state misses the goal is solved to
    ``goal_eta`` times the missing factor :math:`\\text{tol}/|w^T R|` (0: to the landing
    tolerance of :func:`forcing`, as before; measured on the default scene: 894 against
    1,195 Krylov iterations of the state solves, the objective the same to 3e-11);
    ``early_refactor``: a factorization due after a design's adjoint is made before it
    (:meth:`FactorReuse.refactor_if_due`; off by default: on the 40x40 design loop it
    moved the last digits enough for the loop to end at the neighbouring optimum,
    0.6042 mm after 177 iterations, instead of 0.6121 mm after 91).
    """

    refactor_after: int = 30
    factor_cost: float = 25.0
    max_krylov: int = 60
    eta_first: float = 1e-2
    eta_min: float = 1e-10
    adjoint_rtol: float = 1e-6
    max_it: int = 12
    ritz_floor: float = 0.1
    goal_eta: float = 0.1
    early_refactor: bool = False


class _TangentAction:
    """PETSc python-matrix context: ``y = K(q) v`` by :meth:`NewtonSolver.apply_tangent`
    (the solver held weakly, see :class:`newton.NewtonSolver`)."""

    def __init__(self, solver):
        self.solver = weakref.ref(solver)

    def mult(self, _mat, v, y):
        self.solver().apply_tangent(v, y)


class FactorReuse:
    """A kept factorization of the constrained tangent of ``solver`` (a
    :class:`newton.NewtonSolver`) and the Newton-Krylov solves that use it.

    Counters: ``factorizations`` (MUMPS numeric factorizations made here),
    ``krylov_iterations`` (tangent actions), ``newton_iterations``; ``inertia`` the
    negative-pivot count of the current factorization (None before the first).
    """

    def __init__(self, solver, options: ReuseOptions | None = None,
                 prefix: str = "dea_reuse_"):
        from petsc4py import PETSc

        self.solver = solver
        self.options = options or ReuseOptions()
        comm = solver.K.getComm()
        self.P = solver.K.duplicate(copy=False)  # the factorized tangent (a copy of K)
        self.A = PETSc.Mat().createPython(solver.K.getSizes(), comm=comm)
        self.A.setPythonContext(_TangentAction(solver))
        self.A.setUp()
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(prefix)
        ksp.setOperators(self.A, self.P)
        ksp.setType("gmres")
        ksp.setGMRESRestart(self.options.max_krylov)
        # modified Gram-Schmidt: classical GS's multi-dot products (BLAS) round
        # differently with the vectors' memory alignment, so two runs of the same
        # problem differed at 1e-12; with MGS the answers are the same in every run
        opts = PETSc.Options()
        opts[prefix + "ksp_gmres_modifiedgramschmidt"] = None
        ksp.setPCSide(PETSc.PC.Side.RIGHT)
        ksp.setNormType(PETSc.KSP.NormType.UNPRECONDITIONED)
        ksp.setInitialGuessNonzero(False)
        ksp.setFromOptions()
        del opts[prefix + "ksp_gmres_modifiedgramschmidt"]
        linsolve.direct_solver(ksp, self.P, solver.bc_global, comm.getSize(),
                               getattr(solver.options, "linear", None))
        ksp.setOperators(self.A, self.P)
        ksp.setComputeEigenvalues(True)
        self.ksp = ksp
        self.factorizations = 0
        self.krylov_iterations = 0
        self.newton_iterations = 0
        self.inertia: int | None = None
        self.fresh = False  # the factorization belongs to the current iterate
        self.last_ritz_min = np.inf  # smallest real part of the last solve's Ritz values
        self._need_factor = True
        self.timings = {"factor": 0.0, "krylov": 0.0}
        self._mark, self._cycle = 0, []
        self._last_adjoint = 0  # Krylov iterations of the last adjoint (refactor_if_due)
        self.early_refactorizations = 0  # of the factorizations, those of refactor_if_due
        self._at = None  # (q, phi, voltage, load factor) of the factorization
        self._polished = None

    # -- the factorization ---------------------------------------------------------------
    @property
    def factorized(self) -> bool:
        return not self._need_factor

    def invalidate(self) -> None:
        """Forget the factorization (the next solve factorizes first)."""
        self._need_factor = True

    def refactor(self) -> int:
        """Assemble the tangent at the solver's current state, factorize it; returns (and
        keeps) its number of negative eigenvalues."""
        from petsc4py import PETSc

        t0 = time.perf_counter()
        K = self.solver.tangent()
        K.copy(self.P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        self.ksp.setOperators(self.A, self.P)
        self.ksp.setUp()
        pc = self.ksp.getPC()
        # MUMPS's count (Sylvester), plus the out-of-plane block's on the subspace
        self.inertia = linsolve.negative_pivots(pc) + self.solver.frozen_negatives()
        self.factorizations += 1
        self._cycle = []  # Krylov costs of the problems solved with this factorization
        model = self.solver.model
        self._at = (self.solver.x.array.copy(),
                    None if model.phi is None else model.phi.x.array.copy(),
                    float(model.voltage.value), float(model.load_factor.value))
        self._polished = None  # the state polish() moved to from _at (its q), if any
        self._need_factor = False
        self.fresh = True
        self.timings["factor"] += time.perf_counter() - t0
        return self.inertia

    def polish(self, atol: float) -> None:
        """One exact Newton correction at the solver's current (converged) state with the
        factorization just made there (:meth:`refactor`), unless its residual is already
        below ``1e-3 atol``: a state that met ``atol`` by the inexact corrections is left
        with an error along the soft directions of up to ``atol`` over the smallest
        stiffness (at a bulk ratio 1e5, 1e-7 of a stretch); one back-solve makes it
        quadratically small, as a full Newton iteration would."""
        s = self.solver
        F = s.R
        s._residual(None, s.x, F)
        if not F.norm() > 1e-3 * atol:
            return
        dx = s.x.duplicate()
        try:
            F.scale(-1.0)
            ok, _ = self._krylov(F, dx, 1e-8)
            if ok:
                s.x.axpy(1.0, dx)
                self._polished = s.x.array.copy()
        finally:
            dx.destroy()
            s._sync(s.x)

    def inertia_here(self) -> int | None:
        """The inertia of the kept factorization if it was made at the solver's current
        state and loads (level set, voltage, load factor), or at the state that
        :meth:`polish` corrected into the current one -- the factorization of an
        acceptance test, whose count stands for the accepted (polished) state -- else None
        (the same answer on every rank)."""
        from mpi4py import MPI

        same = False
        if not self._need_factor and self._at is not None:
            q, phi, voltage, factor = self._at
            s, model = self.solver, self.solver.model
            x = s.x.array
            same = (voltage == float(model.voltage.value)
                    and factor == float(model.load_factor.value)
                    and (phi is None) == (model.phi is None)
                    and (phi is None or np.array_equal(phi, model.phi.x.array))
                    and (np.array_equal(q, x) or (self._polished is not None
                                                  and np.array_equal(self._polished, x))))
        comm = self.solver.K.getComm().tompi4py()
        return self.inertia if comm.allreduce(bool(same), op=MPI.LAND) else None

    # -- linear solves -----------------------------------------------------------------------
    def _krylov(self, b, x, rtol: float) -> tuple[bool, int]:
        from mpi4py import MPI

        t0 = time.perf_counter()
        self.ksp.setTolerances(rtol=rtol, atol=0.0, max_it=self.options.max_krylov)
        self.ksp.solve(b, x)
        its = self.ksp.getIterationNumber()
        self.krylov_iterations += its
        ok = self.ksp.getConvergedReason() > 0 and bool(np.isfinite(x.array_r).all())
        if its > 0:
            ritz = self.ksp.computeEigenvalues()
            local = float(np.min(ritz.real)) if len(ritz) else np.inf
        else:
            local = np.inf
        comm = self.solver.K.getComm().tompi4py()
        self.last_ritz_min = comm.allreduce(local, op=MPI.MIN)
        self.timings["krylov"] += time.perf_counter() - t0
        return ok, its

    def linear_solve(self, b, x, rtol: float) -> int:
        """:math:`K(q)x = b` at the solver's current state to relative residual ``rtol``;
        factorizes first if needed, and again (once) at the current state if the Krylov
        solve fails or needs more than ``refactor_after`` iterations.  Returns the Krylov
        iterations; raises RuntimeError if even a fresh factorization does not converge."""
        if self._need_factor:
            self.refactor()
        ok, its = self._krylov(b, x, rtol)
        if ok:
            # converged: slow solves only make the next problem start from a new one
            if its > self.options.refactor_after:
                self._need_factor = True
            self.fresh = False
            return its
        if not self.fresh:
            self.refactor()
            ok, its2 = self._krylov(b, x, rtol)
            self.fresh = False
            if ok:
                return its + its2
        raise RuntimeError(f"the preconditioned Krylov solve did not converge ({its} its)")

    def end_problem(self) -> None:
        """Close one problem of the sequence (a design's state and adjoint solves, a
        time step) and decide whether the next one starts from a new factorization.

        With :math:`c_f` the cost of a factorization (tangent assembly included) and
        :math:`c_1 \\dots c_n` the Krylov costs of the problems solved since it, the
        average cost per problem of the cycle, :math:`(c_f + \\sum c_i)/n`, falls while
        the problems stay cheap and rises once they grow with the factorization's age;
        a new factorization is due as soon as the last problem cost more than that
        average.  Costs are counted in Krylov iterations (a tangent action and a
        back-solve each) and :math:`c_f` is ``options.factor_cost`` of them, so the
        decisions, and with them the answers, do not depend on the machine's load."""
        cost = self.krylov_iterations - self._mark
        self._mark = self.krylov_iterations
        self._cycle.append(cost)
        if self.factorizations == 0:
            return
        if cost > (self.options.factor_cost + sum(self._cycle)) / len(self._cycle):
            self._need_factor = True

    def refactor_if_due(self) -> bool:
        """Within a problem, after its state solves and before its adjoint
        (``options.early_refactor``): factorize now, at the converged state, if
        :meth:`end_problem` is expected to ask for a new factorization after the adjoint --
        its rule with the problem's cost predicted as the state solves' Krylov iterations
        plus those of the last adjoint solve.  The adjoint is then solved with the new
        factorization (a few Krylov iterations instead of 10-15) and the next problem
        starts from it; the adjoint's cost opens the new cycle.  Measured on the default
        scene: 1,410 against 1,693 Krylov iterations, 29 against 25 factorizations, the
        objective the same to 1e-10.  Returns whether it factorized."""
        if not self.options.early_refactor or self.factorizations == 0 or self._need_factor:
            return False
        cost = self.krylov_iterations - self._mark + self._last_adjoint
        if cost <= (self.options.factor_cost + sum(self._cycle) + cost) / (len(self._cycle) + 1):
            return False
        self.refactor()
        self.early_refactorizations += 1
        self._mark = self.krylov_iterations
        return True

    # -- checkpoints -------------------------------------------------------------------------
    def snapshot(self) -> dict[str, np.ndarray]:
        """What makes the kept factorization again (:meth:`restore`): the state, level
        set, voltage and load factor it was made at, and its cycle's costs."""
        if self._at is None:
            return {}
        q, phi, voltage, factor = self._at
        out = {"q": q, "voltage": np.array(voltage), "load_factor": np.array(factor),
               "cycle": np.array(self._cycle, dtype=float),
               "need": np.array(self._need_factor),
               "last_adjoint": np.array(self._last_adjoint)}
        if phi is not None:
            out["phi"] = phi
        return out

    def restore(self, snap) -> None:
        """Factorize again at a :meth:`snapshot`'s state (the current state, level set and
        loads are left as they are), with its cycle: a resumed run continues with the
        factorization the uninterrupted one had, so it gives the same answers."""
        if not snap or "q" not in snap:
            return
        s, model = self.solver, self.solver.model
        saved = (s.x.array.copy(), None if model.phi is None else model.phi.x.array.copy(),
                 float(model.voltage.value), float(model.load_factor.value))
        try:
            self._set(snap["q"], snap.get("phi"), float(snap["voltage"]),
                      float(snap["load_factor"]))
            self.refactor()
        finally:
            self._set(*saved)
        self._cycle = [float(c) for c in snap["cycle"]]
        self._need_factor = bool(snap["need"])
        self._last_adjoint = int(snap["last_adjoint"]) if "last_adjoint" in snap else 0
        self.fresh = False

    def _set(self, q, phi, voltage, factor) -> None:
        s, model = self.solver, self.solver.model
        s.x.array[:] = q
        if phi is not None and model.phi is not None:
            model.phi.x.array[:] = phi
            model.phi.x.scatter_forward()
        model.voltage.value = voltage
        model.load_factor.value = factor
        s._sync(s.x)

    def suspect(self) -> bool:
        """Whether the last Krylov solve's Ritz values put the inertia of the current
        tangent in doubt (see the module docstring)."""
        return self.last_ritz_min < self.options.ritz_floor

    # -- nonlinear solve -----------------------------------------------------------------------
    def solve(self, atol: float, goal=None, rtol: float = 0.0,
              max_it: int | None = None) -> tuple[bool, int]:
        """Newton from the solver's current state until :math:`\\|R\\|_2 \\le` ``atol``, each
        correction by :meth:`linear_solve`.  Returns (converged, Newton iterations).  A
        non-finite residual, a failed Krylov solve or ``max_it`` corrections are a failure
        (the state is left where it is: the caller restores it).  Dirichlet values are
        imposed on the start first.

        ``goal = (w, tol, loose)``: converged also when :math:`|w^T R| \\le` ``tol`` and
        :math:`\\|R\\|_2 \\le` ``loose`` (``w``: a PETSc vector, e.g. the adjoint of a
        nearby problem, so :math:`|w^T R|` estimates the objective's error).  ``rtol``:
        converged also below ``rtol`` times the initial residual; ``max_it``: corrections
        (default ``options.max_it``)."""
        max_it = self.options.max_it if max_it is None else max_it
        s = self.solver
        arr = s.x.array
        arr[s.bc_local] = s.bc_values
        s.model.space.q.x.scatter_forward()
        F = s.R
        dx = s.x.duplicate()
        t0 = time.perf_counter()
        its = 0
        try:
            dwr = [np.inf]  # the last dual-weighted residual |w^T R| (with a goal)

            def done(norm):
                if norm <= atol:
                    return True
                if goal is None or norm > goal[2]:
                    return False
                dwr[0] = abs(goal[0].dot(F))
                return dwr[0] <= goal[1]

            s._residual(None, s.x, F)
            norm = F.norm()
            atol = max(atol, rtol * norm)
            eta = self.options.eta_first
            while not done(norm):
                if its >= max_it or not np.isfinite(norm):
                    return False, its
                if goal is not None and norm > goal[2]:
                    # towards the loose residual bound of the objective's goal: just below
                    # it, where the goal is checked before a landing correction is spent
                    eta = forcing(eta, norm, goal[2], self.options, land=0.5)
                elif goal is not None and self.options.goal_eta > 0:
                    # below it, the goal not met: a correction that cuts the dual-weighted
                    # residual by the factor still missing (times goal_eta), not one that
                    # lands LAND times below atol; at most eta_first, and never tighter
                    # than the landing correction
                    eta = min(self.options.eta_first,
                              max(self.options.goal_eta * goal[1] / dwr[0],
                                  forcing(eta, norm, atol, self.options)))
                else:
                    eta = forcing(eta, norm, atol, self.options)
                F.scale(-1.0)
                try:
                    self.linear_solve(F, dx, eta)
                except RuntimeError:
                    return False, its
                s.x.axpy(1.0, dx)
                its += 1
                s._residual(None, s.x, F)
                new = F.norm()
                if not np.isfinite(new):
                    return False, its
                # Eisenstat-Walker (choice 2): the inner accuracy follows the outer rate
                eta = min(self.options.eta_first, 0.9 * (new / norm) ** 2)
                norm = new
            return True, its
        finally:
            dx.destroy()
            s.iterations += its
            self.newton_iterations += its
            s.timings["newton"] += time.perf_counter() - t0
            s._sync(s.x)

    def adjoint(self, rhs, out, rtol: float | None = None, guess=None) -> int:
        """:math:`K\\lambda = b` (the constrained tangent is symmetric) at the current
        state to relative residual ``rtol`` (default ``options.adjoint_rtol``), from the
        initial guess ``guess`` (e.g. the last design's adjoint) or zero;
        ``rhs``/``out`` PETSc vectors.  Returns the Krylov iterations."""
        rtol = self.options.adjoint_rtol if rtol is None else rtol
        if guess is None:
            self._last_adjoint = self.linear_solve(rhs, out, rtol)
            return self._last_adjoint
        guess.copy(out)
        self.ksp.setInitialGuessNonzero(True)
        try:
            self._last_adjoint = self.linear_solve(rhs, out, rtol)
            return self._last_adjoint
        finally:
            self.ksp.setInitialGuessNonzero(False)

    def destroy(self) -> None:
        for obj in (self.ksp, self.A, self.P):
            obj.destroy()
