"""Static solution: Newton (PETSc SNES + MUMPS) on the global unknowns, with stepping.

:class:`NewtonSolver` solves :math:`R(q) = T^T R_b(Tq) - s f = 0` with Dirichlet
conditions :math:`q_i = g_i` (rows of the residual replaced by :math:`c (q_i - g_i)`,
rows and columns of the tangent by :math:`c\\,\\delta_{ij}`, which keeps it symmetric).
The linear solver is MUMPS :math:`LDL^T` (the tangent of an energy is symmetric);
its inertia tells whether a converged state is stable.

:func:`run_stage` drives one stage of a load programme (voltage, load factor and
Dirichlet values interpolated linearly in a pseudo-time :math:`s \\in [0, 1]`), cuts the
step on divergence, and when it can cut no further it classifies the failure: an
electromechanical instability (a limit point: the current stiffness parameter has
collapsed towards zero while the voltage rises) or a plain divergence.  It never leaves a
NaN in the state: a failed step is rolled back.

A converged step is accepted only if it is a stable, physical state
(:func:`stepping.acceptance_failure`): :math:`\\det F > 0` at every material point
(:meth:`model.PlateModel.min_jacobian`) and the same number of negative pivots of the
tangent factorized *at the converged state* (:meth:`NewtonSolver.converged_inertia`) as at
the stage's start.  Otherwise it is rejected and cut like a diverged step, so a step that
jumps over a limit point onto another (unstable or inverted) equilibrium is never
reported as converged, whatever the step size.
"""

from __future__ import annotations

import contextlib
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dea_fenicsx.base import interrupt
from dea_fenicsx.base.stepping import (  # noqa: F401  (re-exported for callers)
    INSTABILITY_RATIO,
    STATUS_DIVERGED,
    STATUS_EMI,
    STATUS_OK,
    StageResult,
    acceptance_failure,
    classify_stop,
    classify_unstable_stop,
    step_stage,
)
from dea_fenicsx.physics import jit
from dea_fenicsx.physics.forms import PlateModel
from dea_fenicsx.solve import linsolve
from dea_fenicsx.solve.reuse import FactorReuse


@dataclass
class NewtonOptions:
    """Newton settings.  ``atol`` [N] defaults to 1e-13 max(mu, bulk) H L.

    The round-off floor of the residual was measured at 1e-16..2e-15 max(mu, bulk) H L
    (patch test, penalised membrane); the default sits well above it and far below any
    physically meaningful force."""

    rtol: float = 1e-12
    atol: float | None = None
    max_it: int = 25
    linesearch: str = "basic"
    monitor: Callable[[int, float], None] | None = None
    reuse: bool = False  # Newton-Krylov with a kept factorization (reuse.FactorReuse)
    # MUMPS controls of the kept factorization (linsolve.LinearSolverSettings, e.g. BLR:
    # scene key solver.blr_tolerance); None: the process-wide linsolve.settings
    linear: linsolve.LinearSolverSettings | None = None


class NewtonSolver:
    """SNES Newton solver for a :class:`PlateModel` with Dirichlet DOFs.

    Args:
        model: the plate model (its ``space.q`` is the unknown, updated in place).
        bc_dofs: local indices in Q of the Dirichlet DOFs (owned or ghost).
        options: :class:`NewtonOptions`.
        prefix: PETSc options prefix (no spaces).
    """

    def __init__(self, model: PlateModel, bc_dofs: np.ndarray, options: NewtonOptions | None = None,
                 prefix: str = "dea_static_"):
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        self.model, self.options = model, options or NewtonOptions()
        space = model.space
        self.x = space.q.x.petsc_vec
        im, bs = space.Q.dofmap.index_map, space.Q.dofmap.index_map_bs
        n_owned = im.size_local * bs
        bc_dofs = np.unique(np.asarray(bc_dofs, dtype=np.int32))
        # the in-plane subspace (kinematics.PlateSpace.set_subspace): its frozen DOFs are
        # held like Dirichlet DOFs, the inertia adds their block's (converged_inertia)
        self._frozen_negatives = 0
        if getattr(space, "frozen", None) is not None:
            bc_dofs = np.union1d(bc_dofs, space.frozen).astype(np.int32)
        self.bc_local = bc_dofs[bc_dofs < n_owned]
        glob = im.local_to_global(self.bc_local // bs) * bs + self.bc_local % bs
        self.bc_global = np.asarray(glob, dtype=np.int32)
        self.bc_values = self.x.array_r[self.bc_local].copy()

        # the residual (and matrix-free tangent) forms: on the in-plane subspace of the
        # linear thickness strain those of the constant strain, equal there and cheaper
        # (PlateModel.residual_forms); the tangent matrix stays the model's (its
        # out-of-plane block gives the frozen DOFs' inertia)
        self.residual_ufl, self.residual_form = model.residual_forms(space.subspace)
        self.Rb = fp.create_vector(space.W)
        self.Kb = fp.create_matrix(model.tangent_form)
        self.R = self.x.duplicate()
        self.extra_force = None  # a constant force vector on Q [N] (e.g. an ESL), or None
        self.reuse = None  # a kept factorization (enable_reuse), or None
        self.iterations = 0
        # exact inertias by the SNES's factorization (converged_inertia without reuse), and
        # factorizations of the out-of-plane block on the in-plane subspace
        self.inertia_checks = 0
        self.block_factorizations = 0
        # wall-clock seconds: residual assembly, tangent assembly (K_b), T^T K_b T, and the
        # whole Newton solves (the rest of which is the MUMPS factorization and solve)
        # (and, apart from them, "stability": the acceptance test of run_stage -- min det F,
        # the tangent assembled and factorized at each converged state)
        self.timings = {"residual": 0.0, "tangent": 0.0, "transfer": 0.0, "newton": 0.0,
                        "stability": 0.0}
        self._assemble_tangent_form()
        self.K = space.restrict_matrix(self.Kb)
        diag = self.K.getDiagonal()
        self.bc_scale = float(diag.norm(PETSc.NormType.INFINITY)) or 1.0
        diag.destroy()
        self.K.zeroRowsColumns(self.bc_global, diag=self.bc_scale)

        L = max(np.ptp(space.mesh.geometry.x[:, :2], axis=0).max(), 1e-300)
        from mpi4py import MPI
        L = space.mesh.comm.allreduce(L, op=MPI.MAX)
        atol = self.options.atol
        if atol is None:
            stiff = max(model.material.mu, model.material.bulk)
            atol = 1e-13 * stiff * model.H * L
        self._atol = float(atol)
        snes = PETSc.SNES().create(space.mesh.comm)
        snes.setOptionsPrefix(prefix)
        opts = PETSc.Options()
        for key, val in {"snes_type": "newtonls", "snes_linesearch_type": self.options.linesearch,
                         "snes_rtol": self.options.rtol, "snes_atol": atol, "snes_stol": 0.0,
                         "snes_max_it": self.options.max_it, "snes_divergence_tolerance": 1e30,
                         **linsolve.solver_options(self.K.getSize()[0],
                                                   space.mesh.comm.size)}.items():
            opts[prefix + key] = val
        snes.setFromOptions()
        linsolve.direct_solver(snes.getKSP(), self.K, self.bc_global, space.mesh.comm.size)
        for key in list(opts.getAll()):
            if key.startswith(prefix):
                opts.delValue(key)
        # the callbacks hold the solver weakly: PETSc keeps them in C, out of sight of
        # Python's cycle collector, so a strong reference would keep every solver (and
        # its MUMPS factorizations, each holding an MPI communicator) alive for good
        me = weakref.ref(self)
        snes.setFunction(lambda s, x, F: me()._residual(s, x, F), self.R)
        snes.setJacobian(lambda s, x, J, P: me()._tangent(s, x, J, P), self.K)
        if self.options.monitor is not None:
            monitor = self.options.monitor
            snes.setMonitor(lambda _s, it, norm: monitor(it, norm))
        self.snes = snes

    # -- SNES callbacks ---------------------------------------------------------------
    def _sync(self, x) -> None:
        if x.handle != self.x.handle:
            x.copy(self.x)
        self.model.space.q.x.scatter_forward()
        self.model.space.prolong()

    def _static_residual(self, x, F) -> None:
        """F = T^T R_b(q) - s f - f_x at the state x (no inertia, no Dirichlet rows)."""
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        t0 = time.perf_counter()
        self._sync(x)
        with self.Rb.localForm() as loc:
            loc.set(0.0)
        fp.assemble_vector(self.Rb, self.residual_form)
        self.Rb.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.model.space.restrict_vector(self.Rb, F)
        self.timings["residual"] += time.perf_counter() - t0
        F.axpy(-float(self.model.load_factor.value), self.model.point_force)
        if self.extra_force is not None:
            F.axpy(-1.0, self.extra_force)

    def _residual(self, _snes, x, F) -> None:
        self._static_residual(x, F)
        self._add_residual_terms(x, F)
        arr = F.array
        arr[self.bc_local] = self.bc_scale * (x.array_r[self.bc_local] - self.bc_values)

    def _add_residual_terms(self, x, F) -> None:
        """Hook for subclasses (inertia, damping): add to F before the Dirichlet rows."""

    def _add_tangent_terms(self, J) -> None:
        """Hook for subclasses: modify J (the constrained rows are set afterwards)."""

    def _add_action_terms(self, v, y) -> None:
        """Hook for subclasses: the matrix-free counterpart of :meth:`_add_tangent_terms`
        (modify ``y = K v`` for the direction ``v``, its Dirichlet entries zeroed)."""

    def _action_form(self):
        """The compiled directional derivative :math:`\\partial R_b/\\partial w[\\delta w]`
        (a vector form; ``self._dw`` holds the direction), built on first use."""
        if getattr(self, "_action", None) is None:
            import dolfinx.fem as fem
            import ufl

            space = self.model.space
            self._dw = fem.Function(space.W)
            self._action = jit.form(ufl.derivative(self.residual_ufl, space.w, self._dw))
            self._v0 = self.x.duplicate()
        return self._action

    def apply_tangent(self, v, y, constrained: bool = True) -> None:
        """``y = K v``: the constrained tangent at the current state applied to ``v``,
        matrix-free (one vector assembly of the residual's directional derivative,
        :math:`T^T \\partial R_b/\\partial w[T v]`; rows and columns of the Dirichlet
        DOFs as in :meth:`tangent`: :math:`y_i = c\\,v_i` there).  ``constrained=False``:
        the tangent before the Dirichlet rows and columns are set (all of ``v``, all rows;
        on the in-plane subspace of the linear thickness strain the action is that of the
        constant-strain residual, :meth:`PlateModel.residual_forms`, exact for in-plane
        ``v`` at a planar state)."""
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        form = self._action_form()
        space = self.model.space
        v0 = self._v0
        v.copy(v0)
        if constrained:
            v0.array[self.bc_local] = 0.0
        if space.T is None:
            v0.copy(self._dw.x.petsc_vec)
        else:
            space.T.mult(v0, self._dw.x.petsc_vec)
        self._dw.x.scatter_forward()
        t0 = time.perf_counter()
        with self.Rb.localForm() as loc:
            loc.set(0.0)
        fp.assemble_vector(self.Rb, form)
        self.Rb.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        space.restrict_vector(self.Rb, y)
        self.timings["action"] = self.timings.get("action", 0.0) + time.perf_counter() - t0
        self._add_action_terms(v0, y)
        if constrained:
            y.array[self.bc_local] = self.bc_scale * v.array_r[self.bc_local]

    def _assemble_tangent_form(self) -> None:
        import dolfinx.fem.petsc as fp

        self.Kb.zeroEntries()
        fp.assemble_matrix(self.Kb, self.model.tangent_form)
        self.Kb.assemble()

    def _tangent(self, _snes, x, J, _P) -> None:
        t0 = time.perf_counter()
        self._sync(x)
        self._assemble_tangent_form()
        t1 = time.perf_counter()
        self.model.space.restrict_matrix(self.Kb, J)
        self._add_tangent_terms(J)
        J.zeroRowsColumns(self.bc_global, diag=self.bc_scale)
        self.timings["tangent"] += t1 - t0
        self.timings["transfer"] += time.perf_counter() - t1

    # -- public ---------------------------------------------------------------------------
    def set_extra_force(self, values: np.ndarray | None) -> None:
        """Add a constant generalized force f_x (local Q array) to the loads: R -= f_x."""
        if values is None:
            self.extra_force = None
            return
        if self.extra_force is None:
            self.extra_force = self.x.duplicate()
        self.extra_force.array[:] = np.asarray(values)[: len(self.extra_force.array)]

    def set_bc_values(self, values: np.ndarray) -> None:
        """Set the Dirichlet targets :math:`g` (same order as the owned ``bc_local``)."""
        self.bc_values[:] = values

    def internal_force(self):
        """A new vector :math:`T^T R_b(q) - s f - f_x` at the current state *without* the
        Dirichlet rows: at a converged state its Dirichlet entries are the reactions."""
        out = self.x.duplicate()
        self._static_residual(self.x, out)
        return out

    def dual_weighted_residual(self, lam: np.ndarray) -> float:
        """:math:`|\\lambda^T R(q)|` at the current state, the Dirichlet rows excluded
        (``lam``: the adjoint, a local array on Q): the first-order error of an objective
        whose adjoint is :math:`\\lambda`, due to the residual left by the solve."""
        R = self.internal_force()
        r = R.array.copy()
        R.destroy()
        r[self.bc_local] = 0.0
        n = len(r)
        return abs(self.model.space.mesh.comm.allreduce(float(np.dot(lam[:n], r))))

    def residual(self):
        """A new vector holding :math:`R(q)` at the current state (with the Dirichlet rows)."""
        self._residual(None, self.x, self.R)
        return self.R.copy()

    def residual_norm(self) -> float:
        """:math:`\\|R(q)\\|_2` at the current state (with the Dirichlet rows)."""
        self._residual(None, self.x, self.R)
        return self.R.norm()

    def supports_reuse(self) -> bool:
        """Whether this solver has a matrix-free tangent for :meth:`enable_reuse`."""
        return True

    @property
    def reusing(self) -> bool:
        """Whether the solves reuse a kept factorization (``options.reuse`` and supported,
        and not inside :meth:`factorizing`)."""
        return (bool(self.options.reuse) and self.supports_reuse()
                and not getattr(self, "_factorizing", False))

    @contextlib.contextmanager
    def factorizing(self):
        """Inside: a factorization per Newton iteration whatever ``options.reuse`` (for
        solves whose results are differenced, e.g. the central differences of a start-up
        velocity and acceleration, where the inexact corrections' different stopping
        points would be amplified by 1/delta^2)."""
        saved, reuse = getattr(self, "_factorizing", False), self.reuse
        self._factorizing, self.reuse = True, None
        try:
            yield self
        finally:
            self._factorizing, self.reuse = saved, reuse

    def solve(self) -> tuple[bool, int, int]:
        """One Newton solve from the current state.  Returns (converged, iterations, reason).

        The Dirichlet values are imposed on the initial guess first, so the Newton
        corrections at those DOFs vanish.  Convergence is on the residual only
        (``snes_stol = 0``: a small Newton step is not convergence) and a non-finite state
        or residual norm is a failure.  With ``options.reuse`` the solve is Newton-Krylov
        with the kept factorization (:meth:`solve_reusing`; reason 1 or -1).
        """
        if self.reusing:
            self.enable_reuse()
            ok, its = self.solve_reusing()
            return ok, its, 1 if ok else -1
        arr = self.x.array
        arr[self.bc_local] = self.bc_values
        self.model.space.q.x.scatter_forward()
        t0 = time.perf_counter()
        self.snes.solve(None, self.x)
        self.timings["newton"] += time.perf_counter() - t0
        reason = self.snes.getConvergedReason()
        its = self.snes.getIterationNumber()
        self.iterations += its
        finite = bool(np.isfinite(self.x.array_r).all()) \
            and np.isfinite(self.snes.getFunctionNorm())
        self._sync(self.x)
        return reason > 0 and finite, its, reason

    def enable_reuse(self, options=None):
        """Keep a factorization across solves (:class:`reuse.FactorReuse`): afterwards
        :meth:`solve_reusing` and :meth:`adjoint_solve` use it.  Returns it."""
        if self.reuse is None:
            self.reuse = FactorReuse(self, options)
        return self.reuse

    def solve_reusing(self, atol: float | None = None) -> tuple[bool, int]:
        """Newton-Krylov from the current state with the kept factorization
        (:meth:`enable_reuse` first): (converged, Newton iterations); converged means
        :math:`\\|R\\|_2 \\le` ``atol`` (default: the solver's absolute tolerance, or its
        relative one times the initial residual if larger), at most ``options.max_it``
        corrections."""
        return self.reuse.solve(self._atol if atol is None else atol,
                                rtol=self.options.rtol, max_it=self.options.max_it)

    def adjoint_solve(self, rhs: np.ndarray, refactor: bool = False,
                      guess: np.ndarray | None = None) -> np.ndarray:
        """:math:`K\\lambda = b` with :math:`\\lambda_i = 0` on the Dirichlet DOFs, using the
        last factorization (``refactor``: assemble and factorize the tangent at the current
        state first).  ``rhs``: local array on Q; returns the owned part of
        :math:`\\lambda`.  With a kept factorization (:meth:`enable_reuse`) the solve is
        GMRES on the current tangent preconditioned by it (relative residual
        ``ReuseOptions.adjoint_rtol``), and ``refactor`` is not needed (``guess``: its
        initial guess, owned part)."""
        ksp = self.snes.getKSP()
        reuse = self.reuse
        if refactor and reuse is None:
            ksp.setOperators(self.tangent())
        b, lam = self.x.duplicate(), self.x.duplicate()
        b.array[:] = rhs[: len(b.array)]
        b.array[self.bc_local] = 0.0
        if reuse is not None:
            g = None
            if guess is not None:
                g = b.duplicate()
                g.array[:] = guess[: len(g.array)]
            reuse.adjoint(b, lam, guess=g)
            if g is not None:
                g.destroy()
        else:
            ksp.solve(b, lam)
        out = lam.array.copy()
        b.destroy()
        lam.destroy()
        return out

    def tangent(self):
        """Assemble and return the constrained tangent at the current state."""
        self._tangent(None, self.x, self.K, None)
        return self.K

    def converged_inertia(self) -> int:
        """Negative eigenvalues of the constrained tangent at the *current* state.

        The tangent is assembled and factorized here (MUMPS :math:`LDL^T`, the SNES's own
        KSP, so :meth:`adjoint_solve` afterwards uses this factorization); its number of
        negative pivots, INFOG(12), is the number of negative eigenvalues (Sylvester).
        The last Newton factorization is that of the last-but-one iterate, whose inertia
        can differ from the converged state's next to a limit point.
        """
        if self.reusing:  # the exact count, and the kept factorization of the next solves
            return self.enable_reuse().refactor()  # (with frozen_negatives: the block's)
        ksp = self.snes.getKSP()
        ksp.setOperators(self.tangent(), self.K)
        ksp.setUp()
        self.inertia_checks += 1
        if getattr(self.model.space, "frozen", None) is not None:  # + the out-of-plane block
            self._frozen_negatives = self.model.space.frozen_negative_eigenvalues(self.Kb)
            self.block_factorizations += 1
        return self.negative_eigenvalues()

    def frozen_negatives(self) -> int:
        """Negative eigenvalues of the out-of-plane block of the tangent last assembled
        (``self.Kb``) on the in-plane subspace, else 0: the full plate's inertia is the
        in-plane factorization's plus these (at a planar state the blocks decouple)."""
        if getattr(self.model.space, "frozen", None) is None:
            return 0
        self._frozen_negatives = self.model.space.frozen_negative_eigenvalues(self.Kb)
        self.block_factorizations += 1
        return self._frozen_negatives

    def stability_state(self):
        """Solver state beyond ``x`` that a rejected (converged) step must restore
        (none here; a mechanism's rocker angle)."""
        return None

    def restore_stability_state(self, saved) -> None:
        """Undo a rejected step: restore what :meth:`stability_state` returned."""

    def negative_eigenvalues(self) -> int:
        """Number of negative eigenvalues of the last factorized tangent (MUMPS inertia; on
        the in-plane subspace plus those of the out-of-plane block at the last
        :meth:`converged_inertia`; with a kept factorization, that one's)."""
        if self.reuse is not None and self.reuse.inertia is not None:
            return self.reuse.inertia
        pc = self.snes.getKSP().getPC()
        try:
            return linsolve.negative_pivots(pc) + self._frozen_negatives
        except Exception:  # not factorized yet
            return -1

    def smallest_eigenvalue(self) -> float:
        """Smallest-magnitude eigenvalue of the constrained tangent at the current state.

        Shift-invert Krylov-Schur (SLEPc) about 0 with a MUMPS factorization.  The
        Dirichlet rows contribute eigenvalues equal to ``bc_scale`` (the largest diagonal
        entry), far from the smallest physical ones.
        """
        from slepc4py import SLEPc

        K = self.tangent()
        eps = SLEPc.EPS().create(K.getComm())
        eps.setOperators(K)
        eps.setProblemType(SLEPc.EPS.ProblemType.HEP)
        eps.setDimensions(1)
        eps.setTarget(0.0)
        eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_MAGNITUDE)
        st = eps.getST()
        st.setType(SLEPc.ST.Type.SINVERT)
        ksp = st.getKSP()
        ksp.setType("preonly")
        ksp.getPC().setType("lu")
        ksp.getPC().setFactorSolverType("mumps")
        eps.setTolerances(1e-8, 200)
        eps.solve()
        value = eps.getEigenvalue(0).real if eps.getConverged() > 0 else float("nan")
        eps.destroy()
        return float(value)


@dataclass
class Stage:
    """One stage of a static load programme.

    Between its start (the state it inherits) and its end, the voltage [V], the load
    factor [-] and the Dirichlet values are interpolated linearly in s.  ``bc_target`` is
    a full array of Q values (local, with ghosts) of which the Dirichlet entries are used.
    ``predictor``,
    if given, sets an initial guess for each step from (s, space) before Newton (used for
    the homogeneous prestretch).
    """

    name: str
    steps: int
    voltage: tuple[float, float] = (0.0, 0.0)
    load_factor: tuple[float, float] = (0.0, 0.0)
    bc_target: np.ndarray | None = None
    predictor: Callable | None = None
    max_cuts: int = 14


@dataclass
class StepRecord:
    """What is kept per converged step."""

    stage: str
    s: float
    voltage: float
    load_factor: float
    newton_iterations: int
    negative_eigenvalues: int  # of the tangent at the converged state
    probes: dict[str, list[float]] = field(default_factory=dict)
    min_J: float = float("nan")  # smallest det F over the material points


def _timed_check(solver: NewtonSolver, check: Callable):
    """``check()``, its whole time counted in ``solver.timings["stability"]`` (and its
    assemblies not in "residual"/"tangent"/"transfer", which are the Newton solves')."""
    t0 = time.perf_counter()
    saved = {k: solver.timings[k] for k in ("residual", "tangent", "transfer")}
    try:
        return check()
    finally:
        solver.timings.update(saved)
        solver.timings["stability"] += time.perf_counter() - t0


def _acceptance(solver: NewtonSolver,
                negative_start: int) -> tuple[float, int | None, str | None]:
    """(min det F, negative pivots or None, failure or None) of the converged state."""
    def check():
        min_J = solver.model.min_jacobian()
        negative = solver.converged_inertia() if min_J > 0 else None
        if negative is not None and solver.reusing:  # (converged_inertia factorized here)
            solver.reuse.polish(solver._atol)  # to full Newton accuracy: one back-solve
        return min_J, negative, acceptance_failure(min_J, negative, negative_start)
    return _timed_check(solver, check)


def run_stage(solver: NewtonSolver, stage: Stage, probe: Callable[[], dict] | None = None,
              log: Callable[[str], None] | None = None,
              instability_ratio: float = INSTABILITY_RATIO) -> StageResult:
    """Run one stage with adaptive step cutting.

    Steps start at ``1/stage.steps``; a failed step is rolled back and halved, a
    successful one lets the step grow back (x2, up to the initial size).  When the step
    falls below ``2**-stage.max_cuts`` of the initial one the stage stops (so it always
    ends: every accepted step advances s by at least that much).

    A stopped voltage stage is classified with Bergan's current stiffness parameter for
    the electrostatic load, which is linear in :math:`\\Phi^2`:
    :math:`S_k = (\\Delta\\Phi^2_k / \\|\\Delta q_k\\|) / (\\Delta\\Phi^2_1 / \\|\\Delta q_1\\|)`.
    :math:`S \\to 0` at a limit point (the response per load increment blows up along
    the critical mode), so :math:`S_{last} <` ``instability_ratio`` is reported as an
    electromechanical instability (pull-in); anything else as a divergence.

    Acceptance: a converged step must have :math:`\\det F > 0` at every material point and
    the inertia of the start state (computed before the first step, at the start loads);
    otherwise it is rolled back and cut like a diverged step.  If the stage stops and the
    last rejection since the last accepted step was this test, the stop is classified by
    :func:`stepping.classify_unstable_stop` (a rising voltage: electromechanical
    instability -- pull-in or a bifurcation; otherwise divergence), with a message
    naming the failed test, min det F and the pivot counts.
    """
    model, t0 = solver.model, time.perf_counter()
    log = log or (lambda _msg: None)
    bc_start = solver.bc_values.copy()
    bc_end = (bc_start if stage.bc_target is None
              else np.asarray(stage.bc_target, float)[solver.bc_local])
    v0, v1 = stage.voltage
    l0, l1 = stage.load_factor

    def apply(s: float) -> None:
        model.voltage.value = v0 + s * (v1 - v0)
        model.load_factor.value = l0 + s * (l1 - l0)
        solver.set_bc_values(bc_start + s * (bc_end - bc_start))

    steps = []
    # the inertia of the start state, at the start loads: every accepted step must keep it
    # (the kept factorization's if it was made there: the acceptance test of the previous
    # stage's last step, at the same loads)
    apply(0.0)
    solver._sync(solver.x)
    inertia = solver.reuse.inertia_here() if solver.reusing and solver.reuse is not None \
        else None
    if inertia is None:
        inertia = _timed_check(solver, solver.converged_inertia)
    else:
        log(f"[{stage.name}] start inertia {inertia} from the kept factorization (made at "
            "this state and loads)")
    q_saved = solver.x.copy()
    dq = solver.x.copy()
    trial = {}

    def try_step(_s, s_try):
        interrupt.check()  # SIGINT/SIGTERM: stop here, outside PETSc
        trial["v_prev"] = float(model.voltage.value)
        trial["saved"] = solver.stability_state()
        apply(s_try)
        if stage.predictor is not None:
            stage.predictor(s_try, model.space)
        ok, its, reason = solver.solve()
        return ok, its, f" (SNES reason {reason})"

    def accept(_s, s_try, its, min_J, negative):
        if getattr(model, "follower", None) is not None:
            model.follower.accept()  # unwrap the moments' angles (physics.loads)
        solver.x.copy(dq)
        dq.axpy(-1.0, q_saved)
        dv2 = float(model.voltage.value) ** 2 - trial["v_prev"]**2
        norm = dq.norm()
        solver.x.copy(q_saved)
        steps.append(StepRecord(stage.name, s_try, float(model.voltage.value),
                                float(model.load_factor.value), its, negative,
                                probe() if probe else {}, min_J))
        return dv2 / norm if dv2 > 0 and norm > 0 else None

    def reject(s):
        q_saved.copy(solver.x)
        solver.restore_stability_state(trial["saved"])
        apply(s)
        solver._sync(solver.x)

    status, message, s, cuts, its_total, ratio, rejected = step_stage(
        stage.name, stage.steps, stage.max_cuts, stage.voltage, inertia, try_step,
        lambda: _acceptance(solver, inertia), accept, reject, log, instability_ratio,
        note_negatives=True)
    q_saved.destroy()
    dq.destroy()
    return StageResult(status, message, s, float(model.voltage.value), steps,
                       cuts, its_total, time.perf_counter() - t0, ratio, inertia, rejected)
