"""Benchmark: the design loop with each of its devices switched off and on.

The electrode optimization of the planar DEA, run in one go with

* ``full Newton``: a MUMPS factorization per Newton iteration (``solver.newton = 'full'``);
* ``reuse``: Newton-Krylov preconditioned by a kept factorization, refactorized when a
  problem costs more than the running average of its cycle (``'reuse'``), without the
  predictor and with the solver's own tolerance;
* ``+ predictor``: the first-order state change for the design change (one back-solve);
* ``+ tolerance``: state solves stopped at the objective's accuracy (the dual-weighted
  residual, ``optimization.state_tolerance = 1e-6``: the default; 1e-8 before 24 Dec);
* ``+ subspace``: the planar scene on its in-plane subspace (``plate.subspace``; with
  the tolerance, ``auto``), still with the linear-strain residual and the goal-blind
  last correction;
* ``+ in-plane forms``: on the subspace, residuals and tangent actions from the
  constant-strain energy (``PlateModel.residual_forms``, equal there to round-off);
* ``+ goal correction``: the last correction of a state solve with an objective goal
  solved to what the goal still needs (``ReuseOptions.goal_eta``; this is the default);
* ``+ early refactorization``: a factorization due after a design's adjoint made before
  it (``ReuseOptions.early_refactor``, not the default);
* ``2 ranks``: the default on ``mpiexec -n 2``.

The configurations before ``+ subspace`` run on the full plate (``plate.subspace =
"full"``), so that each line adds one device to the one before.

Each configuration runs in its own process (``--worker``), with PETSc's event log for
the counts.  Printed per run: wall time of the loop, its split (state solves, adjoints,
updates), MUMPS numeric factorizations, back-solves, Newton and Krylov iterations, the
factorization equivalents (loop time over the time of one factorization with its tangent
assembly, measured in the same run), iterations, stop reason and the final objective;
the figure ``bench_design_loop.png`` shows the time split and the factorization counts.

Run::

    python demos/bench_design_loop.py            # the default 20x20 scene
    python demos/bench_design_loop.py --full     # also the 40x40 scene (several minutes)
    python demos/bench_design_loop.py --quick    # a 10x10 version (about a minute)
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

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "demos" / "scenes"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}

# (label, scene changes, ranks, devices that are no scene key: see worker)
OLD = {"in_plane_forms": False, "goal_eta": 0.0, "early_refactor": False}
CONFIGS = [
    ("full Newton", {"solver": {"newton": "full"}, "plate": {"subspace": "full"}}, 1, OLD),
    ("reuse", {"solver": {"newton": "reuse"},
               "optimization": {"predictor": False, "state_tolerance": 0.0}}, 1, OLD),
    ("+ predictor", {"optimization": {"predictor": True, "state_tolerance": 0.0}}, 1, OLD),
    ("+ tolerance", {"optimization": {"state_tolerance": 1e-6}}, 1, OLD),
    ("+ subspace", {"plate": {"subspace": "in_plane"}}, 1, OLD),
    ("+ in-plane forms", {}, 1, {**OLD, "in_plane_forms": True}),
    ("+ goal correction", {}, 1, {}),
    ("+ early refactorization", {}, 1, {"early_refactor": True}),
    ("2 ranks", {}, 2, {}),
]


def merge(base: dict, extra: dict) -> dict:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    for sec, table in extra.items():
        out.setdefault(sec, {}).update(table)
    return out


def worker(raw: dict) -> dict:
    """One optimization in this process; returns its measurements.  ``raw["_devices"]``
    switches devices that are no scene key off (the defaults are on):
    ``in_plane_forms = False`` makes the solvers on the in-plane subspace use the model's
    own (linear-strain) residual form, ``goal_eta = 0`` lands the last correction of a
    goal-stopped state solve 1e-4 below the residual tolerance; ``early_refactor = True``
    switches the early refactorization on (it is off by default)."""
    import dolfinx_solver  # noqa: F401

    from mpi4py import MPI
    from petsc4py import PETSc

    PETSc.Log.begin()
    from dea_fenicsx.base import scene
    from dea_fenicsx.design import optimizer
    from dea_fenicsx.physics import forms
    from dea_fenicsx.solve import problem

    devices = raw.pop("_devices", {})
    if not devices.get("in_plane_forms", True):
        forms.PlateModel.residual_forms = lambda m, subspace="full": (m._R_ufl,
                                                                       m.residual_form)
    t0 = time.perf_counter()
    setup = problem.build(scene.validate(raw))
    opt = optimizer.Optimizer(setup)
    reuse = opt.states.solver.reuse
    for key in ("goal_eta", "early_refactor"):
        if key in devices and reuse is not None:
            setattr(reuse.options, key, devices[key])
    t1 = time.perf_counter()
    c1 = time.process_time()
    reason = opt.run()
    t2 = time.perf_counter()
    cpu = time.process_time() - c1
    fact = PETSc.Log.Event("MatCholFctrNum").getPerfInfo()
    solves = PETSc.Log.Event("MatSolve").getPerfInfo()
    solver = opt.states.solver
    tim = solver.timings
    reuse = solver.reuse
    if reuse is not None:  # a refactorization: tangent, transfer, LDL^T (+ the block's)
        per_factor = reuse.timings["factor"] / max(reuse.factorizations, 1)
    else:
        per_factor = (tim["tangent"] + tim["transfer"] + fact["time"]) / max(fact["count"], 1)
    h = opt.history
    out = {"loop": t2 - t1, "cpu": MPI.COMM_WORLD.allreduce(cpu, op=MPI.MAX),
           "build": t1 - t0, "iterations": len(h.objective), "stop": reason,
           "objective": h.objective[-1], "volume": h.volume_fraction[-1],
           "solve": sum(h.t_solve), "adjoint": sum(h.t_adjoint), "update": sum(h.t_update),
           "factorizations": fact["count"], "backsolves": solves["count"],
           "newton": int(sum(h.newton_iterations)),
           "krylov": reuse.krylov_iterations if reuse is not None else 0,
           "factor_equivalents": (t2 - t1) / per_factor if per_factor > 0 else float("nan"),
           "t_factor": per_factor, "ranks": MPI.COMM_WORLD.size}
    return out


def run_config(raw: dict, ranks: int) -> dict | None:
    cmd = [sys.executable, __file__, "--worker", json.dumps(raw)]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks), *cmd]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        print(f"  failed: {proc.stderr.strip().splitlines()[-1:]}")
        return None
    return json.loads(lines[0])


def scene_of(name: str, quick: bool) -> dict:
    raw = tomllib.loads((SCENES / name).read_text())
    raw["output"] = {"figures": [], "fields": False}
    if quick:
        raw["geometry"]["divisions"] = [10, 10]
        raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
        raw["electrode"]["heaviside_width"] = 4e-3
        raw["optimization"]["max_iterations"] = 30
    return raw


def has_key(section: str, key: str) -> bool:
    from dea_fenicsx.base import schema

    return any(k.name == key for k in schema.SECTIONS.get(section, []))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--full", action="store_true", help="also the 40x40 scene")
    ap.add_argument("--quick", action="store_true", help="a 10x10 version")
    ap.add_argument("--configs", default="", help="comma-separated subset of the configs")
    ap.add_argument("--out", default="bench_design_loop.png", help="figure file")
    args = ap.parse_args()
    if args.worker:
        res = worker(json.loads(args.worker))
        from mpi4py import MPI

        if MPI.COMM_WORLD.rank == 0:
            print(json.dumps(res))
        return
    scenes = ["planar_dea_optimize.toml"] + (["planar_dea_optimize_full.toml"] if args.full
                                             else [])
    wanted = [c.strip() for c in args.configs.split(",") if c.strip()]
    rows = []
    for name in scenes:
        base = scene_of(name, args.quick)
        raw = base
        for label, extra, ranks, devices in CONFIGS:
            raw = merge(raw, extra) if label != "2 ranks" else raw
            if wanted and label not in wanted:
                continue
            if label == "+ subspace" and not has_key("plate", "subspace"):
                continue
            print(f"{name}: {label} ...", flush=True)
            res = run_config({**raw, "_devices": devices}, ranks)
            if res is not None:
                rows.append((name, label, res))
    head = (f"{'scene':32s} {'config':23s} {'loop s':>7s} {'CPU s':>6s} {'solve':>6s} {'adj':>5s} "
            f"{'upd':>5s} {'fact':>5s} {'f-eq':>6s} {'solves':>6s} {'Newton':>6s} "
            f"{'Krylov':>6s} {'its':>4s} {'stop':>14s} {'objective':>12s}")
    print("\n" + head)
    for name, label, r in rows:
        print(f"{name:32s} {label:23s} {r['loop']:7.1f} {r['cpu']:6.1f} {r['solve']:6.1f} "
              f"{r['adjoint']:5.1f} "
              f"{r['update']:5.1f} {r['factorizations']:5d} {r['factor_equivalents']:6.0f} "
              f"{r['backsolves']:6d} {r['newton']:6d} {r['krylov']:6d} {r['iterations']:4d} "
              f"{r['stop']:>14s} {r['objective']:12.6e}")
    ref = {name: r for name, label, r in rows if label == "full Newton"}
    for name, label, r in rows:
        if name in ref and label != "full Newton":
            print(f"  {name} {label}: {ref[name]['loop'] / r['loop']:.1f}x faster, "
                  f"{ref[name]['factorizations'] / max(r['factorizations'], 1):.1f}x fewer "
                  f"factorizations, objective {r['objective'] / ref[name]['objective'] - 1:+.2e}")
    if rows:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
        labels = [f"{n.split('.')[0][-4:]}\n{lb}" for n, lb, _ in rows]
        x = range(len(rows))
        bottom = [0.0] * len(rows)
        for part in ("solve", "adjoint", "update"):
            vals = [r[part] for *_, r in rows]
            ax1.bar(x, vals, bottom=bottom, label=part)
            bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
        ax1.set_xticks(list(x), labels, fontsize=7)
        ax1.set_ylabel("wall time [s]")
        ax1.legend()
        ax1.set_title("design loop: time split")
        ax2.bar(x, [r["factorizations"] for *_, r in rows])
        ax2.set_xticks(list(x), labels, fontsize=7)
        ax2.set_yscale("log")
        ax2.set_ylabel("MUMPS factorizations")
        ax2.set_title("factorizations per run")
        fig.tight_layout()
        fig.savefig(args.out, dpi=120)
        print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
