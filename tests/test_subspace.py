"""Planar scenes on their in-plane subspace (``plate.subspace``).

A planar scene (in-plane loads, no out-of-plane prescribed displacement, no mechanism)
stays on the subspace where the out-of-plane coordinates are 0; holding them there must
give the full plate's answers to round-off (probes, energies, the pull-in voltage) and the
same stability verdicts: at a planar state the full tangent is block diagonal, so its
inertia is the in-plane block's plus the out-of-plane block's, which is counted too.
"""

import copy
import json
import logging
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.base.plan import as_plan, homogeneous_thickness_stretch
from dea_fenicsx.solve import newton, problem

ROOT = Path(__file__).parent.parent
SCENES = sorted((ROOT / "demos" / "scenes").glob("*.toml"))
NOT_PLANAR = {"cantilever": "load[0]", "bubble_actuator": "load[0]", "rssr_dynamic": "mechanism",
              "rssr_optimize": "mechanism", "rssr_optimize_b": "mechanism",
              "rssr_optimize_connected": "mechanism"}
sys.path.insert(0, str(Path(__file__).parent))
from test_equibiaxial import PHI_SCALE, membrane_scene  # noqa: E402


def _raw(name: str) -> dict:
    return tomllib.loads((ROOT / "demos" / "scenes" / f"{name}.toml").read_text())


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_detection_on_every_shipped_scene(path):
    plan = as_plan(scene.load(path))
    if path.stem in NOT_PLANAR:
        assert NOT_PLANAR[path.stem] in plan.planar_obstacle
        assert plan.subspace == "full"
    else:
        assert plan.planar_obstacle is None, plan.planar_obstacle
        assert plan.subspace == "in_plane"


def test_detection_rules():
    raw = membrane_scene("penalty", 0.3)
    assert as_plan(scene.validate(raw)).subspace == "in_plane"
    z_load = copy.deepcopy(raw)
    z_load["load"] = [{"type": "edge", "edge": "right", "force": [1.0, 0.0, 0.0]},
                      {"type": "point", "at": [0.01, 0.01], "force": [0.0, 0.0, 1e-3]}]
    assert "load[1]" in as_plan(scene.validate(z_load)).planar_obstacle
    z_disp = copy.deepcopy(raw)
    z_disp["bc"][0]["displacement"] = [0.0, 0.0, 1e-4]
    assert "bc[0]" in as_plan(scene.validate(z_disp)).planar_obstacle
    forced = copy.deepcopy(raw)
    forced["plate"]["subspace"] = "full"
    assert as_plan(scene.validate(forced)).subspace == "full"


def test_in_plane_is_refused_for_a_non_planar_scene(tmp_path):
    raw = _raw("cantilever")
    raw["plate"]["subspace"] = "in_plane"
    with pytest.raises(scene.SceneError, match=r"plate\.subspace: 'in_plane' needs a planar "
                       r"scene, but load\[0\] has an out-of-plane force"):
        as_plan(scene.validate(raw))
    from test_cli import _write_scene, cli

    proc = cli("run", _write_scene(tmp_path / "c.toml", raw), "--out", tmp_path / "out", code=2)
    assert "plate.subspace" in proc.stdout + proc.stderr


def _run(raw, subspace):
    raw = copy.deepcopy(raw)
    raw["plate"]["subspace"] = subspace
    setup = problem.build(scene.validate(raw))
    assert setup.space.subspace == subspace
    return setup, problem.solve(setup)


def _same(full, sub, rtol=1e-10, steps=True):
    assert full.status == sub.status
    for name, p in full.probes.items():
        a, b = np.array(p["displacement"]), np.array(sub.probes[name]["displacement"])
        assert np.abs(a - b).max() <= rtol * np.abs(a).max(), (name, a, b)
    for key, value in full.energies.items():
        assert abs(value - sub.energies[key]) <= rtol * abs(value) + 1e-300, key
    for ra, rb in zip(full.stage_results, sub.stage_results, strict=True):
        if not steps:
            break
        # (not the Newton counts: with the kept factorization, the default, the Krylov
        # corrections of the two systems differ in their last digits and so may the
        # number of corrections to reach the tolerance)
        assert [s.negative_eigenvalues for s in ra.steps] == \
            [s.negative_eigenvalues for s in rb.steps]
        assert [s.s for s in ra.steps] == [s.s for s in rb.steps]


def test_planar_dea_same_answers_as_the_full_plate():
    """Prestretch stage, partial (level-set) electrode, pinned frame: the probes and energies
    of the subspace agree with the full plate to 1e-10, step by step."""
    raw = _raw("planar_dea")
    raw["geometry"]["divisions"] = [10, 10]
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["voltage"]["steps"] = 4
    raw["output"] = {"figures": [], "fields": False}
    _, full = _run(raw, "full")
    _, sub = _run(raw, "in_plane")
    assert full.status == "converged"
    assert full.probes["O"]["displacement"][0] > 1e-4
    _same(full, sub)


@pytest.mark.parametrize("kind", ["full", "reuse"])
@pytest.mark.parametrize("variant", ["ancf", "lagrange"])
def test_pull_in_voltage_same_as_the_full_plate(variant, kind):
    """Above pull-in the equibiaxial film stops at the limit point: the same status, last
    converged voltage, probes and energies on the subspace as on the full plate, and with
    a factorization per Newton iteration (``solver.newton = 'full'``) the same step
    history.  With the kept factorization (the default) the Krylov corrections of the two
    systems differ in their last digits (so do their Newton counts), and next to the limit
    point that decides whether a trial step converges to the stable branch or is cut: the
    step histories may differ there by a cut (measured with the subspace's constant-strain
    residual, equal to round-off, ``PlateModel.residual_forms``), and the last converged
    state, next to the limit point where the tangent is nearly singular, carries the
    solver's residual amplified by its inverse (measured 2.3e-10 relative in the probes):
    there the status, the pull-in voltage and the inertias are compared."""
    raw = membrane_scene("penalty", 0.70, 6, variant)
    raw["solver"] = {"newton": kind}
    _, full = _run(raw, "full")
    _, sub = _run(raw, "in_plane")
    assert full.status == "electromechanical_instability", full.message
    v_full = full.stage_results[-1].steps[-1].voltage
    v_sub = sub.stage_results[-1].steps[-1].voltage
    assert abs(v_full - v_sub) <= 1e-10 * v_full
    assert 0.68 < v_full / PHI_SCALE < 0.6875
    if kind == "full":
        _same(full, sub)
    else:
        assert full.status == sub.status
        assert {s.negative_eigenvalues for r in full.stage_results for s in r.steps} == \
            {s.negative_eigenvalues for r in sub.stage_results for s in r.steps}


def test_inertia_counts_the_out_of_plane_block():
    """A compressed flat plate (pinned frame, 10 % equibiaxial shortening, thin and
    compressible so that its bending stiffness is small) has buckling modes: negative
    eigenvalues of the out-of-plane block only.  The subspace solver counts the same number
    as the full plate's factorization, at two states in turn (the second count reuses the
    block's MUMPS analysis, kinematics.KEEP_BLOCK_ANALYSIS)."""
    raw = _raw("planar_dea")
    raw["geometry"]["divisions"] = [8, 8]
    raw["plate"]["thickness"] = 2e-4
    raw["material"]["bulk_ratio"] = 1.0
    raw["prestretch"] = {"mode": "none"}
    raw["electrode"] = {"type": "full"}
    raw["output"] = {"figures": [], "fields": False}
    counts = {}
    for sub in ("full", "in_plane"):
        r = copy.deepcopy(raw)
        r["plate"]["subspace"] = sub
        setup = problem.build(scene.validate(r))
        plan = setup.plan  # the homogeneous plane-stress state of the shortened film
        solver = newton.NewtonSolver(setup.model, setup.bc_dofs)
        counts[sub] = []
        for lam in (0.9, 0.96):
            l3 = homogeneous_thickness_stretch(lam, plan.mu, plan.bulk, "logJ")
            setup.space.set_affine(np.diag([lam, lam, l3]))
            counts[sub].append((solver.converged_inertia(), solver.negative_eigenvalues()))
    assert counts["full"][0][0] > counts["full"][1][0] > 0
    assert counts["in_plane"] == counts["full"]


def test_choice_in_results_and_log(caplog):
    from dea_fenicsx.face import writer

    raw = membrane_scene("penalty", 0.3, 2)
    for sub in ("auto", "full"):
        r = copy.deepcopy(raw)
        r["plate"]["subspace"] = sub
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="dea_fenicsx"):
            setup = problem.build(scene.validate(r))
        expected = "in_plane" if sub == "auto" else "full"
        assert any(rec.levelno == logging.INFO and rec.getMessage().startswith(
            f"subspace: {expected}") for rec in caplog.records), caplog.text
        record = writer.result_record(problem.solve(setup))
        assert json.loads(json.dumps(record))["solver"]["subspace"] == expected


def _loaded_planar_state(thickness_strain: str):
    """A 6 x 6 planar DEA on its subspace at a loaded planar state (4 kV, the in-plane DOFs
    perturbed): (setup, solver, the in-plane residual form, the free DOFs, a random
    generator, the condensed parameters at the quadrature points (a function of a UFL
    expression), and ``on_q(form)``: a vector form assembled and restricted to Q)."""
    import basix
    import dolfinx.fem as fem
    import dolfinx.fem.petsc as fp
    from petsc4py import PETSc

    raw = _raw("planar_dea")
    raw["geometry"]["divisions"] = [6, 6]
    raw["plate"]["thickness_strain"] = thickness_strain
    setup = problem.build(scene.validate(raw))
    space, model = setup.space, setup.model
    assert space.subspace == "in_plane" and model.thickness_strain == thickness_strain
    space.set_affine(np.diag([2.0, 2.0, 0.25]))
    solver = newton.NewtonSolver(model, setup.bc_dofs)
    R_ufl, R_form = model.residual_forms("in_plane")
    assert solver.residual_form is R_form and R_form is not model.residual_form
    assert model.residual_forms("full")[1] is model.residual_form
    rng = np.random.default_rng(1)
    free = np.setdiff1d(np.arange(len(solver.x.array)), solver.bc_local)  # in-plane DOFs
    solver.x.array[free] += 1e-4 * rng.standard_normal(len(free))  # a planar state
    solver._sync(solver.x)
    model.voltage.value = 4000.0
    pts, _ = basix.make_quadrature(setup.mesh.basix_cell(), model.quadrature_degree)
    cells = np.arange(setup.mesh.topology.index_map(2).size_local, dtype=np.int32)

    def at_points(expr):
        return fem.Expression(expr, pts).eval(setup.mesh, cells)

    def on_q(form):
        b = fp.assemble_vector(form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        out = solver.x.duplicate()
        space.restrict_vector(b, out)
        b.destroy()
        return out.array.copy()

    return setup, solver, (R_ufl, R_form), free, rng, at_points, on_q


def test_in_plane_forms_of_the_linear_thickness_strain_are_the_constant_ones():
    """On the subspace the solver assembles residuals and tangent actions from the
    constant-thickness-strain energy (``PlateModel.residual_forms``): at a planar state the
    condensed thickness parameter is exactly 0, the residual equals the linear-strain
    model's to 1e-12 (its out-of-plane rows vanish), the matrix-free in-plane tangent the
    assembled one (the model's linear-strain tangent, kept for the out-of-plane block);
    along an out-of-plane direction the two energies' tangents do differ (the static
    condensation), which is why the inertia keeps the model's form."""
    import dolfinx.fem as fem
    import ufl

    raw = _raw("planar_dea")
    raw["geometry"]["divisions"] = [6, 6]
    enhanced = problem.build(scene.validate(raw)).model  # the default plate: beta-only forms
    assert enhanced.thickness_strain == "enhanced"
    assert enhanced.residual_forms("in_plane")[1] is not enhanced.residual_form
    setup, solver, (R_ufl, R_form), free, rng, at_points, on_q = \
        _loaded_planar_state("linear")
    space, model = setup.space, setup.model
    assert np.abs(at_points(model.thickness_parameter)).max() == 0.0

    r_lin, r_con = on_q(model.residual_form), on_q(R_form)
    scale = np.abs(r_lin).max()
    assert scale > 1e-3  # a loaded state, not an equilibrium
    assert np.abs(r_lin - r_con).max() <= 1e-12 * scale
    owned_frozen = space.frozen[space.frozen < len(r_lin)]
    assert np.abs(r_con[owned_frozen]).max() <= 1e-12 * scale

    K = solver.tangent()  # the model's (linear-strain) tangent, in-plane block
    v = solver.x.duplicate()
    v.array[:] = rng.standard_normal(len(v.array))
    y1, y2 = v.duplicate(), v.duplicate()
    K.mult(v, y1)
    solver.apply_tangent(v, y2)  # the constant-strain action
    assert (y1 - y2).norm() <= 1e-12 * y1.norm()

    # an out-of-plane direction: the two tangents differ (the thickness condensation)
    dw = fem.Function(space.W)
    vo = solver.x.duplicate()
    vo.set(0.0)
    vo.array[owned_frozen] = rng.standard_normal(len(owned_frozen))
    space.T.mult(vo, dw.x.petsc_vec)
    dw.x.scatter_forward()
    a_lin = on_q(fem.form(ufl.derivative(model._R_ufl, space.w, dw)))
    a_con = on_q(fem.form(ufl.derivative(R_ufl, space.w, dw)))
    # (measured 7e-6 of the largest entry: far above the 1e-12 of the identities above)
    assert np.abs(a_lin - a_con).max() > 1e-8 * np.abs(a_lin).max()


def test_in_plane_forms_of_the_enhanced_plate_hold_alpha_at_zero():
    """The default (enhanced) plate on the subspace assembles residuals and tangent
    actions with alpha held at 0 and beta alone condensed (``PlateModel.residual_forms``,
    ``forms.IN_PLANE_BETA_ONLY``): at a loaded planar state the condensed alpha is exactly
    0 and beta is not, the residual equals the model's own to 1e-12 (measured 9e-15), the
    matrix-free tangent action the assembled (model's) tangent on in-plane directions to
    1e-12 (measured 7e-14), and the solver uses these forms."""
    setup, solver, (_, R_form), free, rng, at_points, on_q = _loaded_planar_state("enhanced")
    model = setup.model
    alpha = at_points(model.thickness_parameter)
    beta = at_points(model.mean_thickness_parameter)
    assert np.abs(alpha).max() == 0.0 and np.abs(beta).max() > 1e-2
    # beta of the in-plane forms (its scalar Newton) is the model's (the 2 x 2 one) to
    # round-off
    beta_in = at_points(model._in_plane_beta_only()["beta"])
    assert np.abs(beta_in - beta).max() <= 1e-14

    r_model, r_sub = on_q(model.residual_form), on_q(R_form)
    scale = np.abs(r_model).max()
    assert scale > 1e-3  # a loaded state, not an equilibrium
    assert np.abs(r_model - r_sub).max() <= 1e-12 * scale

    K = solver.tangent()  # the model's tangent (2 x 2 condensation), in-plane block
    v = solver.x.duplicate()
    v.array[:] = 0.0
    v.array[free] = rng.standard_normal(len(free))
    y1, y2 = v.duplicate(), v.duplicate()
    K.mult(v, y1)
    solver.apply_tangent(v, y2)
    assert (y1 - y2).norm() <= 1e-12 * y1.norm()

