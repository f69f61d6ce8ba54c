"""Benchmark: the ESL loops (planar A-B distance, RSSR mechanism) with the reuse devices
off and on.

Each configuration runs the ESL optimization of a scene in its own process
(``--worker``) with PETSc's event log, and prints the wall time of the loop, its split
(dynamic analyses; ESL static state solves, adjoints and updates of the inner loops), the
MUMPS numeric factorizations and back-solves of each part, the Newton iterations of the
time steps and of the ESL static solves, the Krylov iterations, the outer cycles and the
last true dynamic objective with its history.

Configurations:

* ``before``: the package of another checkout (``--before PATH``, e.g. the main branch
  before these devices), the same scene;
* ``full Newton``: a factorization per Newton iteration everywhere (``solver.newton =
  'full'``): the time steps and the ESL static solves;
* ``rebuilt solvers``: the default but the dynamic analysis's solvers built anew, and its
  initial static stages solved again, for every outer cycle
  (``solve.dynamics.KEEP_ACROSS_ANALYSES = False``);
* ``after``: the default: the ESL static problems posed with the dynamic analysis's
  Dirichlet values (before, a plate's first ESL solve fell back to the scene's stages),
  the dynamic analysis's solvers carried across the outer cycles and its
  design-independent initial state solved once; the mechanism's bordered ESL problems
  factorizing at every Newton iteration, each started by modified Newton steps on its
  case's own last factorization, and the mechanism's analyses started from the last
  one (the initial equilibrium in one step, the time steps predicted from the last
  trajectory);
* ``no stale steps``: the default without those modified Newton steps
  (``design.statemaps.STALE_STEPS = False``);
* ``no previous analysis``: the default with every mechanism analysis from its rigid
  placement and rigid predictors (``solve.mechanism.FROM_PREVIOUS``).

Run::

    python demos/bench_esl.py --scene planar --before /work/main   # A-B distance, all cycles
    python demos/bench_esl.py --scene rssr --outer 1 --before /work/main   # one RSSR cycle
    python demos/bench_esl.py --scene planar --configs "full Newton,rebuilt solvers,after"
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

from bench_design_loop import ENV, ROOT, SCENES, merge  # (this folder: the shared parts)

FILES = {"planar": "planar_dea_dynamic_distance.toml", "rssr": "rssr_optimize.toml"}

# name -> (scene overrides, module switches); "before" runs the package of --before
CONFIGS = {
    "before": ({}, {}),
    "full Newton": ({"solver": {"newton": "full"}}, {}),
    "rebuilt solvers": ({}, {"keep": False}),
    "no stale steps": ({}, {"stale": False}),
    "no previous analysis": ({}, {"previous": False}),
    "after": ({}, {}),
}


def worker(raw: dict, switches: dict) -> dict:
    """One ESL optimization in this process; returns its measurements."""
    import dolfinx_solver  # noqa: F401

    from petsc4py import PETSc

    PETSc.Log.begin()
    from dea_fenicsx.base import scene
    from dea_fenicsx.design import esl, statemaps
    from dea_fenicsx.solve import dynamics, mechanism, problem

    for key, (module, name) in (("keep", (dynamics, "KEEP_ACROSS_ANALYSES")),
                                ("stale", (statemaps, "STALE_STEPS"))):
        if key in switches:
            setattr(module, name, switches[key])
    if "previous" in switches:  # the mechanism's start from the last analysis
        mechanism.FROM_PREVIOUS.update(initial=switches["previous"],
                                       steps=switches["previous"])

    def events():
        return {k: PETSc.Log.Event(e).getPerfInfo()["count"]
                for k, e in (("fact", "MatCholFctrNum"), ("solve", "MatSolve"))}

    dyn = {"t": 0.0, "fact": 0, "solve": 0, "newton": 0, "steps": 0, "krylov": 0}
    real = problem.analyse_dynamics

    def analyse(setup, keep_states=True):  # the dynamic analyses, counted apart
        e0, t0 = events(), time.perf_counter()
        out = real(setup, keep_states)
        dyn["t"] += time.perf_counter() - t0
        e1 = events()
        dyn["fact"] += e1["fact"] - e0["fact"]
        dyn["solve"] += e1["solve"] - e0["solve"]
        dyn["newton"] += out[1].newton_iterations
        dyn["steps"] += len(out[1].t) - 1
        r = out[0].reuse  # (a kept solver's count runs on across the analyses)
        count = 0 if r is None else r.krylov_iterations
        seen = dyn.setdefault("seen", {})  # id -> (object, count): held, so ids stay unique
        dyn["krylov"] += count - seen.get(id(r), (r, 0))[1]
        seen[id(r)] = (r, count)
        return out

    problem.analyse_dynamics = analyse
    t0 = time.perf_counter()
    setup = problem.build(scene.validate(raw))
    t1, c1 = time.perf_counter(), time.process_time()
    e0 = events()
    opt, hist = esl.optimize_dynamic(setup)
    t2, c2 = time.perf_counter(), time.process_time()
    e1 = events()
    h = opt.history
    states = opt.states
    krylov = sum(r.krylov_iterations for r in getattr(states, "_reuses", {}).values())
    return {"loop": t2 - t1, "cpu": c2 - c1, "build": t1 - t0, "outer": len(hist["outer"]),
            "dynamic": dyn["t"], "state": sum(h.t_solve), "adjoint": sum(h.t_adjoint),
            "update": sum(h.t_update),
            "fact_dyn": dyn["fact"], "fact_esl": e1["fact"] - e0["fact"] - dyn["fact"],
            "solve_dyn": dyn["solve"], "solve_esl": e1["solve"] - e0["solve"] - dyn["solve"],
            "newton_dyn": dyn["newton"], "steps": dyn["steps"], "krylov_dyn": dyn["krylov"],
            "newton_esl": int(sum(h.newton_iterations)), "krylov_esl": krylov,
            "J_dyn": hist["dynamic_objective"], "inner": len(h.objective),
            "objective": h.objective[-1] if h.objective else float("nan")}


def run_config(raw: dict, switches: dict, package: Path = ROOT) -> dict | None:
    cmd = [sys.executable, __file__, "--worker", json.dumps([raw, switches])]
    env = {**ENV, "PYTHONPATH": str(package)}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        print(f"  failed: {proc.stderr.strip().splitlines()[-3:]}")
        return None
    return json.loads(lines[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--scene", choices=sorted(FILES), default="planar")
    ap.add_argument("--outer", type=int, default=0, help="outer cycles (0: the scene's)")
    ap.add_argument("--configs", default="before,after",
                    help=f"comma-separated subset of: {', '.join(CONFIGS)}")
    ap.add_argument("--before", default="", help="checkout whose package the 'before' "
                    "row runs (e.g. a worktree of the main branch)")
    ap.add_argument("--json", default="", help="also write the results to this file")
    args = ap.parse_args()
    if args.worker:
        raw, switches = json.loads(args.worker)
        res = worker(raw, switches)
        from mpi4py import MPI

        if MPI.COMM_WORLD.rank == 0:
            print(json.dumps(res))
        return
    raw = tomllib.loads((SCENES / FILES[args.scene]).read_text())
    raw["output"] = {"figures": [], "fields": False}
    if args.outer:
        raw["esl"]["max_outer"] = args.outer
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    if "before" in names and not args.before:
        names.remove("before")
        print("(no --before checkout: the 'before' row is skipped)")
    rows = []
    for name in names:
        extra, switches = CONFIGS[name]
        print(f"{args.scene}: {name} ...", flush=True)
        load0 = os.getloadavg()[0]
        package = Path(args.before).resolve() if name == "before" else ROOT
        res = run_config(merge(raw, extra), switches, package)
        if res is not None:
            res["load"] = 0.5 * (load0 + os.getloadavg()[0])
            rows.append((name, res))
            print(f"  loop {res['loop']:.1f} s", flush=True)
    head = ("| configuration | loop [s] | loop CPU [s] | dynamic [s] | ESL state [s] | "
            "adjoint [s] | update [s] | factorizations dyn / ESL | back-solves dyn / ESL | "
            "Newton dyn / ESL | Krylov dyn / ESL | outer | last J_dyn | load |")
    print()
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for name, r in rows:
        print(f"| {name} | {r['loop']:.1f} | {r.get('cpu', float('nan')):.1f} | "
              f"{r['dynamic']:.1f} | {r['state']:.1f} | "
              f"{r['adjoint']:.1f} | {r['update']:.1f} | {r['fact_dyn']} / {r['fact_esl']} | "
              f"{r['solve_dyn']} / {r['solve_esl']} | {r['newton_dyn']} / {r['newton_esl']} | "
              f"{r['krylov_dyn']} / {r['krylov_esl']} | {r['outer']} | "
              f"{r['J_dyn'][-1]:.9e} | {r['load']:.1f} |")
    if len(rows) > 1:
        base = rows[0][1]
        print()
        for name, r in rows[1:]:
            dJ = max(abs(a - b) / max(abs(b), 1e-300)
                     for a, b in zip(r["J_dyn"], base["J_dyn"], strict=False))
            cpu = r.get("cpu", float("nan")) / base.get("cpu", float("nan"))
            print(f"{name} / {rows[0][0]}: loop {r['loop'] / base['loop']:.2f}x (CPU "
                  f"{cpu:.2f}x), dynamic "
                  f"{r['dynamic'] / max(base['dynamic'], 1e-9):.2f}x; dynamic objectives "
                  f"max rel. diff {dJ:.1e} over {min(len(r['J_dyn']), len(base['J_dyn']))} "
                  f"cycles")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
