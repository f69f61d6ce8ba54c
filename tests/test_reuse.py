"""The reused factorization (``solver.newton = 'reuse'``, :mod:`solve.reuse`) leaves every
answer where the full Newton puts it: the matrix-free tangent is the assembled one, the
static and dynamic states agree to the solver tolerance, the design loop's objective and
gradient to what the state tolerance allows (measured here), and the volume quadrature is
the assembled area.  It also does what it is for: far fewer factorizations."""

import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401  (must precede dolfinx)

import numpy as np
import pytest
from petsc4py import PETSc

from dea_fenicsx.base import scene
from dea_fenicsx.design import optimizer, volume
from dea_fenicsx.solve import dynamics, newton, problem

ROOT = Path(__file__).parent.parent


def load(name: str) -> dict:
    return tomllib.loads((ROOT / "demos/scenes" / name).read_text())


def coarse_opt(newton_kind="reuse", **opt) -> dict:
    raw = load("planar_dea_optimize.toml")
    raw["geometry"]["divisions"] = [10, 10]
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
    raw["voltage"]["steps"] = 4
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["optimization"].update(opt)
    raw["solver"] = {"newton": newton_kind}
    # the full plate: the factorization counts below are of one tangent (on the in-plane
    # subspace every exact inertia also factorizes the out-of-plane block)
    raw["plate"]["subspace"] = "full"
    raw["output"] = {"figures": [], "fields": False}
    return raw


PETSc.Log.begin()  # the event counts below (MUMPS numeric factorizations)


def factorizations() -> int:
    return PETSc.Log.Event("MatCholFctrNum").getPerfInfo()["count"]


@pytest.mark.parametrize("variant", ["ancf", "lagrange"])
def test_matrix_free_tangent_is_the_assembled_one(variant):
    """K v by one vector assembly equals the assembled constrained tangent times v, at a
    deformed state with Dirichlet rows (ANCF with T^T K_b T, Lagrange without)."""
    raw = load("planar_dea.toml")
    raw["geometry"]["divisions"] = [6, 6]
    raw["plate"]["variant"] = variant
    setup = problem.build(scene.validate(raw))
    solver = newton.NewtonSolver(setup.model, setup.bc_dofs)
    rng = np.random.default_rng(1)
    # a planar state (the scene is on its in-plane subspace: the out-of-plane DOFs stay 0)
    free = np.setdiff1d(np.arange(len(solver.x.array)), solver.bc_local)
    solver.x.array[free] += 1e-3 * rng.standard_normal(len(free)) * 1e-2
    solver._sync(solver.x)
    setup.model.voltage.value = 3000.0
    K = solver.tangent()
    v = solver.x.duplicate()
    v.array[:] = rng.standard_normal(len(v.array))
    y1, y2 = v.duplicate(), v.duplicate()
    K.mult(v, y1)
    solver.apply_tangent(v, y2)
    assert (y1 - y2).norm() <= 1e-12 * y1.norm()


def test_dynamic_tangent_action_includes_mass_and_damping():
    """The generalized-alpha step tangent c_k K + c_m M + c_c C, matrix-free."""
    raw = load("planar_dea_dynamic.toml")
    raw["geometry"]["divisions"] = [4, 4]
    setup = problem.build(scene.validate(raw))
    params = dynamics.AlphaParameters.from_rho(0.8)
    solver = dynamics.GeneralizedAlphaSolver(setup.model, setup.bc_dofs, params,
                                             dynamics.VoltageProgram("constant", 1000.0),
                                             rayleigh=(3.0, 1e-4))
    solver.h = 1e-3
    solver._sync(solver.x)
    K = solver.tangent()
    v = solver.x.duplicate()
    v.array[:] = np.random.default_rng(2).standard_normal(len(v.array))
    y1, y2 = v.duplicate(), v.duplicate()
    K.mult(v, y1)
    solver.apply_tangent(v, y2)
    assert (y1 - y2).norm() <= 1e-12 * y1.norm()


def test_static_analysis_same_answer_fewer_factorizations():
    """The planar DEA's load programme: probes equal to 1e-10 of the frame size, the same
    stage statuses, and fewer factorizations than one per Newton iteration."""
    outs, counts = {}, {}
    for kind in ("full", "reuse"):
        raw = load("planar_dea.toml")
        raw["geometry"]["divisions"] = [8, 8]
        raw["solver"] = {"newton": kind}
        before = factorizations()
        out = problem.solve(problem.build(scene.validate(raw)))
        counts[kind] = factorizations() - before
        outs[kind] = out
    assert outs["full"].status == outs["reuse"].status == "converged"
    L = 0.04
    for name, p in outs["full"].probes.items():
        assert np.allclose(outs["reuse"].probes[name]["position"], p["position"], atol=1e-10 * L,
                           rtol=0), name
    assert counts["reuse"] < 0.6 * counts["full"], counts


def test_design_loop_same_designs_gradient_error_measured():
    """Five HJ iterations with the kept factorization; each design evaluated again with
    the full Newton: the objective agrees to the state tolerance (relative 1e-6; the
    dual-weighted estimate of its error is recorded and below it) and the gradient to
    1e-5 relative (its measured error: the adjoint's 1e-6 Krylov tolerance and the state
    residual), with a third of the full loop's factorizations at most."""
    re = optimizer.Optimizer(problem.build(scene.validate(coarse_opt("reuse"))))
    before = factorizations()
    designs, grads = [], []
    for k in range(5):
        ev_hook = re.evaluate
        seen = {}

        def spy(alpha, _ev=ev_hook, _seen=seen):
            _seen["ev"] = _ev(alpha)
            return _seen["ev"]

        re.evaluate = spy
        re.run(max_iterations=k + 1)
        designs.append(re.alpha_evaluated.copy())
        grads.append(seen["ev"]["dJ"])
    f_re = factorizations() - before
    full = optimizer.Optimizer(problem.build(scene.validate(coarse_opt("full"))))
    before = factorizations()
    J_full, g_err = [], []
    for alpha, g in zip(designs, grads, strict=True):
        ev = full.evaluate(alpha)
        J_full.append(ev["J"])
        g_err.append(np.linalg.norm(g - ev["dJ"]) / np.linalg.norm(ev["dJ"]))
    f_full = factorizations() - before
    J_re = np.array(re.history.objective)
    scale = np.abs(J_full).max()
    eps = re.settings.state_tolerance  # (the scene's default)
    assert eps == 1e-6
    assert np.abs(J_re - np.array(J_full)).max() <= eps * scale, (J_full, J_re)
    assert max(re.history.state_error) <= eps * scale
    assert max(g_err) <= 1e-5, g_err
    assert f_re <= f_full / 3, (f_re, f_full)


def test_area_quadrature_is_the_assembled_area():
    """The volume bisection's NumPy quadrature against the assembled form, on level sets
    cutting the cells in every way."""
    opt = optimizer.Optimizer(problem.build(scene.validate(coarse_opt())))
    model = opt.setup.model
    quad = volume.AreaQuadrature(model)
    E = opt.rbf.basis(model.V_phi.tabulate_dof_coordinates()[:, :2] * opt.setup.scale)
    rng = np.random.default_rng(5)
    for k in range(4):
        alpha = opt.alpha0 * (1 + 0.5 * k) + 2e-3 * rng.uniform(-1, 1, opt.alpha0.shape)
        opt.set_design(alpha)
        exact = model.electrode_area()
        assert quad.area(E @ alpha) == pytest.approx(exact, rel=1e-12)


def test_full_newton_key_reproduces_the_old_loop():
    """'full' factorizes at every Newton iteration: no kept factorization anywhere."""
    opt = optimizer.Optimizer(problem.build(scene.validate(coarse_opt("full"))))
    opt.run(max_iterations=2)
    assert opt.states.solver.reuse is None


def test_early_refactorization_same_objectives():
    """A factorization due after a design's adjoint made before it, at the converged state
    (``ReuseOptions.early_refactor``, :meth:`reuse.FactorReuse.refactor_if_due`): it is
    made, the adjoint after it (at the state it was made at) takes at most 3 Krylov
    iterations, and the objectives are those of the loop without it to the state
    tolerance (1e-8 relative)."""
    runs = {}
    raw = coarse_opt("reuse")
    # the former plate: on this coarse loop its Krylov counts make a factorization fall due
    # within 20 designs (the enhanced plate's, fewer, do not: the device is then idle)
    raw["plate"]["thickness_strain"] = "linear"
    raw["optimization"]["state_tolerance"] = 1e-8  # (states as exact as the comparison)
    for early in (False, True):
        opt = optimizer.Optimizer(problem.build(scene.validate(raw)))
        reuse = opt.states.solver.reuse
        reuse.options.early_refactor = early
        # the adjoints to 1e-8 (the default 1e-6 leaves the gradient 1e-6 off, and the two
        # loops' designs would differ by that, not by what the device changes)
        reuse.options.adjoint_rtol = 1e-8
        fresh, flag = [], [False]
        due, adjoint = reuse.refactor_if_due, reuse.adjoint

        def spy_due(_due=due, _flag=flag):
            _flag[0] = _due()
            return _flag[0]

        def spy_adjoint(*a, _adjoint=adjoint, _flag=flag, _fresh=fresh, **k):
            its = _adjoint(*a, **k)
            if _flag[0]:
                _fresh.append(its)
            _flag[0] = False
            return its

        reuse.refactor_if_due, reuse.adjoint = spy_due, spy_adjoint
        opt.run(max_iterations=20)
        runs[early] = (np.array(opt.history.objective), reuse.early_refactorizations, fresh)
    (J0, n0, _), (J1, n1, fresh) = runs[False], runs[True]
    assert n0 == 0 and n1 >= 1 and len(fresh) == n1
    assert max(fresh) <= 3, fresh
    assert len(J0) == len(J1)
    assert np.abs(J0 - J1).max() <= 1e-8 * np.abs(J0).max(), (J0, J1)


def test_goal_correction_same_objectives():
    """The last correction of a state solve with an objective goal solved to what the goal
    still needs (``ReuseOptions.goal_eta``) instead of landing 1e-4 below the residual
    tolerance: the same designs' objectives to the state tolerance (1e-6 relative, the
    dual-weighted estimate recorded below it).  (Its Krylov iterations: see
    demos/bench_design_loop.py.)"""
    runs = {}
    for goal_eta in (0.0, 0.1):
        opt = optimizer.Optimizer(problem.build(scene.validate(coarse_opt("reuse"))))
        reuse = opt.states.solver.reuse
        reuse.options.goal_eta = goal_eta
        opt.run(max_iterations=6)
        runs[goal_eta] = (np.array(opt.history.objective), max(opt.history.state_error),
                          reuse.krylov_iterations)
    (J0, _, k0), (J1, err1, k1) = runs[0.0], runs[0.1]
    scale = np.abs(J0).max()
    assert len(J0) == len(J1) == 6
    assert k0 != k1  # the device was at work
    eps = opt.settings.state_tolerance
    assert np.abs(J0 - J1).max() <= eps * scale, (J0, J1)
    assert err1 <= eps * scale
