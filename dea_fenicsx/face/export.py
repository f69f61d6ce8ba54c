"""Device files of an electrode design: SVG and DXF outlines, the conforming ``.msh``.

What a mask cutter, a printer or another solver reads (docs/device.md):

``electrode.svg``
    The electrode outline (``base.contour``) in millimetres: one ``<path>`` per electrode
    polygon, its outer loop then its holes as further closed sub-paths (``fill-rule:
    evenodd``), and the design domain as a ``<rect>``.  SVG's y axis points down: a point
    (x, y) [m] of the scene is drawn at (1000 (x - xmin), 1000 (ymax - y)) so that the
    picture is the right way up; ``width``/``height`` are in mm (1 user unit = 1 mm).
``electrode.dxf``
    The same loops as closed ``LWPOLYLINE`` in millimetres of the scene's own coordinates
    (1000 x, 1000 y; ``$INSUNITS`` = mm): outer loops on layer ``ELECTRODE``, holes on
    ``ELECTRODE_HOLE``, the domain on ``DOMAIN``.
``electrode.msh``
    The quadrilateral mesh conforming to the outline (``base.remesh``), in metres, the
    electrode cells in physical group 1 "electrode", the passive ones in 2 "passive".

All coordinates are the scene's (frame) coordinates: the prestretched film, where the
electrode is applied; divide by ``prestretch.stretch`` for the unstretched film.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dea_fenicsx.base import contour, remesh
from dea_fenicsx.base import scene as scene_mod
from dea_fenicsx.base.plan import as_plan
from dea_fenicsx.design import sharp
from dea_fenicsx.face import outdir

FORMATS = ("svg", "dxf", "msh")
MM = 1000.0
"""Millimetres per metre."""


def write_svg(polygons, box, path) -> Path:
    """The polygons (shapely, metres) as an SVG in mm (module docstring)."""
    xmin, ymin, xmax, ymax = box
    w, h = (xmax - xmin) * MM, (ymax - ymin) * MM

    def pt(p):
        return f"{(p[0] - xmin) * MM:.9f},{(ymax - p[1]) * MM:.9f}"

    paths = []
    for loops in _polygon_loops(polygons):
        d = " ".join("M " + " L ".join(pt(p) for p in loop) + " Z" for loop, _ in loops)
        paths.append(f'  <path d="{d}" fill="black" fill-rule="evenodd" stroke="none"/>')
    text = "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:.9g}mm" height="{h:.9g}mm" '
        f'viewBox="0 0 {w:.9g} {h:.9g}">',
        "  <title>electrode</title>",
        f"  <desc>dea-fenicsx electrode outline, mm; scene origin at ({-xmin * MM:.9g}, "
        f"{ymax * MM:.9g}) mm of this drawing, y up in the scene</desc>",
        f'  <rect x="0" y="0" width="{w:.9g}" height="{h:.9g}" fill="none" stroke="gray" '
        'stroke-width="0.05"/>',
        *paths, "</svg>", ""])
    return _atomic_write_text(Path(path), text)


def write_dxf(polygons, box, path) -> Path:
    """The polygons (shapely, metres) as a DXF R2010 in mm (module docstring)."""
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010")
    doc.units = units.MM
    doc.header["$MEASUREMENT"] = 1  # metric
    for name, color in (("ELECTRODE", 1), ("ELECTRODE_HOLE", 5), ("DOMAIN", 8)):
        doc.layers.add(name, color=color)
    msp = doc.modelspace()
    xmin, ymin, xmax, ymax = box
    msp.add_lwpolyline([(xmin * MM, ymin * MM), (xmax * MM, ymin * MM), (xmax * MM, ymax * MM),
                        (xmin * MM, ymax * MM)], close=True, dxfattribs={"layer": "DOMAIN"})
    for loops in _polygon_loops(polygons):
        for loop, hole in loops:
            msp.add_lwpolyline([(x * MM, y * MM) for x, y in loop], close=True,
                               dxfattribs={"layer": "ELECTRODE_HOLE" if hole else "ELECTRODE"})
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    doc.saveas(tmp)
    tmp.replace(path)
    return path


def read_dxf_loops(path) -> list[tuple[np.ndarray, bool]]:
    """The electrode loops of a DXF written by :func:`write_dxf`: ``(vertices (k, 2) [m],
    is_hole)`` (read with ezdxf)."""
    import ezdxf

    doc = ezdxf.readfile(str(path))
    out = []
    for e in doc.modelspace().query("LWPOLYLINE"):
        layer = e.dxf.layer
        if layer in ("ELECTRODE", "ELECTRODE_HOLE"):
            pts = np.array([(p[0], p[1]) for p in e.get_points("xy")]) / MM
            out.append((pts, layer == "ELECTRODE_HOLE"))
    return out


def _polygon_loops(polygons):
    for p in polygons:
        yield [(np.asarray(p.exterior.coords)[:-1], False)] + [
            (np.asarray(r.coords)[:-1], True) for r in p.interiors]


def _atomic_write_text(path: Path, text: str) -> Path:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def contour_spacing(plan) -> float:
    """The sampling of the exported outline: 1/8 of the element size (so each closed curve's
    area is within pi s^2 / 3 of the level set's, ``base.contour``)."""
    return remesh.plan_element_size(plan) / 8


def plan_phi(plan, opt=None, alpha=None):
    """The level set (frame points -> values) of a run: the optimizer's final design, a
    sharp scene's, or the scene's shapes/expression; None for a full electrode."""
    if opt is not None:
        a = opt.alpha if alpha is None else alpha
        return contour.rbf_level_set(opt.rbf.knots, a, opt.rbf.c)
    el = plan.electrode
    if el.type == "sharp":
        return remesh.plan_level_set(plan)
    if el.type == "full":
        return None
    return lambda p: plan.level_set(p[:, 0] / plan.lam_p, p[:, 1] / plan.lam_p)


def write_device_files(plan, phi, directory, formats=None, log=None) -> dict:
    """Write ``electrode.{svg,dxf,msh}`` (``formats``, default ``plan.output.export``) of
    the level set ``phi`` (None: a full electrode) into ``directory``; returns a summary
    (file names, electrode area of the outline, loops) also written as
    ``electrode.json``."""
    import shapely

    formats = tuple(plan.output.export if formats is None else formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ValueError(f"unknown export format(s) {bad}; expected some of {FORMATS}")
    directory = Path(directory)
    box = plan.domain_box()
    full = phi if phi is not None else (lambda p: np.ones(len(p)))
    summary = {"units": {"svg": "mm", "dxf": "mm", "msh": "m"}, "coordinates": "frame",
               "prestretch": plan.lam_p, "files": []}
    if "svg" in formats or "dxf" in formats:
        s = contour_spacing(plan)
        polys = contour.electrode_polygons(full, box, s)
        summary.update(contour_spacing=s, electrode_area=float(sum(p.area for p in polys)),
                       outer_loops=len(polys), holes=sum(len(p.interiors) for p in polys))
        if "svg" in formats:
            write_svg(polys, box, directory / "electrode.svg")
            summary["files"].append("electrode.svg")
        if "dxf" in formats:
            write_dxf(polys, box, directory / "electrode.dxf")
            summary["files"].append("electrode.dxf")
    if "msh" in formats:
        if plan.electrode.type == "sharp":
            cm = remesh.sharp_electrode(plan)
        else:
            cm = remesh.conforming_mesh(full, box, remesh.plan_element_size(plan),
                                        points=plan.embedded_points, seed=plan.geometry.seed)
        tmp = directory / f".electrode.msh.tmp-{os.getpid()}.msh"
        remesh.write_tagged_msh(cm, tmp)
        tmp.replace(directory / "electrode.msh")
        summary["files"].append("electrode.msh")
        summary.update(mesh_cells=cm.mesh.num_cells, mesh_electrode_cells=int(cm.electrode.sum()),
                       mesh_electrode_area=cm.electrode_area,
                       mesh_outline_area=float(shapely.unary_union(cm.polygons).area)
                       if cm.polygons else 0.0)
    _atomic_write_text(directory / "electrode.json", json.dumps(summary, indent=1) + "\n")
    if log:
        log(f"exported {', '.join(summary['files'])} into {directory}")
    return summary


# -- the command line: dea-fenicsx export RESULT_DIR ---------------------------------------
def _result_plan(result_dir: Path, scene_path: str | None):
    record = {}
    if (result_dir / "results.json").is_file():
        record = json.loads((result_dir / "results.json").read_text())
    path = scene_path or (record.get("scene") or {}).get("file")
    if not path:
        raise scene_mod.SceneError(f"{result_dir}: results.json names no scene file; give "
                                   "--scene")
    return as_plan(scene_mod.load(path)), record


def run_export(result_dir, *, scene=None, formats=FORMATS, sharp: bool = False,
               element_size: float | None = None, log=print) -> dict:
    """Export the design of a result directory (its ``design.npz``, else the scene's own
    electrode) as device files into it (each written atomically, then added to its
    manifest), and with ``sharp`` re-analyse it on the conforming mesh
    (``design.sharp``): ``sharp.json`` with the smoothed and the sharp objective."""
    result_dir = Path(result_dir)
    if not result_dir.is_dir():
        raise FileNotFoundError(f"result directory not found: {result_dir}")
    plan, record = _result_plan(result_dir, scene)
    if element_size:
        plan = plan.replace_section("electrode", sharp_element_size=float(element_size))
    design = result_dir / "design.npz"
    phi = contour.design_level_set(design) if design.is_file() else None
    if phi is None:
        phi = plan_phi(plan)
    lock = outdir.Lock(result_dir).acquire()
    try:
        stage = outdir.sibling(result_dir, f".export-{os.getpid()}")
        stage.mkdir()
        try:
            summary = write_device_files(plan, phi, stage, formats)
            written = summary["files"] + ["electrode.json"]
            if sharp:
                summary["sharp"] = _sharp(plan, design if design.is_file() else None,
                                          record, log)
                _atomic_write_text(stage / "sharp.json",
                                   json.dumps(summary["sharp"], indent=1) + "\n")
                written.append("sharp.json")
            for name in written:
                os.replace(stage / name, result_dir / name)
        finally:
            import shutil

            shutil.rmtree(stage, ignore_errors=True)
        entries = outdir.read_manifest(result_dir)
        if entries is not None:
            manifest = json.loads((result_dir / outdir.MANIFEST).read_text())
            outdir.write_manifest(result_dir, set(entries) | set(written), manifest.get("scene"))
    finally:
        lock.release()
    log(f"exported {', '.join(written)} into {result_dir}")
    return summary


def _sharp(plan, design, record, log) -> dict:
    """The sharp re-analysis of a result's design with the scene's own analysis and
    objective (``design.sharp``), against the smoothed objective of the same design: a
    static optimization's ``final_objective`` (results.json); for an ESL optimization
    (dynamic: a plate or a mechanism) the time-weighted dynamic objective of the design
    re-evaluated on the optimizer's mesh and indicator (``sharp.smoothed_reanalysis``:
    results.json holds it only for the designs at the start of each outer cycle)."""
    expression = None if design else _expression_of(plan)
    res = sharp.sharp_reanalysis(plan, design, expression=expression)
    opt_rec = record.get("optimization") or {}
    smooth = {"objective": opt_rec.get("final_objective"),
              "electrode_fraction": opt_rec.get("final_volume_fraction"),
              "cells": (record.get("mesh") or {}).get("cells"), "source": "results.json"}
    if design is not None and res.analysis == "dynamic" and plan.optimizes:
        smooth = {**sharp.smoothed_reanalysis(plan, design), "source": "re-analysis"}
    J = smooth.get("objective")
    out = {"analysis": res.analysis + (" (mechanism)" if res.setup.joints is not None else ""),
           "objective": plan.optimization.objective, "probes": list(plan.optimization.probes),
           "smoothed": J, "sharp": res.objective,
           "relative_difference": (None if J in (None, 0) or res.objective is None
                                   else (res.objective - J) / abs(J)),
           "status": res.status, "message": res.message, "cells": res.mesh.mesh.num_cells,
           "element_size": remesh.plan_element_size(res.setup.plan),
           "electrode_fraction": res.electrode_fraction,
           "smoothed_electrode_fraction": smooth.get("electrode_fraction"),
           "smoothed_cells": smooth.get("cells"), "smoothed_source": smooth["source"]}
    if res.analysis == "dynamic":
        out.update(steps=res.steps, weights=res.weights, responses=res.responses,
                   smoothed_responses=smooth.get("responses"))
        if res.setup.joints is not None and res.trajectory is not None:
            ex = res.trajectory.extra
            out["max_joint_residual"] = max(max(ex["joint_residual_A"]),
                                            max(ex["joint_residual_B"]))
    if res.status != "converged":
        log(f"sharp re-analysis ({out['cells']} cells, {out['analysis']}) stopped: "
            f"{res.status}: {res.message}")
        return out
    log(f"sharp re-analysis ({out['cells']} cells, {out['analysis']}): objective "
        + (f"{res.objective:.6e}" if res.objective is not None else "none (no objective)")
        + (f", smoothed {J:.6e} ({100 * out['relative_difference']:+.2f} %)"
           if out["relative_difference"] is not None else ""))
    return out


def _expression_of(plan) -> str:
    el = plan.electrode
    if el.type == "expression":
        return el.expression
    raise ValueError("the result has no design.npz and its scene's electrode is not an "
                     "expression: nothing to re-analyse sharply")


def main(args) -> int:
    """``dea-fenicsx export``: exit 0 done, 2 bad input (no such directory, no scene), 3
    the sharp re-analysis stopped early (its files written, ``sharp.json`` with the
    status and no objective)."""
    import sys

    try:
        summary = run_export(args.result, scene=args.scene, formats=tuple(args.formats),
                             sharp=args.sharp, element_size=args.element_size)
    except (scene_mod.SceneError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.sharp and summary["sharp"]["status"] != "converged":
        print(f"stopped: the sharp re-analysis {summary['sharp']['status']}", file=sys.stderr)
        return 3
    return 0
