"""Benchmark: the planar DEA on its in-plane subspace against the full ANCF plate, and the
membrane.

For each mesh (the planar DEA scene: prestretch stage, partial electrode, 5 kV) and each of
``plate.subspace = full / in_plane`` (ANCF) and the membrane (Q2, in_plane): Newton
iterations, solve time (forms compiled beforehand: JIT excluded), the time per Newton
iteration and per MUMPS factorization (linear solve time / iterations: the factorization
dominates it), the stability checks (the tangent assembled and factorized at each converged
state, for in_plane with the out-of-plane block), and the error of u_X(O): against the
full plate on the same mesh (round-off for in_plane) and against the finest full ANCF run
(discretization).

    OMP_NUM_THREADS=1 python demos/bench_subspace.py [--quick] [--out out_bench_subspace]

Writes bench_subspace.md (the table) and bench_subspace.png (solve time against error).
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401

from dea_fenicsx.base import scene
from dea_fenicsx.face import figures
from dea_fenicsx.solve import problem

HERE = Path(__file__).resolve().parent


def run(name, div, subspace):
    raw = tomllib.loads((HERE / "scenes" / f"{name}.toml").read_text())
    raw["geometry"]["divisions"] = [div, div]
    raw["plate"]["subspace"] = subspace
    raw["output"] = {"figures": [], "fields": False}
    setup = problem.build(scene.validate(raw))
    t0 = time.perf_counter()
    out = problem.solve(setup)
    wall = time.perf_counter() - t0
    assert out.status == "converged", out.message
    its = sum(r.newton_iterations for r in out.stage_results)
    tm = out.timings
    n = setup.space.Q.dofmap.index_map.size_global * setup.space.Q.dofmap.index_map_bs
    return {"case": f"{name} {subspace}", "div": div, "unknowns": n, "its": its, "solve": wall,
            "per_it": tm["newton_newton"] / its, "factor": tm["newton_linear_solve"] / its,
            "stability": tm["newton_stability"], "uO": out.probes["O"]["displacement"][0]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="10 and 20 cells only")
    ap.add_argument("--out", default="out_bench_subspace")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    divs = (10, 20) if args.quick else (10, 20, 30, 40)
    for name, sub in (("planar_dea", "full"), ("planar_dea", "in_plane"),
                      ("planar_dea_membrane", "in_plane")):  # compile every form first
        run(name, 4, sub)
    rows = [run(name, d, sub) for d in divs
            for name, sub in (("planar_dea", "full"), ("planar_dea", "in_plane"),
                              ("planar_dea_membrane", "in_plane"))]
    ref = [r for r in rows if r["case"] == "planar_dea full"][-1]["uO"]
    full = {r["div"]: r["uO"] for r in rows if r["case"] == "planar_dea full"}
    lines = ["| case | cells | unknowns | Newton its | solve [s] | per iteration [s] | "
             "factorization [s] | stability [s] | u_X(O) [m] | vs full, same mesh | "
             "vs finest full |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        same = abs(r["uO"] - full[r["div"]]) / abs(full[r["div"]])
        r["err"] = abs(r["uO"] - ref) / abs(ref)
        lines.append(f"| {r['case']} | {r['div']}x{r['div']} | {r['unknowns']} | {r['its']} | "
                     f"{r['solve']:.2f} | {r['per_it']:.3f} | {r['factor']:.3f} | "
                     f"{r['stability']:.2f} | {r['uO']:.6e} | {same:.1e} | {r['err']:.1e} |")
    table = "\n".join(lines)
    print(table)
    (out / "bench_subspace.md").write_text(
        "# The in-plane subspace and the membrane (planar DEA)\n\n" + table + "\n")
    series = []
    for case in ("planar_dea full", "planar_dea in_plane", "planar_dea_membrane in_plane"):
        rs = [r for r in rows if r["case"] == case and r["err"] > 0]
        if rs:
            series.append((case, [r["solve"] for r in rs], [r["err"] for r in rs]))
    figures.line_plot(out / "bench_subspace.png", series, xlabel="solve time [s]",
                      ylabel="relative error of u_X(O) vs the finest full ANCF run",
                      title="planar DEA: full plate, in-plane subspace, membrane", logx=True,
                      logy=True)
    print(f"\nwrote {out}/bench_subspace.md and bench_subspace.png")


if __name__ == "__main__":
    main()
