"""State maps (dea_fenicsx.design.statemaps): the plate and the mechanism behind one
interface -- forward solve, adjoint, pull-back -- giving the optimizer's objective and a
gradient of Taylor rate 2; the optimizer and the ESL loop free of mechanism branches and
of writes into the scene."""

import copy
import inspect
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.design import esl, optimizer, statemaps
from dea_fenicsx.solve import problem

ROOT = Path(__file__).parent.parent


def _raw(name):
    return tomllib.loads((ROOT / f"demos/scenes/{name}.toml").read_text())


def plate_optimizer():
    raw = _raw("planar_dea_optimize")
    raw["geometry"]["divisions"] = [10, 10]
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
    raw["voltage"]["steps"] = 4
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["optimization"]["load_cases"] = [{"voltage": 5000.0, "weight": 0.7},
                                         {"voltage": 3000.0, "weight": 0.3}]
    raw["output"] = {"figures": [], "fields": False}
    return optimizer.Optimizer(problem.build(scene.validate(raw)))


def mechanism_optimizer():
    """The RSSR scene on a 12 x 6 mesh with three ESL cases of its dynamic analysis."""
    raw = _raw("rssr_optimize")
    raw["geometry"]["divisions"] = [12, 6]
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["esl"].update(steps=[1, 2, 3], weights="uniform", values=[])
    raw["dynamics"]["t_end"] = 0.16
    raw["output"] = {"figures": [], "fields": False}
    # static solves to round-off (as tests/test_mechanism.py): the enhanced plate's director
    # length is only mu-stiff, so the default atol leaves a noise floor in J above the
    # Taylor remainders of the smaller steps
    raw["solver"] = {"atol": 1e-11}
    opt = optimizer.Optimizer(problem.build(scene.validate(raw)))
    opt.set_design(opt.alpha)
    solver, traj, _ = opt.states.analyse_dynamics()
    cases = opt.states.equivalent_static_loads(solver, traj, [1, 2, 3])
    for c in cases:
        c.weight = 1.0 / 3
    opt.set_load_cases(cases)
    return opt


def through_the_state_map(opt, alpha):
    """J and dJ/dalpha by the state map's verbs alone (serial: E^T summed locally)."""
    states, obj = opt.states, opt.objective
    states.set_design(opt.E @ alpha)
    J, dJdphi = 0.0, 0.0
    for case in states.cases:
        its = states.forward_solve(case)
        assert its >= 0
        Jc, dJdq = obj.value_and_gradient(states.space, states.baseline(obj.points, case.time))
        states.adjoint_solve(dJdq)
        J += case.weight * Jc
        dJdphi = dJdphi + case.weight * states.pullback()
    return J, opt.E.T @ dJdphi[: opt.n_owned]


@pytest.mark.parametrize(("make", "kind"), [(plate_optimizer, statemaps.PlateStateMap),
                                            (mechanism_optimizer, statemaps.MechanismStateMap)])
def test_state_map_gradient_taylor_second_order(make, kind):
    """The state map of each system gives exactly the optimizer's J and dJ/dalpha (two
    identical problems, one evaluated by ``Optimizer.evaluate``, one by the verbs), and
    that gradient has Taylor rate 2: |J(a + h da) - J(a) - h dJ.da| ~ h^2."""
    ref, opt = make(), make()
    assert type(opt.states) is kind
    rng = np.random.default_rng(3)
    alpha = opt.alpha0 + 0.02 * np.abs(opt.alpha0).max() * rng.uniform(-1, 1, opt.alpha0.shape)
    ev = ref.evaluate(alpha)
    J, dJ = through_the_state_map(opt, alpha)
    assert J == ev["J"] and np.array_equal(dJ, ev["dJ"])
    da = 1e-4 * np.abs(alpha).max() * rng.uniform(-1, 1, alpha.shape)
    rem = [abs(through_the_state_map(opt, alpha + h * da)[0] - J - h * dJ @ da)
           for h in (1.0, 0.5, 0.25, 0.125)]
    assert abs(dJ @ da) > 1e3 * rem[-1], (dJ @ da, rem)
    rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
    assert np.all(rates > 1.8), (rem, rates)


def test_no_mechanism_branch_and_no_private_solver_writes_in_the_loops():
    """The optimizer and the ESL loop talk only to the state map: no `joints` anywhere in
    them, and no private solver attribute written from design/."""
    for module in (optimizer, esl):
        src = inspect.getsource(module)
        assert "joints" not in src, module.__name__
    for module in (optimizer, esl, statemaps):
        assert "._t_done" not in inspect.getsource(module), module.__name__
    # the factory is the only place that asks which system it is
    assert inspect.getsource(statemaps).count("joints is None") == 1


def test_esl_run_leaves_the_scene_and_the_plan_unchanged():
    """optimize_dynamic drives the inner loop by an explicit budget, not by writing
    optimization.max_iterations into the scene."""
    raw = _raw("planar_dea_dynamic_optimize")
    raw["geometry"]["divisions"] = [8, 8]
    raw["levelset"].update(knots=[8, 8], holes=[2, 2], hole_radius=4e-3)
    raw["electrode"]["heaviside_width"] = 5e-3
    raw["dynamics"].update(t_end=1.0, dt=0.5)
    raw["esl"].update(steps=[1, 2], inner_iterations=2, max_outer=1)
    raw["output"] = {"figures": [], "fields": False}
    setup = problem.build(scene.validate(raw))
    data, plan = copy.deepcopy(setup.scene.data), setup.plan
    plan_copy = copy.deepcopy(plan)
    opt, hist = esl.optimize_dynamic(setup)
    assert opt.iteration == 2 and len(opt.history.objective) == 2
    assert setup.scene.data == data
    assert setup.plan is plan and plan == plan_copy
    assert opt.opt["max_iterations"] == data["optimization"]["max_iterations"]
    with pytest.raises(TypeError):
        opt.opt["max_iterations"] = 1  # the settings are read-only
