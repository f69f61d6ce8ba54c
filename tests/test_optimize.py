"""Electrode optimization: Taylor test of the adjoint gradient with respect to the RBF
coefficients, checkpoint/resume reproducibility, and both update schemes improving the
objective of the planar DEA."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.design import optimizer
from dea_fenicsx.solve import problem

ROOT = Path(__file__).parent.parent
BASE = tomllib.loads((ROOT / "demos/scenes/planar_dea_optimize.toml").read_text())


def coarse(**opt):
    raw = copy.deepcopy(BASE)
    raw["geometry"]["divisions"] = [10, 10]  # 4 mm: O, A, B are vertices
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
    raw["voltage"]["steps"] = 4
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["optimization"].update(opt)
    raw["output"] = {"figures": [], "fields": False}
    return raw


def make(raw):
    return optimizer.Optimizer(problem.build(scene.validate(raw)))


CASES = [{"voltage": 5000.0, "weight": 0.7}, {"voltage": 3000.0, "weight": 0.3}]


@pytest.mark.parametrize(("objective", "probes", "cases"),
                         [("probe_displacement", ["O"], []), ("probe_distance", ["A", "B"], []),
                          ("probe_displacement", ["O"], CASES)])
def test_gradient_taylor_second_order(objective, probes, cases):
    """|J(a + h da) - J(a) - h dJ.da| must fall like h^2 (FD remainder of a correct
    gradient); the volume gradient likewise.  Also for a weighted sum of load cases.
    The states are solved to the solver's tolerance (``state_tolerance = 0``): the
    smallest remainders (1e-11 m) lie below the objective accuracy the design loop asks
    for by default (1e-6 relative, tested in tests/test_reuse.py)."""
    opt = make(coarse(objective=objective, probes=probes, load_cases=cases,
                      state_tolerance=0.0))
    rng = np.random.default_rng(3)
    alpha = opt.alpha0 + 0.02 * np.abs(opt.alpha0).max() * rng.uniform(-1, 1, opt.alpha0.shape)
    ev = opt.evaluate(alpha)
    da = 1e-4 * np.abs(alpha).max() * rng.uniform(-1, 1, alpha.shape)
    hs = [1.0, 0.5, 0.25, 0.125]
    rem_J, rem_V = [], []
    for h in hs:
        e = opt.evaluate(alpha + h * da)
        rem_J.append(abs(e["J"] - ev["J"] - h * ev["dJ"] @ da))
        rem_V.append(abs(e["V"] - ev["V"] - h * ev["dV"] @ da))
    lin = abs(ev["dJ"] @ da)
    assert lin > 1e3 * rem_J[-1], (lin, rem_J)
    for rem in (rem_J, rem_V):
        rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
        assert np.all(rates > 1.8), (rem, rates)


def test_weighted_load_cases_sum():
    """J of two load cases is the weighted sum of the single-case objectives."""
    both = make(coarse(load_cases=CASES))
    rng = np.random.default_rng(5)  # an asymmetric design (the initial one gives J = 0)
    alpha = both.alpha0 + 0.05 * np.abs(both.alpha0).max() * rng.uniform(-1, 1, both.alpha0.shape)
    J = both.evaluate(alpha)["J"]
    singles = [make(coarse(load_cases=[{"voltage": c["voltage"], "weight": 1.0}]))
               .evaluate(alpha)["J"] for c in CASES]
    assert J == pytest.approx(sum(c["weight"] * j for c, j in zip(CASES, singles, strict=True)),
                              rel=1e-8)
    assert singles[0] > singles[1] > 0  # more voltage, more displacement


def test_resume_gives_the_same_answer(tmp_path):
    ck = tmp_path / "checkpoint.npz"
    straight = make(coarse(max_iterations=6, tolerance=1e-12))
    straight.run()
    first = make(coarse(max_iterations=3, tolerance=1e-12))
    first.run(ck)  # "killed" after 3 iterations
    resumed = make(coarse(max_iterations=6, tolerance=1e-12))
    assert resumed.load(ck) and resumed.iteration == 3
    resumed.run(ck)
    assert np.allclose(resumed.history.objective, straight.history.objective, rtol=1e-9, atol=0)
    assert np.allclose(resumed.alpha, straight.alpha, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("method", ["hamilton_jacobi", "mma"])
def test_update_improves_the_objective(method):
    opt = make(coarse(method=method, max_iterations=8, tolerance=1e-12))
    opt.run()
    J = opt.history.objective
    assert J[-1] > J[0] + 1e-5, J  # u_X(O) grows from the symmetric design (J0 = 0)
    V = np.array(opt.history.volume_fraction)
    assert V[-1] < V[0]  # towards the bound 0.5 from the initial 0.96
    if method == "hamilton_jacobi":  # at most volume_step per iteration
        assert np.all(np.abs(np.diff(V)) <= 0.02 + 1e-3), V


def test_objective_point_must_be_a_vertex():
    raw = coarse()
    raw["geometry"]["divisions"] = [7, 7]
    with pytest.raises(scene.SceneError, match="not a mesh vertex"):
        make(raw)
