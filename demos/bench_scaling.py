"""Benchmark: cost of the static analysis of the planar DEA against its size, 1 and 2 MPI ranks.

For each mesh (n x n ANCF elements, 12 (n+1)^2 unknowns), each configuration of the linear
solver and each number of ranks, one static analysis of ``demos/scenes/planar_dea.toml``
(prestretch + voltage ramp, the scene's solver: ``solver.newton = 'reuse'``, the in-plane
subspace) is run in a fresh process (``mpiexec -n r`` for r > 1; the forms are compiled
once beforehand, so no JIT is timed) and records

* the wall and CPU time of the solve and its split (summed over the analysis): residual
  assembly, the matrix-free tangent actions of the Krylov solves, the rest of the Newton
  linear solves (back-solves, GMRES, with 'full' the factorizations), and the acceptance
  check (min det F, the tangent assembled and factorized at each converged state, the
  out-of-plane block's inertia, the polishing back-solve), per rank;
* the Newton corrections, the MUMPS factorizations (of the system, and of the
  out-of-plane block on the subspace), the Krylov iterations (``problem.linear_record``),
  the MUMPS flops and factor entries of the last factorization (deterministic, unlike
  times on a shared machine), the peak resident memory (VmHWM) per rank;
* the probe displacements (O, A, B) and u_X(O).

Configurations (``--configs``, side by side at each size): ``exact`` (the scene's default:
full-rank MUMPS), ``blr:TOL`` (``solver.blr_tolerance = TOL``: the kept factorization in
block low-rank), ``full`` (``solver.newton = 'full'``: a factorization per Newton
iteration).  It prints a table, the cost exponent between consecutive sizes
(log(t2/t1) / log(N2/N1)) and the least-squares exponent of the CPU time over the sizes
from 80x80 up, against the first configuration on 1 rank the CPU-time ratio and the
largest relative difference of the probe displacements, for 2 ranks the wall and CPU
speedups and the time per phase per rank (where the serial fraction is), the load average
of the machine at each run, and writes ``bench_scaling.md``, ``bench_scaling.json`` and
``bench_scaling.png``.

    python demos/bench_scaling.py [--max 160] [--sizes 20,40,80] [--ranks 1,2]
                                  [--configs exact,blr:1e-8] [--voltage-steps 10]
                                  [--repeat 1] [--out out_bench_scaling]

``--voltage-steps`` overrides ``voltage.steps`` of the scene (fewer steps: fewer Newton
iterations, the same per-iteration cost) so that the largest meshes fit in the time.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENE = HERE / "scenes" / "planar_dea.toml"
PHASES = ("residual", "action", "linear_solve", "stability")


def _vm_hwm() -> float:
    """Peak resident memory of this process [MiB] (VmHWM), else ru_maxrss."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def scene_raw(n: int, voltage_steps: int | None, config: str = "exact") -> dict:
    """The scene at n x n with the solver configuration ``config`` (see the module doc)."""
    raw = tomllib.loads(SCENE.read_text())
    raw["output"] = {"figures": [], "fields": False}
    raw["geometry"]["divisions"] = [n, n]
    if voltage_steps:
        raw["voltage"]["steps"] = voltage_steps
    solver = raw.setdefault("solver", {})
    if config == "full":
        solver["newton"] = "full"
    elif config.startswith("blr:"):
        solver["blr_tolerance"] = float(config[4:])
    elif config != "exact":
        raise SystemExit(f"unknown configuration '{config}' (exact, full, blr:TOL)")
    return raw


def worker(n: int, voltage_steps: int | None, out: Path, config: str = "exact") -> None:
    """One static analysis (run under mpiexec or alone); rank 0 writes the record."""
    import dolfinx_solver  # noqa: F401

    from mpi4py import MPI

    from dea_fenicsx.base import scene
    from dea_fenicsx.solve import problem

    comm = MPI.COMM_WORLD
    raw = scene_raw(n, voltage_steps, config)
    comm.Barrier()
    t0 = time.perf_counter()
    setup = problem.build(scene.validate(copy.deepcopy(raw)))
    t1 = time.perf_counter()
    c1 = time.process_time()
    res = problem.solve(setup)
    c2 = time.process_time()
    t2 = time.perf_counter()
    memory = _vm_hwm()  # the peak of the analysis
    lin = dict(res.linear or {})
    t = res.timings
    action = t.get("newton_action", 0.0)
    phases = {"residual": t["newton_residual"], "action": action,
              "linear_solve": t["newton_linear_solve"] - action + t["newton_tangent"]
              + t["newton_transfer"], "stability": t["newton_stability"]}
    phases["other"] = t["solve"] - sum(phases.values())
    rec = {"n": n, "ranks": comm.size, "config": config, "status": res.status,
           "unknowns": int(setup.space.Q.dofmap.index_map.size_global * 12),
           "newton": int(sum(r.newton_iterations for r in res.stage_results)),
           "steps": int(sum(len(r.steps) for r in res.stage_results)),
           "build": t1 - t0, "solve": t2 - t1, "cpu": c2 - c1, "phases": phases,
           "memory": memory, "linear": lin,
           "mumps": {"flops": lin.get("flops"), "factor_entries": lin.get("factor_entries"),
                     "max_front": lin.get("max_front")},
           "probes": {k: v["displacement"] for k, v in res.probes.items()}}
    recs = comm.gather(rec, root=0)
    if comm.rank == 0:
        first = dict(recs[0])
        first["per_rank"] = [{"phases": r["phases"], "memory": r["memory"], "solve": r["solve"],
                              "cpu": r["cpu"]} for r in recs]
        first["cpu"] = max(r["cpu"] for r in recs)
        first["solve"] = max(r["solve"] for r in recs)
        first["memory_total"] = sum(r["memory"] for r in recs)
        first["load"] = os.getloadavg()[0]
        out.write_text(json.dumps(first))


def run_case(n: int, ranks: int, voltage_steps: int | None, tmp: Path,
             config: str = "exact") -> dict:
    out = tmp / f"rec_{n}_{ranks}_{config.replace(':', '')}.json"
    cmd = [sys.executable, __file__, "--worker", str(n), "--json", str(out),
           "--configs", config]
    if voltage_steps:
        cmd += ["--voltage-steps", str(voltage_steps)]
    if ranks > 1:
        cmd = [str(Path(sys.executable).parent / "mpiexec"), "-n", str(ranks)] + cmd
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    load = os.getloadavg()[0]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0 or not out.exists():
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    rec = json.loads(out.read_text())
    rec["load_before"] = load
    return rec


def rel_diff(a: dict, b: dict) -> float:
    """Largest |a - b| over the probe displacements, relative to the largest |b|."""
    scale = max(abs(x) for v in b.values() for x in v) or 1.0
    return max(abs(x - y) for k in b for x, y in zip(a[k], b[k], strict=True)) / scale


def exponents(recs: list[dict], get=lambda r: r["solve"]) -> list[float | None]:
    """log(get(b)/get(a)) / log(N_b/N_a) between consecutive records (None if missing)."""
    out = [None]
    for a, b in zip(recs, recs[1:], strict=False):
        try:
            out.append(math.log(get(b) / get(a)) / math.log(b["unknowns"] / a["unknowns"]))
        except (KeyError, TypeError, ValueError, ZeroDivisionError):
            out.append(None)
    return out


def _f(x, fmt=".2f") -> str:
    return "-" if x is None else format(x, fmt)


def fit_exponent(recs: list[dict], smallest: int = 80,
                 get=lambda r: r["cpu"]) -> float | None:
    """Least-squares slope of log(get) against log(unknowns) over the records with
    n >= ``smallest`` (None with fewer than two)."""
    pts = [(math.log(r["unknowns"]), math.log(get(r))) for r in recs
           if r["n"] >= smallest and get(r)]
    if len(pts) < 2:
        return None
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    sxx = sum((x - mx) ** 2 for x, _ in pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sxx if sxx > 0 else None


def ux(r: dict) -> float:
    """u_X(O) [m] of a record."""
    return r["probes"]["O"][0]


def table(recs: list[dict], base: dict) -> list[str]:
    """The rows; ``base[n]``: the record the others are compared with (1 rank, the first
    configuration)."""
    lines = ["| mesh | ranks | configuration | unknowns | Newton its | factorizations "
             "(+ block) | Krylov its | solve [s] | CPU [s] | exp. CPU | residual | actions "
             "| factor+solve | acceptance | other | flops / factorization | factor entries "
             "| peak memory / rank [MiB] | u_X(O) [mm] | CPU ratio | wall ratio "
             "| probe rel. diff | load |",
             "|" + "---|" * 23]
    groups: dict[tuple, list] = {}
    for r in recs:
        groups.setdefault((r["ranks"], r.get("config", "exact")), []).append(r)
    expo = {}
    for rs in groups.values():
        rs.sort(key=lambda r: r["unknowns"])
        for r, c in zip(rs, exponents(rs, lambda r: r["cpu"]), strict=True):
            expo[(r["n"], r["ranks"], r.get("config", "exact"))] = c
    for r in sorted(recs, key=lambda r: (r["unknowns"], r["ranks"])):
        p = r["phases"]
        b = base.get(r["n"])
        other = b is not None and b is not r
        lin = r.get("linear", {})
        m = r.get("mumps", {})
        mem = "/".join(f"{x['memory']:.0f}" for x in r["per_rank"])
        fac = f"{lin.get('factorizations', '-')} (+ {lin.get('block_factorizations', 0)})"
        lines.append(
            f"| {r['n']}x{r['n']} | {r['ranks']} | {r.get('config', 'exact')} | "
            f"{r['unknowns']} | {r['newton']} | {fac} | {lin.get('krylov_iterations', '-')} | "
            f"{r['solve']:.1f} | {r['cpu']:.1f} | "
            f"{_f(expo[(r['n'], r['ranks'], r.get('config', 'exact'))])} | "
            + " | ".join(f"{p.get(k, 0.0):.1f}" for k in (*PHASES, "other"))
            + f" | {_f(m.get('flops'), '.3g')} | {_f(m.get('factor_entries'), '.3g')}"
            + f" | {mem} | {1e3 * ux(r):.8f}"
            + f" | {_f(b['cpu'] / r['cpu'] if other else None)}"
            + f" | {_f(b['solve'] / r['solve'] if other else None)}"
            + f" | {_f(rel_diff(r['probes'], b['probes']) if other else None, '.1e')}"
            + f" | {r['load_before']:.1f} |")
    return lines


def exponent_lines(recs: list[dict]) -> list[str]:
    """The least-squares CPU-time exponent per (ranks, configuration), sizes >= 80x80."""
    groups: dict[tuple, list] = {}
    for r in recs:
        groups.setdefault((r["ranks"], r.get("config", "exact")), []).append(r)
    lines = []
    for (ranks, config), rs in sorted(groups.items()):
        e = fit_exponent(rs)
        sizes = sorted(r["n"] for r in rs if r["n"] >= 80)
        if e is not None:
            lines.append(f"* {ranks} rank(s), {config}: CPU time ~ N^{e:.2f} (least squares "
                         f"over {', '.join(f'{n}x{n}' for n in sizes)})")
    return lines


def per_rank_lines(recs: list[dict]) -> list[str]:
    """Time per phase on each rank of the multi-rank runs (the serial fraction)."""
    lines = []
    for r in recs:
        if r["ranks"] == 1:
            continue
        lines += ["", f"{r['n']}x{r['n']}, {r.get('config', 'exact')}, {r['ranks']} ranks, "
                  "seconds per phase on each rank:", "",
                  "| rank | " + " | ".join(PHASES) + " | other | solve |",
                  "|---|" + "---|" * (len(PHASES) + 2)]
        for i, pr in enumerate(r["per_rank"]):
            lines.append(f"| {i} | " + " | ".join(f"{pr['phases'][k]:.2f}" for k in PHASES)
                         + f" | {pr['phases']['other']:.2f} | {pr['solve']:.2f} |")
    return lines


def plot(path: Path, recs: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    keys = sorted({(r["ranks"], r.get("config", "exact")) for r in recs})
    for ranks, config in keys:
        rs = sorted((r for r in recs if r["ranks"] == ranks and r.get("config", "exact")
                     == config), key=lambda r: r["unknowns"])
        n = [r["unknowns"] for r in rs]
        ax1.loglog(n, [r["cpu"] for r in rs], "o-", label=f"{ranks} rank(s), {config}: CPU")
        ax2.loglog(n, [r["memory_total"] for r in rs], "o-", label=f"{ranks} rank(s), {config}")
    if recs:
        n0 = min(r["unknowns"] for r in recs)
        t0 = min(r["cpu"] for r in recs if r["unknowns"] == n0)
        xs = [n0, max(r["unknowns"] for r in recs)]
        ax1.loglog(xs, [t0 * (x / n0) ** 1.3 for x in xs], "k:", label="N^1.3")
    ax1.set_xlabel("unknowns")
    ax1.set_ylabel("CPU time of the analysis [s]")
    ax1.legend(fontsize=7)
    ax1.set_title("static analysis, planar DEA")
    ax2.set_xlabel("unknowns")
    ax2.set_ylabel("peak memory, all ranks [MiB]")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--max", type=int, default=160, help="largest n of the n x n meshes")
    ap.add_argument("--sizes", default="", help="comma-separated n (default 20,40,80,120,160 "
                    "up to --max)")
    ap.add_argument("--ranks", default="1,2", help="comma-separated numbers of MPI ranks")
    ap.add_argument("--configs", default="exact", help="comma-separated solver configurations: "
                    "exact (the default solver), blr:TOL (solver.blr_tolerance = TOL), full "
                    "(solver.newton = 'full'); the first is the reference of the ratios")
    ap.add_argument("--voltage-steps", type=int, default=None,
                    help="override voltage.steps of the scene (default: the scene's 10)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case (the fastest is kept)")
    ap.add_argument("--out", default="out_bench_scaling")
    ap.add_argument("--from-json", default="", help="comma-separated bench_scaling.json files "
                    "to tabulate (per case the run of least CPU time) instead of running")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    configs = [c for c in args.configs.split(",") if c]
    if args.worker is not None:
        worker(args.worker, args.voltage_steps, Path(args.json), configs[0])
        return
    for c in configs:
        scene_raw(4, None, c)  # an unknown configuration stops here
    sizes = ([int(s) for s in args.sizes.split(",")] if args.sizes
             else [n for n in (20, 40, 80, 120, 160) if n <= args.max])
    ranks = [int(r) for r in args.ranks.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    recs = []
    if args.from_json:
        best: dict = {}
        for path in args.from_json.split(","):
            for rec in json.loads(Path(path).read_text()):
                key = (rec["n"], rec["ranks"], rec.get("config", "exact"))
                if key not in best or rec["cpu"] < best[key]["cpu"]:
                    best[key] = rec
        recs = list(best.values())
        sizes = []
    else:
        run_case(4, 1, args.voltage_steps, out)  # compiles the forms (cached on disk)
    for n in sizes:
        for c in configs:
            for r in ranks:
                best = None
                for _ in range(args.repeat):
                    rec = run_case(n, r, args.voltage_steps, out, c)
                    if best is None or rec["cpu"] < best["cpu"]:
                        best = rec
                recs.append(best)
                print(f"{n}x{n} {c} ranks {r}: {best['unknowns']} unknowns, {best['newton']} "
                      f"Newton its, solve {best['solve']:.2f} s, CPU {best['cpu']:.2f} s, peak "
                      f"{best['memory_total']:.0f} MiB, u_X(O) = {1e3 * ux(best):.10f} mm, "
                      f"load {best['load_before']:.1f}, {best['status']}", flush=True)
    first = configs[0] if not args.from_json else "exact"
    base = {r["n"]: r for r in recs if r["ranks"] == 1 and r.get("config", "exact") == first}
    lines = ["# Static analysis against size (planar DEA, ANCF)", "",
             f"voltage steps: {args.voltage_steps or 'scene (10)'}; times in seconds, summed "
             "over the whole analysis (slowest rank for 'solve' and 'CPU'); factorizations: "
             "MUMPS LDL^T of the system (+ of the out-of-plane block on the in-plane "
             "subspace); Krylov its = matrix-free tangent actions; peak memory per rank "
             "(VmHWM); exp. CPU = log(c2/c1)/log(N2/N1) against the previous size, same "
             "ranks and configuration; CPU = process time (on r ranks the largest; MPI "
             "waits spin, so it bounds the compute from above); CPU ratio and wall ratio "
             f"= the 1-rank '{first}' run's time over this one's (the speedup); "
             "probe rel. diff = max |u - u_ref| / max |u_ref| over the probes O, A, B "
             "against that run; load = 1-min load average before the run.", ""]
    lines += table(recs, base)
    lines += [""] + exponent_lines(recs)
    lines += per_rank_lines(recs)
    text = "\n".join(lines) + "\n"
    print(text)
    (out / "bench_scaling.md").write_text(text)
    (out / "bench_scaling.json").write_text(json.dumps(recs, indent=1))
    plot(out / "bench_scaling.png", recs)
    print(f"wrote {out}/bench_scaling.md, .json and .png")


if __name__ == "__main__":
    main()
