"""Smoothed vs sharp objective of the shipped optimized designs (docs/device.md).

For each shipped optimization scene -- the static main job, the two ESL planar scenes and
the two RSSR mechanism scenes -- this script writes the scene at the size the demos use
(``--full``: the shipped scene itself) into ``OUT/scenes/``, runs it with the command line
(``dea-fenicsx run``), then re-analyses its final design on the mesh conforming to the
outline with the cell-wise sharp indicator (``dea-fenicsx export --sharp``): the scene's
own analysis (static, dynamic, the mechanism) and its own objective (for an ESL scene the
time-weighted dynamic objective of ``design.dynamic_gradient``), against the same
objective of the smoothed analysis of the same design.  It prints the table of
docs/device.md (from each run's ``sharp.json``) and writes it to ``OUT/table.json``.

    OMP_NUM_THREADS=1 python demos/bench_sharp_designs.py [--full] [--only NAME ...]
        [--out /tmp/sharp_designs] [--reuse]

``--reuse``: keep a run whose ``results.json`` is already there, and its ``sharp.json`` if
newer (then only the table is printed).
Coarse sizes (as ``demo_export_sharp.py``, ``demo_dynamic_dea.py`` and
``demo_rssr_mechanism.py`` build them): the static job on 10 x 10 (25 iterations), the
planar ESL scenes on 10 x 10 with 5 steps of 0.2 s and 3 outer x 3 inner cycles, the RSSR
on 12 x 6 with 2 outer x 3 inner cycles.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

DESIGNS = ("planar_dea_optimize", "planar_dea_dynamic_optimize", "planar_dea_dynamic_distance",
           "rssr_optimize", "rssr_optimize_b", "rssr_optimize_connected")


def coarse(name: str, raw: dict) -> dict:
    """The demos' coarse variant of a shipped optimization scene."""
    g, el = raw["geometry"], raw["electrode"]
    if name == "planar_dea_optimize":  # demo_export_sharp.py
        g["divisions"] = [10, 10]
        raw["levelset"].update(knots=[10, 10], hole_radius=3e-3)
        el["heaviside_width"] = 4e-3
        raw["voltage"]["steps"] = 5
        raw["optimization"]["max_iterations"] = 25
    elif name.startswith("planar_dea_dynamic"):  # demo_dynamic_dea.py
        g["divisions"] = [10, 10]
        raw["dynamics"].update(dt=0.2)
        el["heaviside_width"] = 4e-3
        raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
        raw["esl"].update(steps=[1, 2, 3, 4, 5], inner_iterations=3, max_outer=3)
    elif name.startswith("rssr"):  # demo_rssr_mechanism.py
        g["divisions"] = [12, 6]
        el["heaviside_width"] = 6e-3
        raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
        raw["esl"].update(inner_iterations=3, max_outer=2)
        for t in raw.get("terminal", []):  # the terminal patch must hold a 6 mm mesh vertex
            if t.get("type") == "patch":
                t["radius"] = max(t["radius"], 4e-3)
    else:
        raise ValueError(name)
    return raw


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v).__name__)


def to_toml(raw: dict) -> str:
    """A scene dict as TOML (tables, arrays of tables; nested tables inline); checked by a
    read-back."""
    out = []
    for sec, body in raw.items():
        items = [body] if isinstance(body, dict) else body
        for item in items:
            out.append(f"[{sec}]" if isinstance(body, dict) else f"[[{sec}]]")
            out += [f"{json.dumps(k)} = {_value(v)}" for k, v in item.items()]
            out.append("")
    text = "\n".join(out)
    if tomllib.loads(text) != raw:
        raise AssertionError("TOML round trip")
    return text


def cli(*args) -> tuple[int, str, float]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "dea_fenicsx.face.cli", *args], cwd=ROOT, env=env,
                       capture_output=True, text=True, check=False)
    return p.returncode, p.stdout + p.stderr, time.perf_counter() - t0


def islands(out: Path) -> dict | None:
    """The electrode components of the unconstrained set-A design (``rssr_optimize``)
    counted with the terminal of ``rssr_optimize_connected`` (its islands), and that
    design's relative temperature g / g_full under the connected scene's conductor."""
    a, c = out / "rssr_optimize", out / "rssr_optimize_connected"
    if not ((a / "design.npz").is_file() and (c / "results.json").is_file()):
        return None
    import dolfinx_solver  # noqa: F401  (before dolfinx)

    import numpy as np

    from dea_fenicsx.base import scene as scene_mod
    from dea_fenicsx.design import connectivity, optimizer
    from dea_fenicsx.solve import problem

    opt = optimizer.Optimizer(problem.build(scene_mod.load(out / "scenes" /
                                                           "rssr_optimize_connected.toml")))
    opt.set_design(np.load(a / "design.npz")["alpha"])
    rep = connectivity.report(opt)
    return {"unconstrained_with_terminal": {
        "components": rep["components"], "islands": rep["islands"],
        "component_area_fraction": rep["component_area_fraction"],
        "temperature": (rep.get("connectivity") or {}).get("temperature")},
        "connected": json.loads((c / "results.json").read_text())["design"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the shipped scenes' own sizes")
    ap.add_argument("--only", nargs="*", default=list(DESIGNS), choices=DESIGNS)
    ap.add_argument("--out", default="/tmp/sharp_designs")
    ap.add_argument("--reuse", action="store_true", help="keep existing runs and exports")
    ap.add_argument("--no-export", action="store_true", help="the optimizations only")
    args = ap.parse_args()
    size = "full" if args.full else "coarse"
    out = Path(args.out) / size
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.only:
        raw = tomllib.loads((HERE / "scenes" / f"{name}.toml").read_text())
        if not args.full:
            raw = coarse(name, raw)
        raw["output"] = {"figures": [], "fields": False}
        scene = out / "scenes" / f"{name}.toml"
        scene.write_text(to_toml(raw))
        res = out / name
        t_run = None
        if not (args.reuse and (res / "results.json").is_file()):
            code, text, t_run = cli("run", str(scene), "--out", str(res), "--no-figures",
                                    "--quiet")
            print(f"{name}: run exit {code} ({t_run:.0f} s)", flush=True)
            if code != 0:
                print(text[-2000:])
                continue
        if args.no_export:
            continue
        done = res / "sharp.json"
        t_exp = None
        if not (args.reuse and done.is_file()
                and done.stat().st_mtime > (res / "results.json").stat().st_mtime):
            code, text, t_exp = cli("export", str(res), "--sharp")
            print(f"{name}: export exit {code} ({t_exp:.0f} s)\n{text.strip()}", flush=True)
            if code != 0:
                continue
        s = json.loads((res / "sharp.json").read_text())
        design = json.loads((res / "results.json").read_text()).get("design") or {}
        rows.append({"scene": name, "size": size, **s, "t_run": t_run, "t_export": t_exp,
                     "components": design.get("components"), "islands": design.get("islands")})
    isl = islands(out)
    if isl is not None:
        u, c = isl["unconstrained_with_terminal"], isl["connected"]
        print(f"set A, terminal at joint A: unconstrained design {u['components']} "
              f"component(s), {u['islands']} island(s), g/g_full {u['temperature']:.3f}; "
              f"with the virtual conductor {c['components']} component(s), {c['islands']} "
              f"island(s), g/g_full {c['connectivity']['temperature']:.3f}")
        (out / "islands.json").write_text(json.dumps(isl, indent=1) + "\n")
    if not rows:
        return
    (out / "table.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("\n| scene | analysis | smoothed | sharp | difference | electrode fraction "
          "smoothed / sharp | mesh smoothed / sharp |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} ({size}) | {r['analysis']} | {r['smoothed']:.5e} | "
              f"{r['sharp']:.5e} | {100 * r['relative_difference']:+.2f} % | "
              f"{r['smoothed_electrode_fraction']:.4f} / {r['electrode_fraction']:.4f} | "
              f"{r['smoothed_cells']} / {r['cells']} quads (h = {1e3 * r['element_size']:g} mm) |")


if __name__ == "__main__":
    main()
