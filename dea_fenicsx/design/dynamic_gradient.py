"""The true gradient of the time-weighted dynamic objective, and true-gradient refinement.

The dynamic objective of an ESL scene (:mod:`design.esl`) is

.. math::  J_{dyn}(\\varphi) = \\sum_i w_i\\, J(q_{k_i}(\\varphi)),

:math:`q_{k_i}` the plate's state at the ESL output steps (``esl.steps``) of the
generalized-alpha / Newmark integration and :math:`w_i` the time-step weights (held fixed
in the derivative; with ``response`` weights they are those of the design evaluated).
Its gradient is the discrete adjoint of the integrator
(:class:`solve.dynamic_adjoint.StepAdjoint`: one transposed step-tangent solve per step,
backward in time) pulled back to the level set at the vertices by the same mixed UFL
derivative as the static gradient,

.. math::  \\frac{dJ_{dyn}}{d\\varphi_v} = -\\sum_n \\frac{\\partial^2\\Pi}{\\partial w\\,
   \\partial\\varphi}\\Big|_{q_{\\alpha,n},\\,\\Phi(t_{\\alpha,n})}[T\\mu_n, \\psi_v]
   - \\frac{\\partial^2\\Pi}{\\partial w\\,\\partial\\varphi}\\Big|_{q_0}[T\\lambda_0, \\psi_v],

the last term only when the initial static state depends on the design
(:math:`\\Phi(t_{start}) \\ne 0`: :math:`K_0\\lambda_0 = \\bar q_0`).  Then
:math:`dJ/d\\alpha = E^T dJ/d\\varphi_v` as for the static gradient, and the HJ normal
velocity uses the summed adjoint work density :math:`\\sum_n e_{\\mu_n}`.

:func:`dynamic_gradient` is the function ``(setup/optimizer, design) -> (J, dJ)``;
:func:`kkt_residual` the projected gradient norm under the volume bound; :func:`refine` a
few Hamilton-Jacobi iterations with the true gradient (``esl.refine``).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from dea_fenicsx.design import optimizer, statemaps
from dea_fenicsx.design import weights as weights_
from dea_fenicsx.solve import dynamic_adjoint, dynamics, mechanism, newton

LOG = logging.getLogger(__name__)


class DynamicGradient:
    """Value and true gradient of the dynamic objective for the designs of an optimizer
    (:class:`optimizer.Optimizer` of an ESL scene: its RBF map, objective, state map and
    sensitivity forms).  A mechanism's gradient (:class:`dynamic_adjoint.MechanismStepAdjoint`
    and :meth:`_mechanism_initial_term`) is the exact derivative of the converged discrete
    map (Taylor rate 2); the forward's Newton stopping error enters the initial
    acceleration divided by :math:`\\delta^2` (``mechanism.INITIAL_DELTA`` = 1e-3 s: the
    coarse RSSR's two-step objective scatters by 2.7e-14 m over nearby designs, at the
    default ``solver.atol`` as at 3e-11 N, and a least-squares slope agrees with the
    adjoint to 2e-6; with 1e-4 s it scattered by 2.3e-12 m), and a step cut between two
    designs is a jump of the objective (docs/optimization.md; a failed mechanism step is
    solved again from two half steps rather than cut)."""

    def __init__(self, opt: optimizer.Optimizer):
        setup = opt.setup
        self.opt, self.setup = opt, setup
        self.sens = opt.states.sens
        self.forward_runs = self.adjoint_runs = 0
        self.seconds_forward = self.seconds_adjoint = 0.0

    def _set_lambda(self, mu_owned: np.ndarray) -> None:
        sens, space = self.sens, self.setup.space
        n = len(mu_owned)
        sens.lam.x.array[:n] = mu_owned
        sens.lam.x.scatter_forward()
        if space.T is not None:
            space.T.mult(sens.lam.x.petsc_vec, sens.lam_b.x.petsc_vec)
            sens.lam_b.x.scatter_forward()

    def objective_terms(self, traj, weights=None):
        """(steps, weights, responses, gradients) of the dynamic objective on a trajectory
        (:func:`objective_terms`)."""
        return objective_terms(self.setup, self.opt.objective, traj, weights)

    def evaluate(self, alpha: np.ndarray, weights=None, gradient: bool = True) -> dict:
        """Forward (recorded) and adjoint run for the RBF coefficients ``alpha``
        (``gradient=False``: the forward run only).

        Returns a dict: ``J`` (the dynamic objective), ``dJ`` (:math:`dJ/d\\alpha`),
        ``dJdphi`` (owned vertex values), ``density`` (summed work density, local),
        ``V``, ``dV`` (volume fraction and :math:`dV/d\\alpha`), ``dVdphi``, ``weights``,
        ``responses``, ``newton_iterations``, ``steps`` (time steps taken), ``t_forward``,
        ``t_adjoint`` [s]; the ``ev`` keys of :meth:`optimizer.Optimizer._hj_update`.
        """
        opt, setup, sens = self.opt, self.setup, self.sens
        opt.set_design(alpha)
        t0 = time.perf_counter()
        tape = dynamic_adjoint.Tape()
        if setup.joints is None:
            solver, traj, q0 = dynamics.analyse(setup, keep_states=True, tape=tape)
        else:
            solver, traj, q0 = mechanism.analyse(setup, keep_states=True, tape=tape)
        steps, w, responses, grads = self.objective_terms(traj, weights)
        J = float(np.dot(w, responses))
        t1 = time.perf_counter()
        self.forward_runs += 1
        self.seconds_forward += t1 - t0
        out = {"J": J, "weights": w.tolist(), "responses": [float(r) for r in responses],
               "newton_iterations": traj.newton_iterations, "steps": len(tape.steps),
               "t_forward": t1 - t0, "tape_bytes": tape.nbytes()}
        vf = opt.volume_fraction()
        to_fraction = setup.scale**2 / opt.area
        dVdphi = sens.volume_gradient() * to_fraction
        out.update(V=vf, dV=opt._chain(dVdphi), dVdphi=dVdphi[: opt.n_owned])
        if not gradient:
            return out
        cot = {}
        for i, wi, g in zip(steps, w, grads, strict=True):
            k = tape.outputs[i]
            cot[k] = cot.get(k, 0.0) + wi * g
        acc = {"grad": 0.0, "density": 0.0}

        def on_step(mu):
            self._set_lambda(mu.array)
            acc["grad"] = acc["grad"] + sens.gradient()
            acc["density"] = acc["density"] + sens.work_density()

        program = solver.program
        t_start = setup.plan.integrator.t_start
        if setup.joints is not None:
            init = dynamic_adjoint.MechanismStepAdjoint(solver).sweep(cot, on_step)
            acc_g, acc_d = self._mechanism_initial_term(q0, init, program, t_start)
            acc["grad"] = acc["grad"] + acc_g
            acc["density"] = acc["density"] + acc_d
            qb0 = None
        else:
            sweep = dynamic_adjoint.StepAdjoint(solver)
            qb0 = sweep.sweep(cot, on_step)
            sweep.destroy()
        if qb0 is not None and program(t_start) != 0.0:
            if solver.C is not None and setup.plan.integrator.rayleigh[1] != 0.0:
                raise NotImplementedError(
                    "Rayleigh stiffness damping with a voltage at t_start: K0 depends on the "
                    "design, which the dynamic adjoint does not differentiate")
            acc_g, acc_d = self._initial_state_term(q0, qb0, program(t_start))
            acc["grad"] = acc["grad"] + acc_g
            acc["density"] = acc["density"] + acc_d
        t2 = time.perf_counter()
        self.adjoint_runs += 1
        self.seconds_adjoint += t2 - t1
        grad = np.asarray(acc["grad"])
        out.update(dJ=opt._chain(grad), dJdphi=grad[: opt.n_owned],
                   density=np.asarray(acc["density"]), t_adjoint=t2 - t1,
                   linear_solves=len(tape.steps))
        return out

    def _mechanism_initial_term(self, q0, init, program, t0, delta: float | None = None):
        """The initial state of a mechanism (:func:`mechanism.initial_state`): the static
        states at :math:`t_0` and :math:`t_0 \\pm \\delta` and the central differences
        :math:`v_0 = (q_+ - q_-)/2\\delta`, :math:`a_0 = (q_+ - 2q_0 + q_-)/\\delta^2` (the
        rocker angle alike), each state's design derivative by its static bordered adjoint
        (the B rows' cotangent moved to the rocker angle, :math:`x_B = B(\\theta)`)."""
        setup, sens = self.setup, self.sens
        delta = mechanism.INITIAL_DELTA if delta is None else delta
        qb, vb, ab, tb, wb, bb = init
        static = mechanism.static_solver(setup)
        g, dens = 0.0, 0.0
        # the forward's three static states, again (q_+-: from its v0, a0)
        q0_, v0, a0, (th0_, w0, b0) = mechanism.initial_state(static, program, t0,
                                                              setup.stages, delta)
        with static.factorizing():
            n = len(static.x.array)
            qs0, th0 = q0_, th0_
            states = [(t0 - delta, q0_ - delta * v0 + 0.5 * delta**2 * a0,
                       th0_ - delta * w0 + 0.5 * delta**2 * b0,
                       -vb / (2 * delta) + ab / delta**2, -wb / (2 * delta) + bb / delta**2),
                      (t0, qs0, th0, qb - 2 * ab / delta**2, tb - 2 * bb / delta**2),
                      (t0 + delta, q0_ + delta * v0 + 0.5 * delta**2 * a0,
                       th0_ + delta * w0 + 0.5 * delta**2 * b0,
                       vb / (2 * delta) + ab / delta**2, wb / (2 * delta) + bb / delta**2)]
            for t_s, q_s, th_s, qbar, thbar in states:
                static.x.array[:] = q_s[:n]
                static.theta3, static.time = th_s, t_s
                static._set_joints(static.x, t_s, th_s)
                setup.model.voltage.value = program(t_s)
                dB = static._dB(th_s)
                thbar = thbar + sum(float(dB[c]) * sum(qbar[d] for d in static.dofs_B[c]
                                                       if d < n) for c in range(3))
                psi = static.adjoint_solve(qbar, refactor=True, rhs_theta=thbar)
                static._sync(static.x)
                self._set_lambda(psi[:n])
                g = g + sens.gradient()
                dens = dens + sens.work_density()
        static.snes.destroy()
        return g, dens

    def _initial_state_term(self, q0, qb0, voltage):
        """:math:`-\\lambda_0^T\\partial R_s/\\partial\\varphi` with :math:`K_0\\lambda_0 =
        \\bar q_0` at the initial static state (voltage :math:`\\Phi(t_{start})`)."""
        setup, sens = self.setup, self.sens
        static = newton.NewtonSolver(setup.model, setup.bc_dofs,
                                     dataclasses.replace(setup.newton_options, reuse=False))
        static.x.array[:] = q0[: len(static.x.array)]
        static._sync(static.x)
        setup.model.voltage.value = voltage
        lam = static.adjoint_solve(qb0, refactor=True)
        self._set_lambda(lam)
        g, d = sens.gradient(), sens.work_density()
        static.snes.destroy()
        return g, d


def objective_terms(setup, objective, traj, weights=None):
    """The terms of the dynamic objective :math:`J_{dyn} = \\sum_i w_i J(q_{k_i})` of a
    built setup on a trajectory with its states (``keep_states``): (steps :math:`k_i` --
    ``esl.steps``, default every output step after the first --, weights :math:`w_i`,
    responses :math:`J(q_{k_i})`, gradients :math:`\\partial J/\\partial q`).  ``objective``:
    a :class:`functionals.Objective`, measured from :func:`statemaps.baseline` at
    :math:`t_{k_i}`; ``weights`` (default: ``esl.weights`` of the responses) as
    :func:`weights.time_step_weights`.  The ESL loop's true dynamic objective, the
    gradient's and a design re-analysis' (``design.sharp``) are this one function."""
    e = setup.plan.esl
    steps = list(e.steps) or list(range(1, len(traj.t)))
    space = setup.space
    responses, grads = [], []
    for i in steps:
        q = traj.q[i]
        space.q.x.array[: len(q)] = q
        space.q.x.scatter_forward()
        space.prolong()
        J, g = objective.value_and_gradient(space, statemaps.baseline(setup, objective.points,
                                                                      traj.t[i]))
        responses.append(J)
        grads.append(g)
    w = (np.asarray(weights, float) if weights is not None
         else weights_.time_step_weights(e.weights, responses, e.values or None))
    return steps, w, responses, grads


def dynamic_gradient(opt_or_setup, alpha: np.ndarray | None = None, weights=None):
    """``(J, dJ/dalpha)`` of the time-weighted dynamic objective at the RBF coefficients
    ``alpha`` (default: the optimizer's current ones).  ``opt_or_setup``: an
    :class:`optimizer.Optimizer` or a built ESL plate setup (``problem.build``)."""
    opt = opt_or_setup if isinstance(opt_or_setup, optimizer.Optimizer) \
        else optimizer.Optimizer(opt_or_setup)
    ev = DynamicGradient(opt).evaluate(opt.alpha if alpha is None else alpha, weights)
    return ev["J"], ev["dJ"]


def esl_gradient(opt: optimizer.Optimizer) -> dict:
    """The ESL surrogate at the optimizer's current design ``opt.alpha``: the ESL load cases
    of this design's own dynamic analysis (``esl.steps``, the loop's weights; they replace
    the optimizer's cases), their weighted static objective ``J`` (equal to the dynamic one
    by the ESL property) and its gradient ``dJdphi`` (owned vertex values): the gradient
    the ESL loop follows, and its work density ``density`` (local)."""
    e = opt.setup.plan.esl
    opt.set_design(opt.alpha)
    states, obj = opt.states, opt.objective
    solver, traj, _ = states.analyse_dynamics()
    steps = list(e.steps) or list(range(1, len(traj.t)))
    cases = states.equivalent_static_loads(solver, traj, steps)
    responses = [states.value(obj, c) for c in cases]
    w = weights_.time_step_weights(e.weights, responses, e.values or None)
    for c, wi in zip(cases, w, strict=True):
        c.weight = float(wi)
    opt.set_load_cases(cases)
    J, g, density = 0.0, 0.0, 0.0
    for case in states.cases:
        states.forward_solve(case)
        Jc, dJdq = obj.value_and_gradient(states.space, states.baseline(obj.points, case.time))
        states.adjoint_solve(dJdq)
        J += case.weight * Jc
        g = g + case.weight * states.pullback()
        density = density + case.weight * states.work_density()
    return {"J": float(J), "dJdphi": np.asarray(g)[: opt.n_owned],
            "density": np.asarray(density)}


def l2_dot(opt: optimizer.Optimizer, a: np.ndarray, b: np.ndarray) -> float:
    """:math:`\\sum_v a_v b_v / m_v` of two vertex gradients (owned values): the
    :math:`L^2` inner product of their Riesz representers (lumped mass :math:`m_v`)."""
    sens = opt.states.sens
    m = sens._vertex_vector(sens.mass_form)[: opt.n_owned]
    return opt.comm.allreduce(float(np.sum(a * b / m)))


def kkt_residual(opt: optimizer.Optimizer, dJdphi: np.ndarray, dVdphi: np.ndarray,
                 volume: float) -> dict:
    """The first-order optimality residual of a design under the volume bound.

    In the :math:`L^2` metric of the level set at the vertices (lumped mass :math:`m_v`,
    Riesz representers :math:`g = (dJ/d\\varphi_v)/m_v`, :math:`d = (dV/d\\varphi_v)/m_v`):
    with the bound active (the volume within ``volume_tolerance`` of it) the gradient
    projected on the volume-preserving directions, :math:`\\|g - (\\langle g, d\\rangle /
    \\langle d, d\\rangle) d\\|`, else :math:`\\|g\\|` (no multiplier).  Returns ``norm``,
    ``gradient_norm`` and ``relative`` (their ratio), ``active``, ``multiplier``."""
    sens = opt.states.sens
    m = sens._vertex_vector(sens.mass_form)[: opt.n_owned]
    comm = opt.comm
    g, d = dJdphi / m, dVdphi / m

    def dot(a, b):
        return comm.allreduce(float(np.sum(m * a * b)))

    o = opt.settings
    active = o.volume_fraction > 0 and volume >= o.volume_fraction - o.volume_tolerance
    ell = dot(g, d) / dot(d, d) if active and dot(d, d) > 0 else 0.0
    r = g - ell * d
    gn = np.sqrt(dot(g, g))
    rn = np.sqrt(dot(r, r))
    return {"norm": rn, "gradient_norm": gn, "relative": rn / gn if gn > 0 else 0.0,
            "active": bool(active), "multiplier": ell}


def refine(opt: optimizer.Optimizer, iterations: int) -> dict:
    """``iterations`` Hamilton-Jacobi updates (:meth:`optimizer.Optimizer._hj_update`, its
    step control and volume bisection) driven by the true dynamic gradient's work density,
    from the optimizer's current design; each design costs one recorded forward and one
    adjoint run.  The best feasible design evaluated becomes ``opt.alpha`` (none feasible:
    the last one).  Returns the
    record (per evaluated design: objective, volume fraction, KKT residual; counts and
    seconds)."""
    if opt.settings.method != "hamilton_jacobi":
        raise NotImplementedError("esl.refine drives the Hamilton-Jacobi update")
    dg = DynamicGradient(opt)
    o = opt.settings
    sign = 1.0 if o.maximize else -1.0
    saved_history = opt.history
    opt.history = optimizer.History()
    opt.tau = float(o.step)
    rec = {"objective": [], "volume_fraction": [], "kkt": [], "kkt_relative": [],
           "kkt_boundary": [], "time": []}
    best = None
    t0 = time.perf_counter()
    try:
        for it in range(iterations + 1):
            ev = dg.evaluate(opt.alpha)
            kkt = kkt_residual(opt, ev["dJdphi"], ev["dVdphi"], ev["V"])
            kb = boundary_kkt(opt, ev["density"])
            for key, val in (("objective", ev["J"]), ("volume_fraction", ev["V"]),
                             ("kkt", kkt["norm"]), ("kkt_relative", kkt["relative"]),
                             ("kkt_boundary", kb["relative"]),
                             ("time", time.perf_counter() - t0)):
                rec[key].append(float(val))
            LOG.info(f"refine {it}: dynamic objective {ev['J']:.6e}, volume {ev['V']:.4f}, "
                     f"KKT residual {kkt['relative']:.3e} (relative), on the boundary "
                     f"{kb['relative']:.3e}")
            feasible = o.volume_fraction <= 0 or ev["V"] <= o.volume_fraction + o.volume_tolerance
            if feasible and (best is None or sign * (ev["J"] - best[1]) > 0):
                best = (opt.alpha.copy(), ev["J"], it)
            if it == iterations:
                break
            new_alpha, _step, _ell = opt._hj_update(ev)
            opt.history.objective.append(ev["J"])
            opt.history.volume_fraction.append(ev["V"])
            opt.alpha = new_alpha
    finally:
        opt.history = saved_history
    if best is not None:  # else (no feasible design) the last one evaluated
        opt.alpha = best[0]
    rec.update(best_iteration=None if best is None else best[2],
               best_objective=None if best is None else float(best[1]),
               forward_runs=dg.forward_runs, adjoint_runs=dg.adjoint_runs,
               seconds=time.perf_counter() - t0)
    return rec


def knot_kkt(opt: optimizer.Optimizer, dJ: np.ndarray, dV: np.ndarray, volume: float) -> dict:
    """:func:`kkt_residual` in the space of the knot values :math:`x = G\\alpha` of the level
    set (Euclidean; the coordinates MMA works in), from gradients with respect to the RBF
    coefficients (:math:`dJ/dx = G^{-T} dJ/d\\alpha`): usable where only
    :math:`dJ/d\\alpha` is known (a finite-difference gradient)."""
    gx = opt.rbf.solve_collocation_transpose(dJ)
    dx = opt.rbf.solve_collocation_transpose(dV)
    o = opt.settings
    active = o.volume_fraction > 0 and volume >= o.volume_fraction - o.volume_tolerance
    ell = float(gx @ dx / (dx @ dx)) if active and dx @ dx > 0 else 0.0
    r = gx - ell * dx
    gn, rn = float(np.linalg.norm(gx)), float(np.linalg.norm(r))
    return {"norm": rn, "gradient_norm": gn, "relative": rn / gn if gn > 0 else 0.0,
            "active": bool(active), "multiplier": ell, "gradient": gx}


def fd_knot_gradient(G: DynamicGradient, alpha: np.ndarray, step: float, weights) -> np.ndarray:
    """The dynamic objective's gradient with respect to the knot values by central
    differences (``step`` [m] on one knot value at a time; two forward runs per knot; the
    weights held fixed): the check of the adjoint, and the gradient of a mechanism."""
    rbf = G.opt.rbf
    n = len(rbf.knots)
    g = np.zeros(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = step
        d = rbf.fit(e)
        Jp = G.evaluate(alpha + d, weights=weights, gradient=False)["J"]
        Jm = G.evaluate(alpha - d, weights=weights, gradient=False)["J"]
        g[j] = (Jp - Jm) / (2 * step)
    return g


def boundary_kkt(opt: optimizer.Optimizer, density: np.ndarray, refine: int = 4) -> dict:
    """The optimality residual of the shape itself, on the electrode boundary
    :math:`\\Gamma = \\{\\varphi = 0\\}`: the shape derivative of the objective along a
    normal velocity is :math:`\\int_\\Gamma e\\, V_n\\, ds` (``density``: the adjoint work
    density :math:`e`, local vertex array; the HJ velocity's) and the electrode area's is
    :math:`\\int_\\Gamma V_n\\, ds`, so a KKT point has :math:`e = -\\ell` on
    :math:`\\Gamma` with the bound active (:math:`e = 0` without).  Returns ``norm`` =
    :math:`\\|e - \\bar e\\|_{L^2(\\Gamma)}` (:math:`\\bar e` the mean on :math:`\\Gamma`
    if the bound is active, else 0), ``relative`` = its RMS on :math:`\\Gamma` over the RMS
    of :math:`e` at the film's vertices (0: stationary; about 1: the boundary sees the
    film's typical work density), ``length`` [m]. Unlike :func:`kkt_residual` it does not
    vanish when no quadrature point lies in the smoothed Heaviside band (a level set
    steepened by the HJ steps). :math:`\\Gamma` is the zero contour of the level set
    interpolated linearly from the vertices to a grid ``refine`` times finer than the
    knots, :math:`e` interpolated the same way."""
    import contourpy
    from scipy.interpolate import LinearNDInterpolator

    pts = opt.all_vertices
    phi = opt.E @ opt.alpha
    e = opt._gather_vertex(density)
    phi = np.concatenate(opt.comm.allgather(phi[: opt.n_owned]))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    nx, ny = (int(np.ceil(refine * (hi[i] - lo[i]) / opt.rbf.spacing)) + 1 for i in (0, 1))
    gx, gy = np.linspace(lo[0], hi[0], nx), np.linspace(lo[1], hi[1], ny)
    X, Y = np.meshgrid(gx, gy)
    P = np.column_stack([X.ravel(), Y.ravel()])
    f_phi = LinearNDInterpolator(pts, phi)
    f_e = LinearNDInterpolator(pts, e)
    Z = f_phi(P).reshape(X.shape)
    lines = contourpy.contour_generator(X, Y, Z).lines(0.0)
    segs, vals = [], []
    for line in lines:
        mid = 0.5 * (line[1:] + line[:-1])
        segs.append(np.linalg.norm(np.diff(line, axis=0), axis=1))
        vals.append(f_e(mid))
    if not segs:
        return {"norm": 0.0, "relative": 0.0, "length": 0.0, "active": False}
    ds, ev = np.concatenate(segs), np.concatenate(vals)
    ok = np.isfinite(ev)
    ds, ev = ds[ok], ev[ok]
    length = float(ds.sum())
    o = opt.settings
    vol = opt.volume_fraction()
    active = o.volume_fraction > 0 and vol >= o.volume_fraction - o.volume_tolerance
    mean = float((ds * ev).sum() / length) if active else 0.0
    norm = float(np.sqrt((ds * (ev - mean) ** 2).sum()))
    rms_film = float(np.sqrt(np.mean(e**2)))
    rms = norm / np.sqrt(length)
    return {"norm": norm, "relative": rms / rms_film if rms_film > 0 else 0.0,
            "length": length, "active": bool(active), "mean": mean}


def _gather_density(opt: optimizer.Optimizer, density: np.ndarray) -> np.ndarray:
    """A local vertex array's owned values of every process, concatenated."""
    return opt._gather_vertex(np.asarray(density))
