"""The RSSR mechanism with a DE plate coupler inside the static, dynamic, ESL and adjoint
machinery (dea_fenicsx.solve.mechanism): spin removal, exact joints, energy balance of the
driven mechanism, the ESL property on the whole system and the Taylor test of the
adjoint gradient through the bordered (plate + rocker angle) system."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.design import esl, optimizer
from dea_fenicsx.solve import mechanism, newton, problem

ROOT = Path(__file__).parent.parent
BASE = tomllib.loads((ROOT / "demos/scenes/rssr_optimize.toml").read_text())


def coarse(**over):
    """The optimization scene on a 12 x 6 mesh (6 mm elements: A, B and P are vertices)."""
    raw = copy.deepcopy(BASE)
    raw["geometry"]["divisions"] = [12, 6]
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["output"] = {"figures": [], "fields": False}
    for section, values in over.items():
        raw.setdefault(section, {}).update(values)
    return raw


def build(**over):
    return problem.build(scene.validate(coarse(**over)))


def test_spin_condition_removes_the_only_singular_mode():
    """With the joints alone (A, B fixed) the plate's static tangent is singular: the idle
    spin about AB costs no energy.  With r_y.z(P) = 0 the smallest eigenvalue is of the
    order of the elastic ones, MUMPS finds no negative pivot and the Schur complement of
    the rocker angle is positive: the ESL static problems are non-singular."""
    setup = build()
    static = mechanism.static_solver(setup)
    setup.model.phi.x.array[:] = 1.0  # a full electrode, voltage ramped on the mechanism
    res = newton.run_stage(static, setup.stages[-1])
    assert res.status == newton.STATUS_OK and res.newton_iterations > 0
    lam_spin = static.smallest_eigenvalue()
    assert static.negative_eigenvalues() == 0 and static.schur > 0
    joints = mechanism._Border.joint_dofs(setup.space, setup.joints)
    free_spin = newton.NewtonSolver(setup.model, joints[:6], prefix="dea_nospin_")
    lam_free = free_spin.smallest_eigenvalue()
    assert abs(lam_free) < 1e-5 * lam_spin, (lam_free, lam_spin)  # measured 1e-7
    assert lam_spin > 0


def _dynamic_run(h, t_end=0.03):
    """From rest: the crank's smooth start (zero speed and acceleration at t = 0) makes
    the static state at t = 0 a consistent initial condition."""
    setup = build(scene={"analysis": "dynamic"},
                  dynamics={"rho_inf": 1.0, "dt": h, "t_start": 0.0, "t_end": t_end},
                  mechanism={"ramp_time": 0.05, "crank_inertia": 0.0},
                  voltage={"program": "constant", "value": 12000.0})
    return problem.analyse_dynamics(setup, keep_states=False)


def test_dynamic_joints_exact_and_energy_balance():
    """Trapezoidal rule (rho_inf = 1), constant voltage, the crank accelerating from rest:
    the change of kinetic (plate, rocker, crank) plus electromechanical energy equals the
    work of the crank drive, to an error that falls like h^2; the joints hold to 1e-10 m
    at every output instant."""
    errors = []
    for h in (2e-3, 1e-3):
        _, traj, _ = _dynamic_run(h)
        x = traj.extra
        assert max(x["joint_residual_A"] + x["joint_residual_B"]) < 1e-10
        assert max(x["spin_residual"]) < 1e-12
        E = np.array(traj.kinetic) + np.array(traj.potential)
        W = np.array(x["driver_work"])
        assert abs(W[-1]) > 1e-5  # the drive does work on plate and rocker (J)
        errors.append(np.max(np.abs(E - E[0] - W)) / np.max(np.abs(W)))
    assert errors[1] < 1e-4, errors  # measured 2.2e-5 of the driver work
    assert errors[0] / errors[1] > 3.5, errors  # second order (measured ratio 4.03)


def _esl_setup(newton_kind: str):
    # atol 1e-11 N (both fixtures: the same dynamic trajectory and ESLs): the default
    # 2.6e-9 N, 1e-13 of the bulk-scaled force, leaves tolerance-level errors in the
    # director length, which the default 'enhanced' thickness strain makes only mu-stiff
    # (the Taylor remainders then fall like h, 2.5e-9 ... 6e-10)
    solver = {"newton": newton_kind, "atol": 1e-11}
    setup = build(esl={"steps": [1, 2, 3], "weights": "uniform", "values": []},
                  dynamics={"t_end": 0.16}, solver=solver)
    opt = optimizer.Optimizer(setup)
    # the kept factorization of the bordered problems (not the default: see
    # mechanism.MechanismStatic.kept_factorization) is what the "reuse" setup tests
    opt.states.solver.kept_factorization = newton_kind == "reuse"
    opt.set_design(opt.alpha)
    solver, traj, _ = problem.analyse_dynamics(setup, keep_states=True)
    cases = esl.equivalent_static_loads(solver, traj, [1, 2, 3])
    for c in cases:
        c.weight = 1.0 / 3
    opt.set_load_cases(cases)
    return setup, opt, traj, cases


@pytest.fixture(scope="module")
def esl_setup():
    """The ESL problems of the mechanism, solved with the default kept factorization."""
    return _esl_setup("reuse")


@pytest.fixture(scope="module")
def esl_setup_full():
    """The same with a factorization per Newton iteration: states to round-off (the
    Taylor test's smallest remainders, 1e-11 m, lie below a tolerance-level state error)."""
    return _esl_setup("full")


def test_esl_static_problems_return_the_dynamic_state(esl_setup):
    """System-wise ESL: each static problem (plate + rocker angle, joints at the case's
    crank angle, frozen plate force and rocker moment), solved from a perturbed start,
    returns the dynamic state, rocker angle included."""
    setup, opt, traj, cases = esl_setup
    states = opt.states
    rng = np.random.default_rng(1)
    for c, case in zip(cases, states.cases, strict=True):
        q_start = c.q + 1e-7 * rng.standard_normal(c.q.shape)
        case.q, case.theta3 = q_start, c.theta3 + 1e-4
        its = states.forward_solve(case)
        assert its >= 2
        assert abs(case.theta3 - c.theta3) < 1e-9
        n = len(states.solver.x.array)
        assert np.max(np.abs(case.q[:n] - c.q[:n])) < 1e-9
        assert max(states.solver.joint_residuals()) < 1e-10
        case.q, case.theta3 = c.q.copy(), c.theta3


def test_mechanism_gradient_taylor_second_order(esl_setup_full):
    """|J(a + h da) - J(a) - h dJ.da| falls like h^2 for the grey-weighted Z-displacement
    of P over ESL cases of the mechanism: the adjoint of the bordered system is right.
    The rates are 2 to 0.05 (measured 2.00, 2.01, 2.03): a gradient error shows as rates
    drifting above 2 as h falls (2.08, 2.18, 2.47 when the adjoint took the tangent of the
    last Newton iterate wherever it was made, a 4e-4 error of dJ.da; see
    ``mechanism.ADJOINT_STALENESS``)."""
    _, opt, _, _ = esl_setup_full
    rng = np.random.default_rng(3)
    alpha = opt.alpha0 + 0.02 * np.abs(opt.alpha0).max() * rng.uniform(-1, 1, opt.alpha0.shape)
    ev = opt.evaluate(alpha)
    da = 1e-4 * np.abs(alpha).max() * rng.uniform(-1, 1, alpha.shape)
    rem = []
    for h in (1.0, 0.5, 0.25, 0.125):
        rem.append(abs(opt.evaluate(alpha + h * da)["J"] - ev["J"] - h * ev["dJ"] @ da))
    assert abs(ev["dJ"] @ da) > 1e3 * rem[-1], (ev["dJ"] @ da, rem)
    rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
    assert np.all(np.abs(rates - 2.0) < 0.05), (rem, rates)


def test_mechanism_gradient_with_a_kept_factorization(esl_setup, esl_setup_full):
    """The bordered adjoint by GMRES with the kept factorization (matrix-free border
    vectors) gives the exact gradient to 1e-6, and the objectives differ by what the
    dual-weighted residuals of the two states say (measured alone: 7e-12 m, all of it
    the full Newton's, which stopped just past its tolerance from that warm start)."""
    evs = []
    for _, opt, _, _ in (esl_setup, esl_setup_full):
        shift = 0.01 * np.abs(opt.alpha0).max()  # a design other than the analysed one
        evs.append(opt.evaluate(opt.alpha0 + shift))
    (re, full) = evs
    assert abs(re["J"] - full["J"]) <= 2 * (re["state_error"] + full["state_error"]) + 1e-15
    assert np.linalg.norm(re["dJ"] - full["dJ"]) <= 1e-6 * np.linalg.norm(full["dJ"])


@pytest.mark.parametrize(("change", "message"), [
    ({"mechanism": {"rocker_length": 0.01}}, "singular"),
    ({"mechanism": {"crank_axis": [0.0, 0.0, 0.0]}}, "non-zero"),
    ({"mechanism": {"spring": 1.0}}, "unknown key"),
    ({"mechanism": {"joint_A": [-0.05, 0.0]}}, "outside the design domain"),
    ({"mechanism": {"centre": [0.0, 0.01]}}, "between the joints"),
    ({"mechanism": {"rocker_pivot": [0.2, 0.0, 0.0]}}, "singular"),
    ({"prestretch": {"mode": "stage"}}, "prestretch.mode"),
    ({"scene": {"analysis": "optimize"}}, "optimize_dynamic"),
    ({"plate": {"variant": "lagrange"}}, "ancf"),
    ({"mechanism": {"rocker_inertia": -1.0}}, "non-negative"),
])
def test_bad_mechanism_scenes_are_rejected(change, message):
    with pytest.raises(scene.SceneError, match=message):
        scene.validate(coarse(**change))


def test_mechanism_scene_rejects_bc_and_non_vertex_joints():
    raw = coarse()
    raw["bc"] = [{"where": "left", "type": "clamped"}]
    with pytest.raises(scene.SceneError, match="joints only"):
        scene.validate(raw)
    raw = coarse(geometry={"divisions": [12, 5]})  # y = 0 is no vertex row
    with pytest.raises(scene.SceneError, match="not a mesh vertex"):
        problem.build(scene.validate(raw))
    raw = coarse(mechanism={"type": "none"})
    raw["output"] = {"figures": ["mechanism"]}
    with pytest.raises(scene.SceneError, match="'mechanism' needs"):
        scene.validate(raw)
