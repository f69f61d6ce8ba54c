"""Benchmark: cost of the static analysis of the planar DEA against its size, 1 and 2 MPI ranks.

For each mesh (n x n ANCF elements, 12 (n+1)^2 unknowns) and each number of ranks, one
static analysis of ``demos/scenes/planar_dea.toml`` (prestretch + voltage ramp) is run in
a fresh process (``mpiexec -n r`` for r > 1; the forms are compiled once beforehand, so
no JIT is timed) and records

* the wall time of the solve and its split (summed over the Newton iterations): residual
  assembly, tangent assembly K_b, the transfer T^T K_b T, the MUMPS factorization + solve,
  and the acceptance check (min det F and the tangent assembled and factorized at each
  converged state), per rank;
* the Newton iterations, the peak resident memory (VmHWM of /proc/self/status) per rank;
* the probe displacements (O, A, B).

It prints a table, the cost exponent between consecutive sizes
(log(t2/t1) / log(N2/N1)), for 2 ranks the speedup, the largest relative difference of the
probe displacements to the 1-rank run and the time per phase per rank (where the serial
fraction is), the load average of the machine at each run, and writes
``bench_scaling.md``, ``bench_scaling.json`` and ``bench_scaling.png``.

    python demos/bench_scaling.py [--max 160] [--sizes 20,40,80] [--ranks 1,2]
                                  [--voltage-steps 10] [--repeat 1] [--out out_bench_scaling]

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
PHASES = ("residual", "tangent", "transfer", "linear_solve", "stability")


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


def scene_raw(n: int, voltage_steps: int | None) -> dict:
    raw = tomllib.loads(SCENE.read_text())
    raw["output"] = {"figures": [], "fields": False}
    raw["geometry"]["divisions"] = [n, n]
    if voltage_steps:
        raw["voltage"]["steps"] = voltage_steps
    return raw


def worker(n: int, voltage_steps: int | None, out: Path) -> None:
    """One static analysis (run under mpiexec or alone); rank 0 writes the record."""
    import dolfinx_solver  # noqa: F401

    from mpi4py import MPI

    from dea_fenicsx.base import scene
    from dea_fenicsx.solve import problem

    comm = MPI.COMM_WORLD
    raw = scene_raw(n, voltage_steps)
    comm.Barrier()
    t0 = time.perf_counter()
    setup = problem.build(scene.validate(copy.deepcopy(raw)))
    t1 = time.perf_counter()
    c1 = time.process_time()
    res = problem.solve(setup)
    c2 = time.process_time()
    t2 = time.perf_counter()
    memory = _vm_hwm()  # the peak of the analysis (before the extra factorization below)
    # one more factorization of the final tangent, for its MUMPS statistics (deterministic,
    # unlike times on a shared machine): flops RINFOG(3), factor entries INFOG(29)
    check = problem.static_solver(setup)
    t3 = time.perf_counter()
    check.converged_inertia()
    t_fact = time.perf_counter() - t3
    fm = check.snes.getKSP().getPC().getFactorMatrix()
    mumps = {"flops": fm.getMumpsRinfog(3), "factor_entries": float(fm.getMumpsInfog(29)),
             "factor_seconds": t_fact, "max_front": int(fm.getMumpsInfog(11))}
    t = res.timings
    phases = {k: t[f"newton_{k}"] for k in PHASES}
    phases["other"] = t["solve"] - sum(phases.values())
    rec = {"n": n, "ranks": comm.size, "status": res.status,
           "unknowns": int(setup.space.Q.dofmap.index_map.size_global * 12),
           "newton": int(sum(r.newton_iterations for r in res.stage_results)),
           "steps": int(sum(len(r.steps) for r in res.stage_results)),
           "build": t1 - t0, "solve": t2 - t1, "cpu": c2 - c1, "phases": phases,
           "memory": memory, "memory_with_check": _vm_hwm(), "mumps": mumps,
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


def run_case(n: int, ranks: int, voltage_steps: int | None, tmp: Path) -> dict:
    out = tmp / f"rec_{n}_{ranks}.json"
    cmd = [sys.executable, __file__, "--worker", str(n), "--json", str(out)]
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


def table(recs: list[dict], serial: dict) -> list[str]:
    lines = ["| mesh | ranks | unknowns | Newton its | solve [s] | exp. | CPU [s] | exp. CPU "
             "| residual | tangent | T^T K T | factor+solve | acceptance | other "
             "| flops / factorization | exp. flops | factor entries | peak memory / rank [MiB] "
             "| speedup | probe rel. diff | load |",
             "|" + "---|" * 21]
    by_ranks: dict[int, list] = {}
    for r in recs:
        by_ranks.setdefault(r["ranks"], []).append(r)
    expo = {}
    for rs in by_ranks.values():
        rs.sort(key=lambda r: r["unknowns"])
        for r, e, c, f in zip(rs, exponents(rs), exponents(rs, lambda r: r["cpu"]),
                              exponents(rs, lambda r: r["mumps"]["flops"]), strict=True):
            expo[(r["n"], r["ranks"])] = (e, c, f)
    for r in sorted(recs, key=lambda r: (r["unknowns"], r["ranks"])):
        p = r["phases"]
        s = serial.get(r["n"])
        speed = f"{s['solve'] / r['solve']:.2f}" if s and r["ranks"] > 1 else "-"
        diff = f"{rel_diff(r['probes'], s['probes']):.1e}" if s and r["ranks"] > 1 else "-"
        e, c, f = expo[(r["n"], r["ranks"])]
        mem = "/".join(f"{m['memory']:.0f}" for m in r["per_rank"])
        m = r.get("mumps", {})
        cpu = r.get("cpu")  # largest over the ranks (MPI waits spin: an upper bound)
        if s and r["ranks"] > 1 and cpu and s.get("cpu"):
            speed += f" (CPU {s['cpu'] / cpu:.2f})"
        lines.append(
            f"| {r['n']}x{r['n']} | {r['ranks']} | {r['unknowns']} | {r['newton']} | "
            f"{r['solve']:.1f} | {_f(e)} | {_f(cpu, '.1f')} | "
            f"{_f(c)} | "
            + " | ".join(f"{p[k]:.1f}" for k in (*PHASES, "other"))
            + f" | {_f(m.get('flops'), '.3g')} | {_f(f)} | {_f(m.get('factor_entries'), '.3g')}"
            + f" | {mem} | {speed} | {diff} | {r['load_before']:.1f} |")
    return lines


def per_rank_lines(recs: list[dict]) -> list[str]:
    """Time per phase on each rank of the multi-rank runs (the serial fraction)."""
    lines = []
    for r in recs:
        if r["ranks"] == 1:
            continue
        lines += ["", f"{r['n']}x{r['n']}, {r['ranks']} ranks, seconds per phase on each rank:", "",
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
    for ranks in sorted({r["ranks"] for r in recs}):
        rs = sorted((r for r in recs if r["ranks"] == ranks), key=lambda r: r["unknowns"])
        n = [r["unknowns"] for r in rs]
        ax1.loglog(n, [r["solve"] for r in rs], "o-", label=f"{ranks} rank(s): solve")
        if ranks == 1:
            for k in ("tangent", "linear_solve", "stability"):
                ax1.loglog(n, [r["phases"][k] for r in rs], "--", label=f"1 rank: {k}")
        ax2.loglog(n, [r["memory_total"] for r in rs], "o-", label=f"{ranks} rank(s)")
    if recs:
        n0 = min(r["unknowns"] for r in recs)
        t0 = min(r["solve"] for r in recs if r["unknowns"] == n0)
        xs = [n0, max(r["unknowns"] for r in recs)]
        ax1.loglog(xs, [t0 * (x / n0) ** 1.3 for x in xs], "k:", label="N^1.3")
    ax1.set_xlabel("unknowns")
    ax1.set_ylabel("time [s]")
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
    ap.add_argument("--voltage-steps", type=int, default=None,
                    help="override voltage.steps of the scene (default: the scene's 10)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case (the fastest is kept)")
    ap.add_argument("--out", default="out_bench_scaling")
    ap.add_argument("--from-json", default="", help="comma-separated bench_scaling.json files "
                    "to tabulate (per case the fastest run that has the MUMPS "
                    "statistics) instead of running")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        worker(args.worker, args.voltage_steps, Path(args.json))
        return
    sizes = ([int(s) for s in args.sizes.split(",")] if args.sizes
             else [n for n in (20, 40, 80, 120, 160) if n <= args.max])
    ranks = [int(r) for r in args.ranks.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    recs, serial = [], {}
    if args.from_json:
        best: dict = {}
        for path in args.from_json.split(","):
            for rec in json.loads(Path(path).read_text()):
                key = (rec["n"], rec["ranks"])
                rank = ("mumps" not in rec, rec["solve"])  # records with flops first
                if key not in best or rank < ("mumps" not in best[key], best[key]["solve"]):
                    best[key] = rec
        recs = list(best.values())
        serial = {r["n"]: r for r in recs if r["ranks"] == 1}
        sizes = []
    else:
        run_case(4, 1, args.voltage_steps, out)  # compiles the forms (cached on disk)
    for n in sizes:
        for r in ranks:
            best = None
            for _ in range(args.repeat):
                rec = run_case(n, r, args.voltage_steps, out)
                if best is None or rec["solve"] < best["solve"]:
                    best = rec
            recs.append(best)
            if r == 1:
                serial[n] = best
            print(f"{n}x{n} ranks {r}: {best['unknowns']} unknowns, {best['newton']} Newton its, "
                  f"solve {best['solve']:.2f} s, peak {best['memory_total']:.0f} MiB, "
                  f"load {best['load_before']:.1f}, {best['status']}", flush=True)
    lines = ["# Static analysis against size (planar DEA, ANCF)", "",
             f"voltage steps: {args.voltage_steps or 'scene (10)'}; times in seconds, summed "
             "over the whole analysis (slowest rank for 'solve'); peak memory per rank; "
             "exponent = log(t2/t1)/log(N2/N1) against the previous size on the same ranks; "
             "CPU = process time (on r ranks the largest; MPI waits spin, so it bounds "
             "the compute from above); speedup = wall(1 rank) / wall(r ranks), in brackets "
             "the same with CPU times (what an idle machine would give at most); "
             "probe rel. diff = max |u_r - u_1| / max |u_1| over the probes O, A, B; "
             "load = 1-min load average before the run.", ""]
    lines += table(recs, serial)
    lines += per_rank_lines(recs)
    text = "\n".join(lines) + "\n"
    print(text)
    (out / "bench_scaling.md").write_text(text)
    (out / "bench_scaling.json").write_text(json.dumps(recs, indent=1))
    plot(out / "bench_scaling.png", recs)
    print(f"wrote {out}/bench_scaling.md, .json and .png")


if __name__ == "__main__":
    main()
