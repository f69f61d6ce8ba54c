"""Device export and sharp re-analysis: the electrode outline (contour), its SVG and DXF
files read back, the conforming quadrilateral mesh, the cell-wise indicator, ``run``'s
``output.export``, and the sharp re-analysis with the scene's own dynamic and mechanism
analysis and time-weighted objective."""

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from dea_fenicsx.base import contour, remesh
from dea_fenicsx.base.contour import loop_area
from dea_fenicsx.base.mesh import read_mesh, write_mesh
from dea_fenicsx.face import export

BOX = (-0.02, -0.02, 0.02, 0.02)
C, R, RI = (0.001, -0.002), 0.010, 0.004  # an annulus: outer radius R, hole radius RI
EXACT = np.pi * (R**2 - RI**2)


def annulus(p):
    d = np.hypot(p[:, 0] - C[0], p[:, 1] - C[1])
    return np.minimum(R - d, d - RI)


def chord_bound(s):
    """Area error bound of the outline sampled at spacing s: per closed curve the chords
    (each at most sqrt(2) s long) cut at most pi (sqrt(2) s)^2 / 6 = pi s^2 / 3."""
    return 2 * np.pi * s**2 / 3


@pytest.mark.parametrize("s", [1e-3, 2.5e-4])
def test_contour_of_an_annulus(s):
    polys = contour.electrode_polygons(annulus, BOX, s)
    assert len(polys) == 1 and len(polys[0].interiors) == 1
    assert polys[0].exterior.is_ccw and not polys[0].interiors[0].is_ccw
    assert abs(polys[0].area - EXACT) <= chord_bound(s)
    v = np.concatenate([loop for loop, _ in contour.polygon_loops(polys)])
    assert np.abs(annulus(v)).max() < 1e-15  # vertices on phi = 0 to round-off


def test_contour_meets_the_sides_and_the_full_electrode():
    # half plane x < 5 mm: the outline runs along three sides; the area is exact
    polys = contour.electrode_polygons(lambda p: 0.005 - p[:, 0], BOX, 1.3e-3)
    assert len(polys) == 1 and polys[0].area == pytest.approx(0.025 * 0.04, rel=1e-12)
    full = contour.electrode_polygons(lambda p: np.ones(len(p)), BOX, 1e-3)
    assert full[0].area == pytest.approx(0.04**2, rel=1e-14)
    assert contour.electrode_polygons(lambda p: -np.ones(len(p)), BOX, 1e-3) == []


def _svg_loops(path):
    """(loops in mm, drawing coordinates) of each <path> of an SVG."""
    root = ET.parse(path).getroot()
    out = []
    for el in root.iter("{http://www.w3.org/2000/svg}path"):
        subpaths = [s for s in el.get("d").split("Z") if s.strip()]
        out.append([np.array([[float(a), float(b)] for a, b in
                              re.findall(r"([-0-9.e]+),([-0-9.e]+)", sp)]) for sp in subpaths])
    return root, out


def test_svg_and_dxf_round_trip(tmp_path):
    s = 2.5e-4
    polys = contour.electrode_polygons(annulus, BOX, s)
    export.write_svg(polys, BOX, tmp_path / "e.svg")
    export.write_dxf(polys, BOX, tmp_path / "e.dxf")
    root, paths = _svg_loops(tmp_path / "e.svg")
    assert root.get("width") == "40mm" and root.get("viewBox") == "0 0 40 40"
    (outer, hole), = paths  # one electrode path: its outer loop and one hole
    # y points down in SVG: the outer loop is clockwise there, the hole counter-clockwise
    area_mm2 = -loop_area(outer) - loop_area(hole)
    assert area_mm2 * 1e-6 == pytest.approx(polys[0].area, rel=1e-9)  # 9 decimals in mm
    assert abs(area_mm2 * 1e-6 - EXACT) <= chord_bound(s)
    loops = export.read_dxf_loops(tmp_path / "e.dxf")  # ezdxf reads it back
    assert sorted(h for _, h in loops) == [False, True]
    area = sum(-abs(loop_area(v)) if h else abs(loop_area(v)) for v, h in loops)
    assert area == pytest.approx(polys[0].area, rel=1e-12)
    assert abs(area - EXACT) <= chord_bound(s)
    import ezdxf

    assert ezdxf.readfile(str(tmp_path / "e.dxf")).units == ezdxf.units.MM


def test_conforming_mesh(tmp_path):
    probe_on_edge = (C[0] + R, C[1])  # on the outer circle: must become an outline vertex
    cm = remesh.conforming_mesh(annulus, BOX, 2e-3, points=[(0.0, 0.015), probe_on_edge])
    pm = cm.mesh
    assert pm.cell_type == "quadrilateral" and pm.is_convex_ccw()
    poly_area = sum(p.area for p in cm.polygons)
    assert cm.electrode_area == pytest.approx(poly_area, rel=1e-13)  # outline = mesh lines
    assert pm.area() == pytest.approx(0.04**2, rel=1e-13)
    assert abs(poly_area - EXACT) <= np.pi * (2e-3) ** 2 / 3 * 2  # chords of ~h
    import shapely

    mid = pm.points[pm.cells].mean(axis=1)
    inside = shapely.contains_xy(shapely.unary_union(cm.polygons), mid[:, 0], mid[:, 1])
    assert np.array_equal(inside, cm.electrode == 1)
    for pt in [(0.0, 0.015), probe_on_edge]:
        assert pm.nearest_node(*pt)[1] < 1e-12
    remesh.write_tagged_msh(cm, tmp_path / "m.msh")
    back = read_mesh(tmp_path / "m.msh")
    assert back.num_cells == pm.num_cells and np.allclose(back.points, pm.points, atol=0)


def _scene(**electrode):
    return {
        "scene": {"name": "export_test", "analysis": "static"},
        "geometry": {"type": "rectangle", "lower": [-0.02, -0.02], "size": [0.04, 0.04],
                     "divisions": [8, 8]},
        "plate": {"variant": "ancf", "thickness": 1e-3},
        "material": {"shear_modulus": 45e3, "bulk_ratio": 100.0,
                     "relative_permittivity": 4.7},
        "electrode": electrode,
        "voltage": {"value": 4000.0, "steps": 2},
        "bc": [{"where": "left", "type": "clamped"}],
        "probe": [{"name": "P", "at": [0.02, 0.0]}, {"name": "Q", "at": [0.0, 0.01]}],
        "output": {"figures": [], "fields": False},
    }


def test_sharp_full_electrode_equals_full(tmp_path):
    from dea_fenicsx.base import scene as scene_mod
    from dea_fenicsx.solve import problem

    sharp = scene_mod.load(_scene(type="sharp", expression="1", sharp_element_size=0.01))
    s1 = problem.build(sharp)
    assert s1.model.electrode == "cells"
    o1 = problem.solve(s1)
    write_mesh(s1.plate_mesh, tmp_path / "same.msh")
    raw = _scene(type="full")
    raw["geometry"] = {"type": "mesh_file", "file": str(tmp_path / "same.msh")}
    o2 = problem.solve(problem.build(scene_mod.load(raw)))
    assert o1.status == o2.status == "converged"
    for n in ("P", "Q"):
        a, b = (np.array(o["probes"][n]["displacement"]) if isinstance(o, dict) else
                np.array(o.probes[n]["displacement"]) for o in (o1, o2))
        assert np.abs(b).max() > 1e-5
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
    assert o1.electrode_area == pytest.approx(o2.electrode_area, rel=1e-14)


def test_sharp_scene_validation(tmp_path):
    from dea_fenicsx.base import scene as scene_mod

    with pytest.raises(scene_mod.SceneError, match="electrode.design: file not found"):
        scene_mod.load(_scene(type="sharp", design=str(tmp_path / "none.npz")))
    with pytest.raises(scene_mod.SceneError, match="needs a design"):
        scene_mod.load(_scene(type="sharp"))
    bad = tmp_path / "bad.npz"
    np.savez(bad, knots=np.zeros((4, 2)))
    with pytest.raises(scene_mod.SceneError, match="alpha"):
        scene_mod.load(_scene(type="sharp", design=str(bad)))


SCENE_TOML = """
[scene]
name = "export_run"
[geometry]
lower = [-0.02, -0.02]
size = [0.04, 0.04]
divisions = [8, 8]
[plate]
thickness = 1e-3
[material]
shear_modulus = 45e3
bulk_ratio = 100.0
relative_permittivity = 4.7
[electrode]
type = "expression"
expression = "0.01 - hypot(x, y)"
[voltage]
value = 4000.0
steps = 2
[[bc]]
where = "left"
type = "clamped"
[output]
figures = []
fields = false
export = ["svg", "dxf", "msh"]
"""


def test_run_exports_atomically(tmp_path, monkeypatch):
    from dea_fenicsx.face import cli

    scene = tmp_path / "s.toml"
    scene.write_text(SCENE_TOML)
    out = tmp_path / "out"
    assert cli.main(["run", str(scene), "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"electrode.svg", "electrode.dxf", "electrode.msh", "electrode.json",
            "results.json"} <= names
    assert not [n for n in names if ".tmp-" in n]
    import json

    summary = json.loads((out / "electrode.json").read_text())
    assert summary["outer_loops"] == 1 and summary["holes"] == 0
    # the outline of the circle of radius 10 mm sampled at 0.625 mm
    assert abs(summary["electrode_area"] - np.pi * 0.01**2) <= chord_bound(
        summary["contour_spacing"])
    assert summary["mesh_electrode_area"] == pytest.approx(summary["mesh_outline_area"],
                                                           rel=1e-13)
    assert read_mesh(out / "electrode.msh").is_convex_ccw()
    # the export command on a finished run: its scene's electrode (no design.npz), into it
    (out / "electrode.svg").unlink()
    assert cli.main(["export", str(out), "--scene", str(scene), "--formats", "svg"]) == 0
    assert (out / "electrode.svg").is_file()
    assert "electrode.svg" in json.loads((out / ".dea-manifest.json").read_text())["entries"]
    assert cli.main(["export", str(tmp_path / "missing")]) == 2

    def fail(*args, **kwargs):
        raise RuntimeError("export failed")

    monkeypatch.setattr(export, "write_device_files", fail)
    out2 = tmp_path / "out2"
    assert cli.main(["run", str(scene), "--out", str(out2)]) == 1
    assert not out2.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out2")] == []


# -- the sharp re-analysis of dynamic and mechanism designs --------------------------------
def _scene_raw(name):
    import tomllib
    from pathlib import Path

    here = Path(__file__).resolve().parents[1] / "demos" / "scenes"
    return tomllib.loads((here / f"{name}.toml").read_text())


def _weighted(traj, probe, direction, steps, values, baseline=None):
    """sum_i w_i d.u_probe(t_i), w_i = x_i / sum x: the objective from the probe histories
    (independent of design.dynamic_gradient)."""
    u = np.array(traj.probes[probe])[steps]
    w = np.asarray(values, float) / np.sum(values)
    return float(w @ (u @ np.asarray(direction, float)))


def _same_mesh_smoothed(raw, res, tmp_path, expression):
    """The scene on the sharp analysis' own (conforming) mesh, read back as a mesh file,
    with the same electrode as an expression through a Heaviside of half-width 1e-9 m: at
    every quadrature point of that mesh |phi| is far above it (the outline lies on mesh
    lines), so the indicator is the sharp cell indicator."""
    from dea_fenicsx.base import scene as scene_mod
    from dea_fenicsx.solve import problem

    write_mesh(res.mesh.mesh, tmp_path / "conforming.msh")  # frame coordinates
    raw["scene"]["analysis"] = "dynamic"
    raw["geometry"] = {"type": "mesh_file", "file": str(tmp_path / "conforming.msh")}
    raw["electrode"] = {"type": "expression", "expression": expression, "heaviside_width": 1e-9}
    setup = problem.build(scene_mod.validate(raw))
    _, traj, _ = problem.analyse_dynamics(setup, keep_states=True)
    return setup, traj


def test_sharp_dynamic_reanalysis_of_an_esl_scene(tmp_path):
    """An ESL scene re-analysed sharply runs its dynamic analysis and evaluates its
    time-weighted objective: equal (to the Newton tolerance) to the objective of the
    probe histories of the same electrode on the same mesh through the smoothed path, and
    close to the cell indicator on the structured mesh whose lines carry the outline; the
    static analysis at the peak voltage (what --sharp used to run) is far from it."""
    import copy

    from dea_fenicsx.base import scene as scene_mod
    from dea_fenicsx.design import sharp
    from dea_fenicsx.solve import problem

    raw = _scene_raw("planar_dea_dynamic_optimize")
    raw["geometry"]["divisions"] = [10, 10]
    raw["dynamics"].update(dt=0.2)
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
    values = [1.0, 2.0, 3.0, 4.0, 5.0]
    raw["esl"].update(steps=[1, 2, 3, 4, 5], weights="whitening", values=values)
    raw["output"] = {"figures": [], "fields": False}
    expr = "-0.004 - x"  # the electrode x < -4 mm: its outline x = -4 mm is a mesh line
    plan = scene_mod.validate(copy.deepcopy(raw))
    res = sharp.sharp_reanalysis(plan, expression=expr, element_size=4e-3)
    assert res.analysis == "dynamic" and res.status == "converged"
    assert res.steps == [1, 2, 3, 4, 5]
    np.testing.assert_allclose(res.weights, np.array(values) / 15, rtol=1e-15)
    J = res.objective
    assert J == pytest.approx(_weighted(res.trajectory, "O", (1, 0, 0), res.steps, values),
                              rel=1e-12)
    assert J > 1e-5
    setup, traj = _same_mesh_smoothed(copy.deepcopy(raw), res, tmp_path, expr)
    assert setup.model.electrode_area() == pytest.approx(res.setup.model.electrode_area(),
                                                         rel=1e-12)
    assert _weighted(traj, "O", (1, 0, 0), res.steps, values) == pytest.approx(J, rel=1e-8)
    # the cell indicator on the structured 10 x 10 mesh (x = -4 mm is one of its lines)
    st = copy.deepcopy(raw)
    st["scene"]["analysis"] = "dynamic"
    st["electrode"] = {"type": "expression", "expression": expr, "heaviside_width": 1e-9}
    _, traj_st, _ = problem.analyse_dynamics(problem.build(scene_mod.validate(st)))
    J_st = _weighted(traj_st, "O", (1, 0, 0), res.steps, values)
    assert abs(J_st - J) < 0.05 * J  # two sharp-edged discretizations, h = 4 mm
    static = sharp.sharp_reanalysis(scene_mod.validate({**copy.deepcopy(raw), "scene": {
        **raw["scene"], "analysis": "optimize"}}), expression=expr, element_size=4e-3)
    assert static.analysis == "static" and abs(static.objective - J) > 0.3 * J


def test_sharp_reanalysis_of_a_mechanism_scene(tmp_path):
    """The RSSR ESL scene at the coarsest size (12 x 6, three steps): the sharp
    re-analysis is the mechanism's time integration (joints exact), its objective the
    weighted u_Z(P) from the rigid linkage, equal to the same electrode's on the same mesh
    through the smoothed path."""
    import copy

    from dea_fenicsx.base import scene as scene_mod
    from dea_fenicsx.design import sharp

    raw = _scene_raw("rssr_optimize")
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    values = [1.0, 2.0, 3.0]
    raw["dynamics"]["t_end"] = 0.16
    raw["esl"].update(steps=[1, 2, 3], values=values)
    raw["output"] = {"figures": [], "fields": False}
    expr = "0.012 - abs(y)"  # a band along AB, its edges y = +-12 mm on mesh lines
    res = sharp.sharp_reanalysis(scene_mod.validate(copy.deepcopy(raw)), expression=expr,
                                 element_size=6e-3)
    assert res.analysis == "dynamic" and res.status == "converged"
    assert res.setup.joints is not None
    ex = res.trajectory.extra
    assert max(max(ex["joint_residual_A"]), max(ex["joint_residual_B"])) < 1e-10
    J = res.objective
    # traj.probes of a mechanism are measured from the rigid linkage: the objective's baseline
    assert J == pytest.approx(_weighted(res.trajectory, "P", (0, 0, 1), [1, 2, 3], values),
                              rel=1e-12)
    assert J < -1e-4  # P moves down
    _, traj = _same_mesh_smoothed(copy.deepcopy(raw), res, tmp_path, expr)
    assert _weighted(traj, "P", (0, 0, 1), [1, 2, 3], values) == pytest.approx(J, rel=1e-7)
