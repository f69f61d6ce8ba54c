"""The discrete adjoint of the time integrator: Taylor tests (remainder rate 2) of the true
dynamic gradient through the public API (generalized-alpha and Newmark, Rayleigh and
Kelvin-Voigt damping, a design-dependent initial state; the RSSR mechanism over one and two
steps, and its step residual's partial derivatives), and esl.refine (plate and mechanism)."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.base.schema import SceneError
from dea_fenicsx.design import dynamic_gradient, esl, optimizer
from dea_fenicsx.solve import problem

ROOT = Path(__file__).parent.parent


def coarse(dyn=None, esl_=None, name="planar_dea_dynamic_optimize", volume=None):
    raw = tomllib.loads((ROOT / f"demos/scenes/{name}.toml").read_text())
    if volume is not None:
        raw["optimization"]["volume_fraction"] = volume
    raw["geometry"]["divisions"] = [8, 8]
    raw["levelset"].update(knots=[8, 8], holes=[2, 2], hole_radius=4e-3)
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["dynamics"].update({"t_end": 1.0, "dt": 0.25, **(dyn or {})})
    raw["esl"].update({"steps": [1, 2, 3], **(esl_ or {})})
    raw["output"] = {"figures": [], "fields": False}
    return raw


def taylor(setup, seed=0):
    """Remainders |J(a + e d) - J(a)| and |J(a + e d) - J(a) - e dJ.d| for e = 1/2, 1/4, 1/8
    (the weights held at those of the base design)."""
    opt = optimizer.Optimizer(setup)
    a0 = opt.alpha.copy()
    J0, dJ = dynamic_gradient.dynamic_gradient(opt, a0)
    G = dynamic_gradient.DynamicGradient(opt)
    w = G.evaluate(a0, gradient=False)["weights"]
    rng = np.random.default_rng(seed)
    d = opt.rbf.fit(2e-3 * rng.standard_normal(len(opt.rbf.knots)))
    r0, r2 = [], []
    for e in (0.5, 0.25, 0.125):
        J = G.evaluate(a0 + e * d, weights=w, gradient=False)["J"]
        r0.append(abs(J - J0))
        r2.append(abs(J - J0 - e * float(dJ @ d)))
    return np.array(r0), np.array(r2)


@pytest.mark.parametrize("dyn", [
    {"integrator": "newmark"},
    {"rho_inf": 0.6, "damping": "rayleigh", "rayleigh_mass": 2.0, "rayleigh_stiffness": 1e-3},
    {"rho_inf": 0.5, "t_start": 0.25},  # Phi(t_start) != 0: the initial state's own term
], ids=["newmark", "alpha-rayleigh", "alpha-initial-state"])
def test_taylor_plate(dyn):
    r0, r2 = taylor(problem.build(scene.validate(coarse(dyn))))
    rate0 = np.log2(r0[:-1] / r0[1:])
    rate2 = np.log2(r2[:-1] / r2[1:])
    assert (abs(rate0 - 1) < 0.2).all(), rate0  # the design change is felt at first order
    assert (rate2 > 1.9).all(), (rate2, r2)
    assert r2[-1] < 0.1 * r0[-1]


def test_taylor_plate_kelvin_voigt():
    """Kelvin-Voigt damping: its state derivative is not symmetric (transposed solve)."""
    r0, r2 = taylor(problem.build(scene.validate(coarse(
        {"rho_inf": 0.8, "damping": "kelvin_voigt", "kelvin_voigt": 0.05}))))
    rate2 = np.log2(r2[:-1] / r2[1:])
    assert (rate2 > 1.9).all(), (rate2, r2)
    assert r2[-1] < 0.1 * r0[-1]


def test_objective_is_the_esl_loops_and_refine_improves_it():
    """The adjoint's forward objective is the ESL loop's dynamic objective of the same
    design; esl.refine evaluates refine + 1 designs and keeps the best feasible one."""
    setup = problem.build(scene.validate(coarse(
        esl_={"inner_iterations": 2, "max_outer": 1, "refine": 2}, volume=0.9)))
    opt, hist = esl.optimize_dynamic(setup)
    rec = hist["refine"]
    assert rec["forward_runs"] == rec["adjoint_runs"] == 3
    assert len(rec["objective"]) == 3
    J = np.array(rec["objective"])
    assert rec["best_objective"] == J.max() >= J[0]  # maximize u_X(O)
    J_esl = dynamic_gradient.DynamicGradient(opt).evaluate(
        np.array(hist["alpha"][-1]), gradient=False)["J"]
    assert abs(J_esl - J[0]) <= 1e-9 * abs(J[0])
    assert all(0 <= k <= 1 for k in rec["kkt_relative"])


def test_refine_accepts_a_mechanism_and_refuses_mma():
    """esl.refine drives the HJ update: a mechanism scene is accepted (its adjoint is exact,
    the Taylor tests below), MMA is refused with a message naming the key."""
    raw = tomllib.loads((ROOT / "demos/scenes/rssr_optimize.toml").read_text())
    raw["esl"]["refine"] = 2
    assert scene.validate(raw)["esl"]["refine"] == 2
    raw["optimization"]["method"] = "mma"
    with pytest.raises(SceneError, match="esl.refine"):
        scene.validate(raw)


def test_tape_drops_a_rejected_step():
    """A step that converged but was rejected (det F <= 0) leaves the tape when the solver
    is restored, so the adjoint follows the accepted steps only (sub-steps included)."""
    from types import SimpleNamespace

    from dea_fenicsx.solve.dynamic_adjoint import Tape

    vec = SimpleNamespace(array=np.zeros(2))
    solver = SimpleNamespace(q_n=vec, v_n=vec, a_n=vec, qdd_n=vec, x=vec, t_n=0.0, h=0.5)
    tape = Tape()
    tape.mark_output()
    tape.record_step(solver)  # 0 -> 0.5, accepted
    solver.t_n = 0.5
    tape.record_step(solver)  # 0.5 -> 1.0, rejected: restored to 0.5
    tape.rewind(0.5)
    solver.h = 0.25
    for t in (0.5, 0.75):  # the two halves
        solver.t_n = t
        tape.record_step(solver)
    tape.mark_output()
    assert [(s.t, s.h) for s in tape.steps] == [(0.0, 0.5), (0.5, 0.25), (0.75, 0.25)]
    assert tape.outputs == [0, 3]


@pytest.mark.parametrize("dyn,quasi_static", [
    ({}, True),  # 0.5 Hz against the film's 240 Hz mode, rho_inf = 0: no inertia left
    ({"t_end": 0.01, "dt": 5e-4, "rho_inf": 0.8}, False),  # 100 Hz, resolved
], ids=["0.5Hz", "100Hz"])
def test_true_gradient_against_the_esl_gradient(dyn, quasi_static):
    """Two independent adjoints: in the quasi-static limit the ESL gradient (static adjoints
    of the frozen-inertia problems) is the true one; with inertia it is not."""
    esl_ = {} if quasi_static else {"steps": []}
    raw = coarse(dyn, esl_)
    if not quasi_static:
        raw["voltage"]["frequency"] = 100.0
    opt = optimizer.Optimizer(problem.build(scene.validate(raw)))
    true = dynamic_gradient.DynamicGradient(opt).evaluate(opt.alpha)
    surrogate = dynamic_gradient.esl_gradient(opt)
    assert abs(surrogate["J"] - true["J"]) <= 1e-9 * abs(true["J"]) + 1e-15  # ESL property
    a, b = true["density"], surrogate["density"]
    diff = np.linalg.norm(a - b) / np.linalg.norm(a)
    print(f"relative difference of the work densities: {diff:.2e}")
    assert (diff < 1e-4) if quasi_static else (diff > 1e-2), diff


def rssr(n_steps, dt=None):
    """The coarse RSSR (12x6, as demo_rssr_mechanism.py) over ``n_steps`` steps of ``dt``
    (default the scene's 0.02 s), the objective at the last one; the static solves tighter
    than the default (the initial acceleration is a central difference of static solves
    over 1e-4 s)."""
    raw = tomllib.loads((ROOT / "demos/scenes/rssr_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    if dt is not None:
        raw["dynamics"]["dt"] = dt
    raw["dynamics"]["t_end"] = raw["dynamics"]["t_start"] + n_steps * raw["dynamics"]["dt"]
    raw["esl"].update(steps=[n_steps], values=[1.0])
    # 3e-12 N: with the 'enhanced' thickness strain the director length is only mu-stiff,
    # and 3e-11 left the second-order remainders at a noise of 1e-10 .. 1e-9
    raw["solver"]["atol"] = 3e-12
    raw["output"] = {"figures": [], "fields": False}
    opt = optimizer.Optimizer(problem.build(scene.validate(raw)))
    G = dynamic_gradient.DynamicGradient(opt)
    d = opt.rbf.fit(1e-2 * np.random.default_rng(0).standard_normal(len(opt.rbf.knots)))
    return opt, G, d


def mechanism_taylor(opt, G, d, eps):
    """Taylor remainders along d, and the central differences :math:`(J(a + e d) - J(a -
    e d))/2e` at every e of ``eps``.  Every design must take the same time steps: a cut
    step (two half steps instead of one) is another discrete map, and the objective jumps
    (measured: 1e-7 m in u_Z(P) at the scene's second step, where the base design cut and
    a design 3e-5 m away did not -- the 0.8 % and 0.5-3 % disagreements once blamed on
    noise).  A step whose Newton fails is now solved again from the half steps' state
    (:meth:`mechanism.MechanismDynamic._rescue`), so the step list holds."""
    a0 = opt.alpha.copy()
    ev = G.evaluate(a0)
    slope = float(ev["dJ"] @ d)
    r0, r2, fd = [], [], []
    for e in eps:
        evp = G.evaluate(a0 + e * d, weights=ev["weights"], gradient=False)
        evm = G.evaluate(a0 - e * d, weights=ev["weights"], gradient=False)
        assert evp["steps"] == evm["steps"] == ev["steps"], "a step cut: the maps differ"
        r0.append(abs(evp["J"] - ev["J"]))
        r2.append(abs(evp["J"] - ev["J"] - e * slope))
        fd.append((evp["J"] - evm["J"]) / (2 * e))
    return np.array(r0), np.array(r2), slope, np.array(fd)


def test_taylor_mechanism_one_step():
    """One Arnold-Bruls step of the RSSR (the scene's 0.02 s) with its design-dependent
    initial state (static equilibrium, velocity and acceleration by central differences of
    static solves, differentiated as that discrete map): remainder rate 2, and the
    adjoint's directional derivative equals the central difference to 1e-4 (measured
    2e-5: the difference's own e^2 error)."""
    r0, r2, slope, fd = mechanism_taylor(*rssr(1), eps=(0.012, 0.006, 0.003))
    rate0 = np.log2(r0[:-1] / r0[1:])
    rate2 = np.log2(r2[:-1] / r2[1:])
    assert (abs(rate0 - 1) < 0.2).all(), rate0
    assert (rate2 > 1.9).all(), (rate2, r2)
    assert abs(slope - fd[-1]) < 1e-4 * abs(fd[-1]), (slope, fd)


def romberg(fd):
    """:math:`R = (64 D(e/4) - 20 D(e/2) + D(e))/45` of central differences ``fd`` at
    (e, e/2, e/4): :math:`D(e) = s + c_2e^2 + c_4e^4 + O(e^6)` (J smooth), so R = s +
    O(e^6); a noise :math:`\\pm\\sigma` of each J enters D(e) as :math:`\\sigma/(\\sqrt2 e)`
    and R as :math:`\\sigma\\sqrt{64^2\\cdot16 + 20^2\\cdot4 + 1}/(45\\sqrt2\\,e)
    \\approx 509\\sigma` at e = 0.008."""
    return (64 * fd[2] - 20 * fd[1] + fd[0]) / 45


def test_taylor_mechanism_two_steps():
    """Two steps of 0.01 s: remainder rate 2, and the adjoint's directional derivative s
    against the Romberg extrapolation R of the central differences at e = 0.008, 0.004,
    0.002 (:func:`romberg`) to 2e-5.

    The bound: the forward's noise (each static solve stops at the residual's round-off
    floor, ~1e-11 N, and the initial acceleration divides those states' errors by
    :math:`\\delta^2`) was measured as the rms deviation of J from a quintic fit over 17
    designs in [-0.008, 0.008]: :math:`\\sigma` = 2.7e-14 m (mechanism.INITIAL_DELTA =
    1e-3 s; 2.3e-12 m with 1e-4 s, where no difference quotient in the admissible range
    reaches 1e-4: the old check at e = 0.002 failed by 1.1e-4 on one machine).  So R is
    within 509 :math:`\\sigma` = 1.4e-11 (3.4e-6 of s) plus its :math:`O(e^6)` term
    (from the measured :math:`c_2, c_4`: below 1e-6 of s) of the derivative of the smooth
    map; 2e-5 is 4 times that sum and 5 times below the smallest error the check is meant
    to catch (1e-4: a gradient 1e-4 off fails, asserted below).  Measured: R - s = 4.7e-6
    of s (the plain central difference at 0.002: 4.3e-6, at 0.008: 1.3e-4, its e^2 error);
    a least-squares quintic over the 17 designs: 3e-7."""
    r0, r2, slope, fd = mechanism_taylor(*rssr(2, dt=0.01), eps=(0.008, 0.004, 0.002))
    rate2 = np.log2(r2[:-1] / r2[1:])
    assert (rate2 > 1.9).all(), (rate2, r2)
    R = romberg(fd)
    print(f"two steps: adjoint {slope:.10e}, Romberg {R:.10e} ({(slope - R) / abs(R):.1e}), "
          f"central differences {fd}, rates {rate2}")
    assert abs(slope - R) < 2e-5 * abs(R), (slope, R, fd)
    for wrong in (slope * (1 + 1e-4), slope * (1 - 1e-4)):  # the check can fail
        assert not abs(wrong - R) < 2e-5 * abs(R)


def test_mechanism_step_partials():
    """Each partial derivative the mechanism's backward sweep uses, against central
    differences of the step residual itself at a converged step (the localization of a
    missing term): :math:`R = (G_f, B'\\cdot G_B + J_3\\ddot\\theta_{n+1})` w.r.t. the
    previous state (:meth:`MechanismStepAdjoint.state_vjp`; R is linear in it), the
    transposed bordered tangent in (x, theta) with x_B = B(theta)
    (:meth:`adjoint_solve`), and the level set (the design term ``sens.gradient``)."""
    from dea_fenicsx.solve import dynamic_adjoint, mechanism

    opt, G, d = rssr(1)
    setup = opt.setup
    opt.set_design(opt.alpha)
    tape = dynamic_adjoint.Tape()
    s, _, _ = mechanism.analyse(setup, keep_states=True, tape=tape)
    adj = dynamic_adjoint.MechanismStepAdjoint(s)
    st = tape.steps[0]
    th = adj.set_step(st)
    n = len(s.x.array)
    rng = np.random.default_rng(1)
    lam = rng.standard_normal(n)
    lam[s.bc_local] = 0.0
    lam_th = 0.3

    def weighted(x=None, theta=None):
        """lambda . R at (x, theta) with the joints imposed, the solver's y_n."""
        s.x.array[:] = st.x[:n] if x is None else x
        theta = th if theta is None else theta
        s._set_joints(s.x, st.t + st.h, theta)
        F, R_th, _ = s._border_residual(s.x, theta)
        return float(lam @ F.array + lam_th * R_th)

    # (1) previous state: R is linear in y_n (central differences exact to round-off)
    psi = lam.copy()
    dB = s._dB(th)
    for c in range(3):
        psi[s.dofs_B[c]] = dB[c] * lam_th
    psi_v = s.x.duplicate()
    psi_v.array[:] = psi
    vjp = adj.state_vjp(psi_v, lam_th, st.h)
    names = ["q_n", "v_n", "a_n", "qdd_n"]
    for i, name in enumerate(names):
        w = rng.standard_normal(n)
        vec = getattr(s, name)
        base = vec.array.copy()
        vals = []
        for sgn in (1, -1):
            vec.array[:] = base + sgn * 1e-6 * w
            vals.append(weighted())
        vec.array[:] = base
        fd = (vals[0] - vals[1]) / 2e-6
        assert abs(-fd - vjp[i] @ w) < 1e-6 * abs(fd) + 1e-12, (name, -fd, vjp[i] @ w)
    for i, name in enumerate(["th_n", "w_n", "b_n", "thdd_n"]):
        base = getattr(s, name)
        vals = []
        for sgn in (1, -1):
            setattr(s, name, base + sgn * 1e-6)
            vals.append(weighted())
        setattr(s, name, base)
        fd = (vals[0] - vals[1]) / 2e-6
        assert abs(-fd - vjp[4 + i]) < 1e-6 * abs(fd) + 1e-12, (name, -fd, vjp[4 + i])
    psi_v.destroy()

    # (2) the bordered tangent S of (G_f, R_th) in (x_f, theta) (x_B = B(theta) moving
    # with theta) against central differences of the residual along dz = (dx, dth), and
    # the transposed solve S^T (lam_f, lam_th) = (b, b_th) of adjoint_solve.  (lam . S dz
    # against b . dz would be ill-conditioned: lam is large along the soft modes.)
    s.x.array[:] = st.x[:n]
    s.theta3 = th
    s._set_joints(s.x, st.t + st.h, th)
    s._border_residual(s.x, th)
    c1, ca, k = (v.array.copy() if hasattr(v, "array") else v
                 for v in s._border_tangent(s.x, th))
    dx = rng.standard_normal(n)
    dx[s.bc_local] = 0.0
    dth, eps = 0.4, 1e-6

    def residual(sgn):
        s.x.array[:] = st.x[:n] + sgn * eps * dx
        s._set_joints(s.x, st.t + st.h, th + sgn * eps * dth)
        F, R_th, _ = s._border_residual(s.x, th + sgn * eps * dth)
        return F.array.copy(), R_th

    (Fp, Rp), (Fm, Rm) = residual(1), residual(-1)
    s.x.array[:] = st.x[:n]
    s._set_joints(s.x, st.t + st.h, th)
    s._border_residual(s.x, th)
    s._border_tangent(s.x, th)  # K_ff (Dirichlet rows: identity)
    v_in, v_out = s.x.duplicate(), s.x.duplicate()
    v_in.array[:] = dx
    s.K.mult(v_in, v_out)
    S_f = v_out.array + c1 * dth
    S_th = float(ca @ dx + k * dth)
    fd_f = (Fp - Fm) / (2 * eps)
    assert np.linalg.norm(fd_f - S_f) < 1e-5 * np.linalg.norm(fd_f)
    assert abs((Rp - Rm) / (2 * eps) - S_th) < 1e-5 * abs(S_th)
    b = rng.standard_normal(n)
    b[s.bc_local] = 0.0
    out = s.adjoint_solve(b, refactor=True, rhs_theta=0.7)
    lam_f = out.copy()
    lam_f[s.bc_local] = 0.0
    v_in.array[:] = lam_f
    s.K.mult(v_in, v_out)  # K_ff symmetric
    r = v_out.array + ca * s._lam_theta - b
    r[s.bc_local] = 0.0
    assert np.linalg.norm(r) < 1e-8 * np.linalg.norm(b)
    assert abs(c1 @ lam_f + k * s._lam_theta - 0.7) < 1e-8
    for v in (v_in, v_out):
        v.destroy()
    lam, lam_th = lam_f, s._lam_theta

    # (3) the design: sens.gradient() = -psi^T dG/dphi at the step's state
    weighted()
    s._sync(s.x)
    G._set_lambda(out[:n])
    dJ = float(opt._chain(G.sens.gradient()) @ d)
    a0 = opt.alpha.copy()
    vals = []
    for sgn in (1, -1):
        opt.set_design(a0 + sgn * 1e-3 * d)
        vals.append(weighted())
    opt.set_design(a0)
    fd = (vals[0] - vals[1]) / 2e-3
    assert abs(-fd - dJ) < 1e-4 * abs(fd), (-fd, dJ)


def test_mechanism_failed_step_is_rescued_not_cut(monkeypatch):
    """A mechanism step whose Newton fails from the rigid predictor is solved again from the
    end state of two half steps (:meth:`mechanism.MechanismDynamic._rescue`): the step list
    and the trajectory are those of the run whose Newton converged at once (to the Newton
    tolerance), so whether a step converges from its first predictor -- which round-off can
    flip -- no longer changes the discrete map.  Without the rescue the same failure cuts
    the step, and the state moves by the half steps' time-discretization error."""
    from dea_fenicsx.solve import dynamic_adjoint, mechanism

    # every run from the rigid placement and predictors, not from the previous run's
    # trajectory (which would be this design's own, and converge at once)
    monkeypatch.setattr(mechanism, "FROM_PREVIOUS", {"initial": False, "steps": False})
    opt, _, _ = rssr(2, dt=0.01)
    setup = opt.setup
    t_fail = setup.plan.integrator.t_start + 0.02  # the second step's end

    def run():
        opt.set_design(opt.alpha)
        tape = dynamic_adjoint.Tape()
        _, traj, _ = mechanism.analyse(setup, keep_states=True, tape=tape)
        steps = [(round(s.t, 12), round(s.h, 12)) for s in tape.steps]
        return steps, traj.q[-1], traj.extra["theta3"][-1]

    steps0, q0, th0 = run()
    orig = mechanism._Border._border_solve
    failed = []

    def fail_once(self, t, max_it=None, **kw):
        """The first dynamic solve of the step ending at t_fail stops after one iteration."""
        if isinstance(self, mechanism.MechanismDynamic) and abs(t - t_fail) < 1e-12 \
                and abs(self.h - 0.01) < 1e-12 and not failed:
            failed.append(t)
            return orig(self, t, max_it=1, **kw)
        return orig(self, t, max_it, **kw)

    monkeypatch.setattr(mechanism._Border, "_border_solve", fail_once)
    steps1, q1, th1 = run()
    assert failed, "the injected failure did not happen"
    assert steps1 == steps0 == [(round(t_fail - 0.02, 12), 0.01), (round(t_fail - 0.01, 12), 0.01)]
    scale = np.linalg.norm(q0)
    # measured: 3.5e-14 (the two Newton paths' stopping points)
    assert np.linalg.norm(q1 - q0) < 1e-11 * scale, np.linalg.norm(q1 - q0) / scale
    assert abs(th1 - th0) < 1e-12, th1 - th0
    # the check can fail: the same failure without the rescue is cut (three steps)
    failed.clear()
    monkeypatch.setattr(mechanism.MechanismDynamic, "_rescue", lambda self, h, its: (False, its))
    steps2, q2, _ = run()
    assert len(steps2) == 3 and np.linalg.norm(q2 - q0) > 1e-5 * scale  # measured 3e-4


def test_refine_runs_on_a_mechanism():
    """esl.refine on the coarse RSSR (two steps of 0.01 s, one ESL cycle of one inner
    iteration): refine + 1 recorded forward and adjoint runs, the best design kept."""
    raw = tomllib.loads((ROOT / "demos/scenes/rssr_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    raw["dynamics"].update(dt=0.01, t_end=raw["dynamics"]["t_start"] + 0.02)
    raw["esl"].update(steps=[1, 2], values=[0.5, 1.0], inner_iterations=1, max_outer=1,
                      refine=1)
    # 3e-12 N: with the 'enhanced' thickness strain the director length is only mu-stiff,
    # and 3e-11 left the second-order remainders at a noise of 1e-10 .. 1e-9
    raw["solver"]["atol"] = 3e-12
    raw["output"] = {"figures": [], "fields": False}
    opt, hist = esl.optimize_dynamic(problem.build(scene.validate(raw)))
    rec = hist["refine"]
    assert rec["forward_runs"] == rec["adjoint_runs"] == 2
    J = np.array(rec["objective"])
    o = opt.settings
    feasible = np.array(rec["volume_fraction"]) <= o.volume_fraction + o.volume_tolerance
    if feasible.any():  # minimize u_Z(P): the best feasible design
        assert rec["best_objective"] == J[feasible].min()
    else:
        assert rec["best_iteration"] is None
    assert all(np.isfinite(J)) and all(0 <= k <= 1 for k in rec["kkt_relative"])
