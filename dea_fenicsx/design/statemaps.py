"""State maps: the design-to-state map of the plate and of the mechanism behind one interface.

As GridapTopOpt splits a topology optimization into a state map, functionals and an
evolution, the optimizer (:mod:`design.optimizer`) and the ESL loop (:mod:`design.esl`)
see the physical system only through a :class:`StateMap`.  It owns the design (the
level set :math:`\\varphi` at the vertices), the state :math:`q` and the loads of its
load cases (:class:`LoadCase`), and has the verbs

``set_design(phi)``
    the level set at the owned vertices;
``forward_solve(case) -> iterations``
    :math:`R(q; \\varphi) = 0` for the current design and one load case, warm-started
    from the case's last converged state, with the system's own fallback (the staged
    solve for a plate, a continuation in the design for a mechanism);
``adjoint_solve(dJ/dq)``
    :math:`K^T\\lambda = \\partial J/\\partial q` with the last Newton factorization (a
    solve that needed no iteration left none of its state: then it is refactorized);
``pullback() -> dJ/dphi``
    :math:`-\\lambda^T\\partial R/\\partial\\varphi_v` (:class:`functionals.Sensitivity`),
    with ``work_density()`` (the HJ velocity's :math:`e_\\lambda`) and
    ``volume_gradient()``;
``baseline(points, time)``
    the design-independent reference positions of objective points (the frame position;
    for a mechanism at time t their place on the rigid linkage);
``equivalent_static_loads(dyn_solver, traj, steps)``
    the ESL load cases of a trajectory (the static problem of the same system);
``state_arrays()`` / ``load_state(data)``
    what a checkpoint keeps of the state.

:class:`PlateStateMap` (a plate held by its conditions) and :class:`MechanismStateMap`
(the coupler of the RSSR: plate and rocker angle, joints exact) implement it;
:func:`state_map` (a built setup) and :func:`for_solver` (a dynamic solver) pick the
class, and are the only code in ``design`` that asks which system a scene is.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from dea_fenicsx.base.rssr import rigid_positions
from dea_fenicsx.design import functionals
from dea_fenicsx.physics import jit
from dea_fenicsx.solve import mechanism, newton, problem
from dea_fenicsx.solve.reuse import FactorReuse

LOG = logging.getLogger(__name__)  # progress at INFO (the CLI shows it, rank 0)

# A state solve stopped by its objective's error (LoadCase.goal) keeps its residual below
# this many times the solver's own tolerance (bounding the state's, hence the gradient's,
# error: measured on the coarse planar DEA, gradients within 8e-7 and objectives within
# 2e-9 of full Newton solves of the same designs, tests/test_reuse.py; 1e3 instead of 1e5
# cost 19 % more Krylov iterations on the default scene, as the Newton iterates jump over
# the narrower window between it and the solver's tolerance).
GOAL_RESIDUAL = 1e5

#: Whether a mechanism's ESL solve starts with modified Newton steps on its case's own
#: last factorization (``mechanism.MechanismStatic.stale_steps``; one kept per case).
STALE_STEPS = True


@dataclass
class LoadCase:
    """One load case of a state map.

    ``voltage`` [V] and ``weight`` of its objective; for an ESL case also the frozen
    generalized force ``force`` (local Q array), the output ``step`` and ``time`` [s] of
    the dynamic state it belongs to, the frozen rocker ``moment`` [N m] of a mechanism and
    the integrator's balance mismatch (a diagnostic).  ``q`` (local Q array), ``theta3``
    (a mechanism's rocker angle [rad]) and ``phi`` (the level set, local array) are those
    of the case's last converged solve -- the warm start of the next one (an ESL case
    starts from the dynamic state).
    """

    voltage: float
    weight: float = 1.0
    force: np.ndarray | None = None
    q: np.ndarray | None = None
    time: float | None = None
    moment: float = 0.0
    theta3: float | None = None
    phi: np.ndarray | None = None
    step: int | None = None
    integrator_mismatch: float = 0.0
    atol: float | None = None  # residual tolerance of its state solves [N]; None: the solver's
    lam: np.ndarray | None = None  # its last adjoint (owned part): the next one's initial guess
    goal: float | None = None  # |lam^T R| [units of J] a state solve may stop at (None: atol)


class StateMap:
    """The state map of a built setup (:func:`problem.build`): see the module docstring.

    Args:
        setup: the built scene (a level-set electrode).

    ``early_refactor``: whether :meth:`adjoint_solve` lets the kept factorization be
    renewed before the adjoint (:meth:`reuse.FactorReuse.refactor_if_due`; the plate's
    state map does, the mechanism's, whose bordered Newton solves its own auxiliary
    systems with the factorization, does not).
    """

    early_refactor = False

    def __init__(self, setup):
        self.setup = setup
        self.model, self.space = setup.model, setup.space
        self.n_owned = self.model.V_phi.dofmap.index_map.size_local
        self.sens = functionals.Sensitivity(self.model)
        self.solver = problem.static_solver(setup)
        plan = setup.plan
        v_scene = plan.voltage.value
        self.cases = [LoadCase(float(c.voltage), float(c.weight))
                      for c in plan.optimization.load_cases] or [LoadCase(v_scene, 1.0)]
        self._its = None  # Newton iterations of the last forward solve

    # -- design and loads ----------------------------------------------------------------
    def set_design(self, phi: np.ndarray) -> None:
        """The level set at the owned vertices (``phi``: their values)."""
        f = self.model.phi
        f.x.array[: self.n_owned] = phi
        f.x.scatter_forward()

    def electrode_area(self) -> float:
        """Electrode area of the current design on the reference mid-plane [m^2]."""
        return self.model.electrode_area()

    def set_cases(self, cases) -> None:
        """Replace the load cases (e.g. by ESL cases): copies, each warm-started from its own
        state ``q`` and the current design (the one the states belong to)."""
        phi = self.model.phi.x.array.copy()
        self.cases = [dataclasses.replace(c, q=None if c.q is None else c.q.copy(), phi=phi)
                      for c in cases]

    def case_index(self, case: LoadCase) -> int:
        return next(i for i, c in enumerate(self.cases) if c is case)

    def _activate(self, case: LoadCase) -> None:
        """Make the kept factorization of ``case`` the solver's (one per load case
        index: the cases are different problems -- other times, loads, crank angles --
        and each case's design sequence is what the factorization serves; ESL cases
        replaced by the next outer iteration's keep their index's factorization)."""
        solver = self.solver
        if not solver.reusing:
            return
        solver.reuse = self._reuse_at(self.case_index(case))

    def _reuse_at(self, i: int):
        """The kept factorization of load case index ``i`` (made on first use)."""
        solver = self.solver
        reuses = self.__dict__.setdefault("_reuses", {})
        if i not in reuses:
            first = solver.enable_reuse()
            reuses[i] = (first if not reuses else
                         FactorReuse(solver, first.options, prefix=f"dea_reuse{i}_"))
        return reuses[i]

    # -- the verbs --------------------------------------------------------------------------
    def forward_solve(self, case: LoadCase) -> int:
        """Solve ``case`` for the current design; returns the Newton iterations."""
        raise NotImplementedError

    def adjoint_solve(self, dJdq: np.ndarray) -> None:
        """The adjoint of the last forward solve, :math:`K\\lambda = \\partial J/\\partial q`
        (the last factorization; the state's own if the solve needed no iteration; with a
        kept factorization GMRES on the converged tangent, whose Ritz values are the last
        check of the state's stability: see :meth:`_check_reused_inertia`)."""
        if self._its is None:
            raise RuntimeError("adjoint_solve before a forward_solve")
        # a solve that needed no iteration left no factorization of this state
        case = self._case
        if self.solver.reuse is None:
            self.sens.adjoint(self.solver, dJdq, refactor=self._its == 0)
            return
        n = len(self.solver.x.array)
        if self.early_refactor:  # a factorization due after the adjoint: before it
            self.solver.reuse.refactor_if_due()
        self.sens.adjoint(self.solver, dJdq, guess=case.lam)
        case.lam = self.sens.lam.x.array[:n].copy()
        self.solver.reuse.end_problem()
        if not self._check_reused_inertia():
            raise RuntimeError("the state of this design is unstable (the negative pivots "
                               "of its tangent differ from the staged solve's)")

    def adjoint_norm(self) -> float:
        """:math:`\\|\\lambda\\|_2` of the last adjoint solve."""
        import math

        n = len(self.solver.x.array)
        local = float(np.dot(self.sens.lam.x.array[:n], self.sens.lam.x.array[:n]))
        return math.sqrt(self.setup.mesh.comm.allreduce(local))

    def state_error(self) -> float:
        """The dual-weighted residual :math:`|\\lambda^T R(q)|` of the last state and
        adjoint solves: the first-order error of the objective due to the state's residual
        (:meth:`newton.NewtonSolver.dual_weighted_residual`)."""
        return self.solver.dual_weighted_residual(self.sens.lam.x.array)

    def _check_reused_inertia(self) -> bool:
        """With a kept factorization P: True if the current tangent K is known to have the
        stable inertia.  P's count is exact; K keeps it unless an eigenvalue of
        :math:`KP^{-1}` lies on the non-positive real axis, which the Ritz values of the
        last Krylov solve estimate (:meth:`reuse.FactorReuse.suspect`).  In doubt, or if P's
        count differs, K is factorized here (exact; the new P of the next solves)."""
        reuse, stable = self.solver.reuse, getattr(self, "stable_inertia", None)
        if stable is None or reuse.inertia is None:
            return True
        if reuse.suspect() or reuse.inertia != stable:
            return reuse.refactor() == stable
        return True

    def pullback(self) -> np.ndarray:
        """:math:`dJ/d\\varphi_v` at the owned level-set DOFs (after :meth:`adjoint_solve`)."""
        return self.sens.gradient()

    def work_density(self) -> np.ndarray:
        """The adjoint work density :math:`e_\\lambda` at the level-set DOFs."""
        return self.sens.work_density()

    def volume_gradient(self) -> np.ndarray:
        """:math:`dV/d\\varphi_v` of the electrode area on the reference mid-plane."""
        return self.sens.volume_gradient()

    def baseline(self, points, time: float | None = None) -> np.ndarray:
        """Reference positions (frame) of reference ``points`` at the start of actuation
        (:func:`baseline`)."""
        return baseline(self.setup, points, time)

    def value(self, objective: functionals.Objective, case: LoadCase) -> float:
        """The objective of the case's stored state ``case.q`` (no solve)."""
        space = self.space
        space.q.x.array[:] = case.q
        space.q.x.scatter_forward()
        space.prolong()
        return objective.value_and_gradient(space, self.baseline(objective.points, case.time))[0]

    def scene_state(self) -> LoadCase | None:
        """The load case that is the scene's own static problem (its voltage, no frozen
        force) with a converged state, or None: its state is the outcome of the scene
        for the current design, with nothing left to solve."""
        v = self.setup.plan.voltage.value
        for case in self.cases:
            if case.force is None and case.q is not None and case.voltage == v:
                return case
        return None

    def analyse_dynamics(self):
        """Dynamic analysis of the current design: (solver, trajectory with the states,
        static state)."""
        return problem.analyse_dynamics(self.setup, keep_states=True)

    # -- ESL ----------------------------------------------------------------------------------
    @classmethod
    def equivalent_static_loads(cls, dyn_solver, traj, steps) -> list[LoadCase]:
        """ESL load cases at output steps ``steps`` of a trajectory (``dynamics.integrate``)
        of this system (see :mod:`design.esl`): a static solver on the same model evaluates
        :math:`f_{int}(q_i) - f_{ext}(t_i)` with the same constraints."""
        model = dyn_solver.model
        static = cls._esl_solver(dyn_solver)
        static.set_bc_values(dyn_solver.bc_values)
        cases = []
        for i in steps:
            t_i = traj.t[i]
            model.voltage.value = dyn_solver.program(t_i)
            static.x.array[:] = traj.q[i]
            model.space.q.x.scatter_forward()
            theta3, moment = cls._frozen_rocker(static, traj, i, t_i)
            R = static.residual()
            force = R.array.copy()
            force[static.bc_local] = 0.0
            # the integrator's own M a + C v, for the record
            ma = R.duplicate()
            a = R.duplicate()
            a.array[:] = traj.a[i][: len(a.array)]
            dyn_solver.M.mult(a, ma)
            if dyn_solver.C is not None:
                v = R.duplicate()
                v.array[:] = traj.v[i][: len(v.array)]
                cv = R.duplicate()
                dyn_solver.C.mult(v, cv)
                ma.axpy(1.0, cv)
            inert = ma.array.copy()
            inert[static.bc_local] = 0.0
            scale = np.linalg.norm(inert)
            mismatch = float(np.linalg.norm(force + inert) / scale) if scale > 0 else 0.0
            cases.append(LoadCase(voltage=float(model.voltage.value), weight=1.0, force=force,
                                  q=traj.q[i].copy(), time=t_i, moment=moment, theta3=theta3,
                                  step=i, integrator_mismatch=mismatch))
            for vec in (R, ma, a):
                vec.destroy()
        return cases

    @classmethod
    def _esl_solver(cls, dyn_solver):
        """The static solver of the ESL problems of ``dyn_solver``'s system."""
        raise NotImplementedError

    @classmethod
    def _frozen_rocker(cls, static, traj, i, t_i) -> tuple[float | None, float]:
        """(rocker angle, frozen rocker moment) of output step i (none for a plate)."""
        return None, 0.0

    # -- checkpoint -----------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        """This process's part of the state that a checkpoint keeps: per load case its
        last state, level set, adjoint and objective goal, and the kept factorizations
        (:meth:`reuse.FactorReuse.snapshot`: how to make them again), so that a resumed
        run repeats the uninterrupted one's solves exactly."""
        out = {"bc_last": self.solver.bc_values}
        for c, case in enumerate(self.cases):
            for key, value in (("q_last", case.q), ("phi_last", case.phi),
                               ("lam_last", case.lam), ("goal", case.goal)):
                if value is not None:
                    out[f"{key}_{c}"] = np.asarray(value)
        for i, r in getattr(self, "_reuses", {}).items():
            out.update({f"reuse_{i}_{k}": v for k, v in r.snapshot().items()})
        return out

    def load_state(self, data) -> None:
        """Restore what :meth:`state_arrays` returned (``data``: a mapping, e.g. an npz)."""
        for c, case in enumerate(self.cases):
            case.q = data[f"q_last_{c}"] if f"q_last_{c}" in data else None
            case.phi = data[f"phi_last_{c}"] if f"phi_last_{c}" in data else None
            case.lam = data[f"lam_last_{c}"] if f"lam_last_{c}" in data else None
            case.goal = float(data[f"goal_{c}"]) if f"goal_{c}" in data else None
        if "bc_last" in data:
            self.solver.set_bc_values(data["bc_last"])
        if self.solver.reusing:
            indices = sorted({int(k.split("_")[1]) for k in data if k.startswith("reuse_")})
            for i in indices:
                prefix = f"reuse_{i}_"
                self._reuse_at(i).restore({k[len(prefix):]: data[k] for k in data
                                          if k.startswith(prefix)})


class PlateStateMap(StateMap):
    """A plate held by its boundary conditions (:class:`newton.NewtonSolver`)."""

    early_refactor = True

    def __init__(self, setup):
        super().__init__(setup)
        o = setup.plan.optimization
        if self.solver.reusing:
            self.solver.enable_reuse()
        self.predictor = bool(o is not None and o.predictor and self.solver.reuse is not None)
        self._dR_dphi = None  # the compiled design derivative of the residual (predictor)
        self.bc0 = self.solver.bc_values.copy()
        self.q_pre = None  # state after the (design-independent) prestretch stage
        self.bc_pre = None
        self.stable_inertia = None  # negative tangent pivots of the staged solves' states

    def forward_solve(self, case: LoadCase) -> int:
        """Warm start: from the case's last converged state, one solve at the final loads;
        if that fails, the scene's stages from the prestretched state (the voltage stage
        ending at the case's voltage)."""
        setup, solver = self.setup, self.solver
        self._case = case
        self._activate(case)
        voltage = case.voltage
        solver.set_extra_force(case.force)
        its0 = solver.iterations
        self._its = None
        if case.q is not None:
            solver.x.array[:] = case.q
            setup.space.q.x.scatter_forward()
            setup.model.voltage.value = voltage
            setup.model.load_factor.value = setup.stages[-1].load_factor[1]
            if solver.reuse is None:
                ok, its, _ = solver.solve()
            else:
                if self.predictor and case.phi is not None:
                    solver._sync(solver.x)  # the forms see the case's state (w = T q)
                    self._predict(case.phi)
                goal = None
                if case.goal is not None and case.lam is not None:
                    w = solver.x.duplicate()
                    w.array[:] = case.lam
                    w.array[solver.bc_local] = 0.0
                    goal = (w, case.goal, GOAL_RESIDUAL * solver._atol)
                ok, its = solver.reuse.solve(solver._atol, goal)
                if goal is not None:
                    goal[0].destroy()
            if ok and self._acceptable(its):
                case.q = solver.x.array.copy()
                case.phi = setup.model.phi.x.array.copy()
                self._its = solver.iterations - its0
                return self._its
        stages = [dataclasses.replace(s, voltage=(0.0, voltage)) if s.name == "voltage" else s
                  for s in setup.stages]
        if self.q_pre is None:
            setup.space.set_affine(np.eye(3))
            solver.set_bc_values(self.bc0)
        else:
            solver.x.array[:] = self.q_pre
            setup.space.q.x.scatter_forward()
            solver.set_bc_values(self.bc_pre)
            stages = [s for s in stages if s.name != "prestretch"]
        for st in stages:
            res = newton.run_stage(solver, st)
            if res.status != newton.STATUS_OK:
                raise RuntimeError(f"state solve failed in stage '{st.name}': {res.message}")
            self.stable_inertia = res.negative_eigenvalues
            if st.name == "prestretch":
                self.q_pre, self.bc_pre = solver.x.array.copy(), solver.bc_values.copy()
        case.q = solver.x.array.copy()
        case.phi = setup.model.phi.x.array.copy()
        self._its = solver.iterations - its0
        return self._its

    def _predict(self, phi_old: np.ndarray) -> None:
        """First-order predictor of the state for the design change
        :math:`\\delta\\varphi = \\varphi - \\varphi_{old}`: :math:`q \\mathrel{+}=
        -P^{-1} T^T \\partial R_b/\\partial\\varphi[\\delta\\varphi]` with the kept
        factorization P (one back-solve; the Dirichlet rows untouched)."""
        import dolfinx.fem as fem
        import dolfinx.fem.petsc as fp
        import ufl
        from petsc4py import PETSc

        model, solver = self.setup.model, self.solver
        reuse = solver.reuse
        if not reuse.factorized:
            return
        if self._dR_dphi is None:
            self._dphi = fem.Function(model.V_phi)
            self._dR_dphi = jit.form(ufl.derivative(solver.residual_ufl, model.phi,
                                                    self._dphi))
        self._dphi.x.array[:] = model.phi.x.array - phi_old
        vb = fp.assemble_vector(self._dR_dphi)
        vb.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        b = solver.x.duplicate()
        model.space.restrict_vector(vb, b)
        b.array[solver.bc_local] = 0.0
        dq = b.duplicate()
        reuse.ksp.getPC().apply(b, dq)
        solver.x.axpy(-1.0, dq)
        model.space.q.x.scatter_forward()
        for vec in (vb, b, dq):
            vec.destroy()

    def _acceptable(self, its: int) -> bool:
        """Whether a warm-started state is one that the staged solve would accept: det F > 0
        at every material point and, once a staged solve has set it, the same number of
        negative tangent pivots (read off the last Newton factorization: no extra one).  A
        state that fails is solved again by the stages, which check it exactly
        (:func:`newton.run_stage`) and raise if the design has no stable state."""
        if self.setup.model.min_jacobian() <= 0:
            return False
        if self.solver.reuse is not None:
            return self._check_reused_inertia()
        if its == 0 or self.stable_inertia is None:
            return True
        return self.solver.negative_eigenvalues() == self.stable_inertia

    @classmethod
    def _esl_solver(cls, dyn_solver):
        return newton.NewtonSolver(dyn_solver.model, dyn_solver.bc_local)

    def state_arrays(self) -> dict[str, np.ndarray]:
        pre = {"q_pre": self.q_pre, "bc_pre": self.bc_pre,
               "stable_inertia": None if self.stable_inertia is None
               else np.array(self.stable_inertia)}
        return {**{k: v for k, v in pre.items() if v is not None}, **super().state_arrays()}

    def load_state(self, data) -> None:
        for k in ("q_pre", "bc_pre"):
            setattr(self, k, data[k] if k in data else None)
        self.stable_inertia = int(data["stable_inertia"]) if "stable_inertia" in data else None
        super().load_state(data)


class MechanismStateMap(StateMap):
    """The coupler of the RSSR (:class:`mechanism.MechanismStatic`: plate and rocker angle,
    joints exact), optimized with ESL load cases (each at its crank time, with its frozen
    plate force and rocker moment)."""

    def forward_solve(self, case: LoadCase) -> int:
        """The whole system at the case's crank angle with its frozen force and rocker
        moment, warm-started from the last solution of that case (first: the dynamic
        state).

        If the new design is too far from the last solved one for Newton, the level set
        is moved there in steps, :math:`\\varphi_s = \\varphi_{old} + s(\\varphi -
        \\varphi_{old})`, each solve warm-started from the previous one, the step halved on
        a failure (at most 6 times) -- a continuation in the design."""
        solver, setup = self.solver, self.setup
        solver.set_extra_force(case.force)
        self._its = None
        self._case = case
        self._activate(case)
        if case.q is None:
            raise RuntimeError("a mechanism is optimized with ESL load cases (optimize_dynamic)")
        if STALE_STEPS:
            solver.factorization_slot(self.case_index(case))
        its0 = solver.iterations
        phi = setup.model.phi
        phi_new = phi.x.array.copy()
        solver.set_time(case.time)
        solver.extra_moment = case.moment
        setup.model.voltage.value = case.voltage

        def attempt(values) -> bool:
            phi.x.array[:] = values
            solver.x.array[:] = case.q
            solver.theta3 = case.theta3
            if values is phi_new and STALE_STEPS:
                solver.stale_steps()  # with this case's last factorization
            return solver.solve()[0]

        def accept(values) -> None:
            case.q = solver.x.array.copy()
            case.theta3 = solver.theta3
            case.phi = values.copy()

        if attempt(phi_new):
            accept(phi_new)
            self._its = solver.iterations - its0
            return self._its
        phi_old = case.phi if case.phi is not None else phi_new
        s, ds, cuts = 0.0, 0.5, 0
        while s < 1.0 and phi_old is not phi_new:
            s_try = min(1.0, s + ds)
            values = phi_old + s_try * (phi_new - phi_old)
            if attempt(values):
                s = s_try
                accept(values)
                ds = min(2 * ds, 1.0 - s) if s < 1.0 else ds
                continue
            ds /= 2
            cuts += 1
            if cuts > 6:
                break
        phi.x.array[:] = phi_new
        index = self.case_index(case)
        if s < 1.0:
            raise RuntimeError(f"ESL static solve of the mechanism failed (case {index}, "
                               f"t = {case.time} s), also by design continuation")
        LOG.info(f"  ESL case {index}: reached the new design by continuation ({cuts} cuts)")
        self._its = solver.iterations - its0
        return self._its

    @classmethod
    def _esl_solver(cls, dyn_solver):
        # the whole mechanism: plate rows and the rocker-angle row
        return mechanism.MechanismStatic(dyn_solver.model, dyn_solver.joints,
                                         bc_dofs=dyn_solver.bc_local)

    @classmethod
    def _frozen_rocker(cls, static, traj, i, t_i) -> tuple[float | None, float]:
        theta3 = float(traj.extra["theta3"][i])
        static.theta3 = theta3
        _, moment, _ = static.mechanism_residual(t_i)
        return theta3, moment

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {**super().state_arrays(),
                **{f"theta_last_{c}": case.theta3 for c, case in enumerate(self.cases)
                   if case.theta3 is not None}}

    def load_state(self, data) -> None:
        super().load_state(data)
        for c, case in enumerate(self.cases):
            case.theta3 = float(data[f"theta_last_{c}"]) if f"theta_last_{c}" in data else None


def baseline(setup, points, time: float | None = None) -> np.ndarray:
    """The design-independent positions an objective's displacement is measured from, of
    reference ``points`` of a built setup: the frame position :math:`\\lambda_p X`; for a
    mechanism at time t where the points are on the rigid linkage then."""
    if setup.joints is not None and time is not None:
        return rigid_positions(setup.joints, np.array(points), time)
    lam = setup.scale
    lam3 = np.array([lam, lam, 0.0])
    return np.array([lam3 * np.array([p[0], p[1], 0.0]) for p in points])


def _system(joints) -> type[StateMap]:
    """The state map of a system: a plate, or the coupler of a mechanism (``joints``)."""
    return PlateStateMap if joints is None else MechanismStateMap


def state_map(setup) -> StateMap:
    """The state map of a built setup (:func:`problem.build`)."""
    return _system(setup.joints)(setup)


def for_solver(dyn_solver) -> type[StateMap]:
    """The state-map class of a dynamic solver's system (for its ESL load cases)."""
    return _system(getattr(dyn_solver, "joints", None))
