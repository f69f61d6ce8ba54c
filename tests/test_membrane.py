"""The membrane kinematics (``plate.variant = 'membrane'``): r0 in vector Lagrange, plane
stress with the thickness stretch condensed (docs/model.md, "The membrane").

Checks that can fail: the equibiaxial closed form (incompressible: the Zhao-Suo curve and
its pull-in; compressible: the homogeneous solution with S33 = 0), the patch test (an
affine state, also on a tilted plane, is reproduced to round-off), Taylor tests (residual
vs energy, tangent vs residual), the condensation error at the scenes' bulk ratios, the
agreement with the ANCF plate on the planar DEA, the optimization gradient, and what a
scene that needs bending stiffness gets.
"""

import copy
import sys
import tomllib
from pathlib import Path

import dolfinx.mesh as dmesh
import numpy as np
import pytest
from mpi4py import MPI

from dea_fenicsx.base import mesh as meshes
from dea_fenicsx.base import scene
from dea_fenicsx.base.plan import as_plan
from dea_fenicsx.physics import forms, kinematics
from dea_fenicsx.physics import mesh as dolfinx_mesh
from dea_fenicsx.solve import newton, problem

sys.path.insert(0, str(Path(__file__).parent))
from test_equibiaxial import (  # noqa: E402
    MU,
    PHI_SCALE,
    A,
    closed_form_ebar,
    membrane_scene,
    stretch_at,
)

ROOT = Path(__file__).parent.parent
EPS = 4.7 * scene.EPS0


def _scene(name: str, **plate) -> dict:
    raw = tomllib.loads((ROOT / "demos" / "scenes" / f"{name}.toml").read_text())
    raw["plate"].update(plate)
    raw["output"] = {"figures": [], "fields": False}
    return raw


def _curve(out):
    hist = out.history
    return [(V / PHI_SCALE, 1 + u[0] / A, u) for V, u in
            zip(hist["voltage"], hist["probes"]["corner"], strict=True)]


def test_equibiaxial_incompressible_closed_form():
    """eps (Phi/H)^2 / mu = lambda^-2 - lambda^-8 at every step, to round-off."""
    out = problem.solve(problem.build(scene.validate(
        membrane_scene("incompressible", 0.68, 8, "membrane"))))
    assert out.status == "converged"
    for ebar, lam, u in _curve(out):
        assert abs(u[0] - u[1]) < 1e-12 * A
        assert abs(closed_form_ebar(lam) - ebar) < 1e-11 * ebar, (ebar, lam)


def test_equibiaxial_incompressible_pull_in():
    """Converged just below Phi_c = 0.687365 H sqrt(mu/eps); above it the voltage stage
    stops at the limit point, reported as an electromechanical instability, within 0.1 %
    of the closed-form pull-in voltage."""
    below = problem.solve(problem.build(scene.validate(
        membrane_scene("incompressible", 0.686, 6, "membrane"))))
    assert below.status == "converged"
    above = problem.solve(problem.build(scene.validate(
        membrane_scene("incompressible", 0.70, 6, "membrane"))))
    assert above.status == "electromechanical_instability", above.message
    v_last = above.stage_results[-1].steps[-1].voltage / PHI_SCALE
    assert 0.687365 * (1 - 1e-3) < v_last < 0.687365 * (1 + 1e-6), v_last


def test_equibiaxial_compressible_homogeneous_solution():
    """logJ, lam/mu = 1000: the membrane reproduces the homogeneous state with S33 = 0
    (electrostatic term included) -- the condensed thickness stretch is the exact one."""
    out = problem.solve(problem.build(scene.validate(
        membrane_scene("logJ", 0.68, 8, "membrane"))))
    assert out.status == "converged"
    for ebar, lam, _ in _curve(out):
        assert abs(lam - stretch_at("logJ", 1000.0 * MU, ebar)) < 1e-9, ebar


def _max_normal_stress(model) -> float:
    """max |lambda3 dOmega/dlambda3| [Pa] over the quadrature points (0 for the exact
    condensation)."""
    import basix
    import dolfinx.fem as fem

    msh = model.space.mesh
    pts, _ = basix.make_quadrature(msh.basix_cell(), model.quadrature_degree)
    expr = fem.Expression(model.normal_stress, pts)
    cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    return float(np.abs(expr.eval(msh, cells)).max())


@pytest.mark.parametrize("bulk_ratio", [1000.0, 10.0])
def test_condensation_error_is_round_off(bulk_ratio):
    """On the converged planar DEA membrane (prestretch 2, partial electrode at 5 kV) the
    normal stress left by the unrolled Newton iterations of the plane-stress condition is
    round-off: below 1e-10 mu for lam/mu = 1000 (the scenes' ratio) and 10."""
    raw = _scene("planar_dea_membrane")
    raw["geometry"]["divisions"] = [6, 6]
    raw["electrode"]["heaviside_width"] = 7e-3
    raw["voltage"]["steps"] = 2
    raw["material"]["bulk_ratio"] = bulk_ratio
    setup = problem.build(scene.validate(raw))
    out = problem.solve(setup)
    assert out.status == "converged"
    assert setup.model.voltage.value == 5000.0
    assert _max_normal_stress(setup.model) < 1e-10 * MU * 0.45


@pytest.mark.parametrize(("law", "cell_type", "distortion"),
                         [("logJ", "quadrilateral", 0.25), ("penalty", "triangle", 0.2),
                          ("incompressible", "quadrilateral", 0.25)])
def test_patch_test_affine_state_is_exact(law, cell_type, distortion):
    """A homogeneous state r0 = A X on a tilted plane (any 3 x 2 map A of full rank: the
    membrane energy is frame invariant), with a voltage, is reproduced to round-off in the
    interior of a distorted mesh from a perturbed start, Dirichlet values on the boundary."""
    pm = meshes.rectangle(0, 0, 1, 1, 4, 4, cell_type=cell_type, distortion=distortion, seed=3)
    msh = dolfinx_mesh.to_dolfinx(pm, MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, "membrane", 2)
    m = forms.PlateModel(space, 0.01, forms.Material(MU, 1000.0 * MU, law, eps=EPS),
                         quadrature_degree=4)
    m.voltage.value = 0.3 * 0.01 * np.sqrt(MU / EPS)
    msh.topology.create_connectivity(1, 2)
    facets = dmesh.exterior_facet_indices(msh.topology)
    bdofs = np.concatenate([space.dofs("r", c, 1, facets) for c in range(3)])
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    Amap = R @ np.array([[1.2, 0.1, 0.0], [0.05, 1.1, 0.0], [0.0, 0.0, 1.0]])
    exact = space.affine_values(Amap)
    # converged on rtol = 1e-12 only (the default atol, 1e-13 max(mu, bulk) H L, would stop
    # this small, stiff patch at |R| ~ 1e-8, an error of 1e-12)
    solver = newton.NewtonSolver(m, bdofs, newton.NewtonOptions(atol=1e-30))
    solver.set_bc_values(exact[solver.bc_local])
    rng = np.random.default_rng(0)
    space.q.x.array[:] = exact + rng.uniform(-2e-3, 2e-3, exact.shape)
    ok, _, reason = solver.solve()
    assert ok, f"Newton failed (reason {reason})"
    err = np.abs(space.q.x.array - exact).max()
    assert err < 1e-13, err


def _taylor_model(law):
    pm = meshes.rectangle(0, 0, 0.01, 0.01, 2, 2, distortion=0.2, seed=2)
    msh = dolfinx_mesh.to_dolfinx(pm, MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, "membrane", 2)
    m = forms.PlateModel(space, 1e-3, forms.Material(MU, 1000.0 * MU, law, eps=EPS),
                         electrode="levelset", heaviside_width=3e-3)
    m.set_level_set(lambda x, y: 0.006 - x)
    m.voltage.value = 0.5 * PHI_SCALE
    rng = np.random.default_rng(1)
    space.set_affine(np.diag([1.3, 1.2, 1.0]))
    q0 = space.q.x.array + rng.uniform(-1e-4, 1e-4, space.q.x.array.shape)
    dq = rng.uniform(-1e-6, 1e-6, q0.shape)
    return m, newton.NewtonSolver(m, np.zeros(0, np.int32)), q0, dq


def _set(m, q):
    m.space.q.x.array[:] = q
    m.space.prolong()


@pytest.mark.parametrize("law", ["logJ", "incompressible"])
def test_taylor_residual_vs_energy_and_tangent_vs_residual(law):
    """|Pi(q + h dq) - Pi(q) - h R.dq| and |R(q + h dq) - R(q) - h K dq| fall like h^2
    (the residual is the energy's derivative, the tangent the residual's, through the
    condensed thickness stretch)."""
    m, solver, q0, dq = _taylor_model(law)
    _set(m, q0)
    Pi0 = m.energies()["total"]
    R0 = solver.internal_force()
    K0 = solver.tangent()
    Kdq = R0.duplicate()
    v = R0.duplicate()
    v.array[:] = dq[: len(v.array)]
    K0.mult(v, Kdq)
    rem_e, rem_r = [], []
    for h in (1.0, 0.5, 0.25, 0.125):
        _set(m, q0 + h * dq)
        rem_e.append(abs(m.energies()["total"] - Pi0 - h * R0.dot(v)))
        R = solver.internal_force()
        R.axpy(-1.0, R0)
        R.axpy(-h, Kdq)
        rem_r.append(R.norm())
    for rem in (rem_e, rem_r):
        rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
        assert np.all(rates > 1.9), (rem, rates)
    assert abs(R0.dot(v)) > 1e3 * rem_e[-1]


def test_planar_dea_agrees_with_the_ancf_plate():
    """The same film, frame, electrode and voltage as the ANCF plate of planar_dea.toml,
    both on 10 x 10 cells: the probe displacements agree to 2 % (measured 0.7 % at O, 1.1 %
    at A and B: discretization level; on finer meshes docs/model.md)."""
    mem, ancf = _scene("planar_dea_membrane"), _scene("planar_dea")
    mem["geometry"]["divisions"] = ancf["geometry"]["divisions"] = [10, 10]
    out_m = problem.solve(problem.build(scene.validate(mem)))
    out_a = problem.solve(problem.build(scene.validate(ancf)))
    assert out_m.status == out_a.status == "converged"
    for name in ("O", "A", "B"):
        a = np.array(out_a.probes[name]["displacement"])
        b = np.array(out_m.probes[name]["displacement"])
        assert np.linalg.norm(a - b) < 2e-2 * np.linalg.norm(a), (name, a, b)


def test_optimization_gradient_with_the_membrane():
    """analysis = 'optimize' works with the membrane: the adjoint gradient of the level-set
    objective passes its Taylor test (second-order remainder)."""
    from test_optimize import coarse, make

    raw = coarse(max_iterations=2)
    raw["plate"].update(variant="membrane", degree=2)
    opt = make(raw)
    rng = np.random.default_rng(3)
    alpha = opt.alpha0 + 0.02 * np.abs(opt.alpha0).max() * rng.uniform(-1, 1, opt.alpha0.shape)
    ev = opt.evaluate(alpha)
    da = 1e-4 * np.abs(alpha).max() * rng.uniform(-1, 1, alpha.shape)
    rem = [abs(opt.evaluate(alpha + h * da)["J"] - ev["J"] - h * ev["dJ"] @ da)
           for h in (1.0, 0.5, 0.25)]
    assert abs(ev["dJ"] @ da) > 1e2 * rem[-1]
    assert np.all(np.log2(np.array(rem[:-1]) / np.array(rem[1:])) > 1.8), rem


def test_a_scene_that_needs_bending_fails_cleanly():
    """A cantilever under an end shear has no membrane stiffness out of plane at its
    stress-free start: Newton cannot take a step, the stage stops 'diverged' at s = 0 with
    the reference state kept (no exception, no NaN)."""
    raw = _scene("cantilever", variant="membrane", degree=2)
    raw["loads"]["steps"] = 2
    raw["solver"] = {"max_cuts": 2}
    out = problem.solve(problem.build(scene.validate(raw)))
    assert out.status == "diverged"
    assert np.all(np.isfinite(out.probes["tip"]["displacement"]))
    assert out.probes["tip"]["displacement"] == [0.0, 0.0, 0.0]


def test_scene_rules():
    as_plan(scene.load(ROOT / "demos" / "scenes" / "planar_dea_membrane.toml"))
    raw = membrane_scene("incompressible", 0.3)
    with pytest.raises(scene.SceneError, match="material.law: 'incompressible' needs"):
        as_plan(scene.validate(raw))
    dyn = _scene("planar_dea_dynamic", variant="membrane")
    with pytest.raises(scene.SceneError, match="plate.variant: the membrane has no mass"):
        as_plan(scene.validate(dyn))
    fixed = membrane_scene("logJ", 0.3, variant="membrane")
    fixed["bc"][2]["components"] = ["r_z.z"]
    with pytest.raises(scene.SceneError, match="bc.components: the membrane variant has no "
                       "field r_z"):
        problem.build(scene.validate(fixed))
    pinned = copy.deepcopy(fixed)
    pinned["bc"] = [{"where": "boundary", "type": "pinned"}]
    setup = problem.build(scene.validate(pinned))
    assert len(setup.bc_dofs) == 3 * 16  # r of the 16 boundary nodes of Q2 on 2 x 2 cells
