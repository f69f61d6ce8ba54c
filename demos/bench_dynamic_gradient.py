"""Benchmark: the ESL optimum against the true dynamic gradient, and esl.refine.

Runs the ESL loop of ``planar_dea_dynamic_optimize.toml`` (maximize the time-weighted
u_X(O) under a sine voltage, electrode fraction <= 0.5), then at the ESL optimum:

* the true dynamic objective and gradient (discrete adjoint of the integrator,
  ``design.dynamic_gradient``) and the ESL surrogate's gradient at the same design (the
  ESL cases of its own dynamic analysis), their KKT residuals under the volume bound (the
  L2 norm of the gradient projected on the volume-preserving directions, relative to the
  gradient's norm) and the cosine between them;
* ``--refine`` Hamilton-Jacobi iterations with the true gradient (``esl.refine``).

``--rssr``: the coarse RSSR's ESL design, the ESL and the true (adjoint) gradients and
central differences along a few directions.  Prints the tables of docs/optimization.md
and plots the dynamic objective against the wall
time of the ESL cycles and of the refinement.

    python demos/bench_dynamic_gradient.py [--quick | --coarse] [--refine 8] [--frequency F]
                                           [--out out_bench_dynamic_gradient]
    python demos/bench_dynamic_gradient.py --rssr [--directions 3] [--refine 4] [--atol 3e-11]
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401

import numpy as np

from dea_fenicsx.base import scene
from dea_fenicsx.design import dynamic_gradient as dg
from dea_fenicsx.design import esl
from dea_fenicsx.face import figures
from dea_fenicsx.solve import problem

HERE = Path(__file__).resolve().parent


def build(quick: bool, frequency: float | None = None, coarse: bool = False):
    raw = tomllib.loads((HERE / "scenes/planar_dea_dynamic_optimize.toml").read_text())
    if frequency is not None:
        raw["voltage"]["frequency"] = frequency
        raw["dynamics"].update(t_end=1.0 / frequency, dt=0.05 / frequency, rho_inf=0.8)
        raw["esl"].update(steps=[])
    if quick or coarse:  # the coarse mesh of tests/test_esl.py
        raw["geometry"]["divisions"] = [10, 10]
        raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
        raw["electrode"]["heaviside_width"] = 4e-3
    if quick:  # and its short loop
        if frequency is None:
            raw["dynamics"].update(t_end=1.0, dt=0.25)
            raw["esl"].update(steps=[1, 2, 3, 4])
        raw["esl"].update(inner_iterations=3, max_outer=3)
    raw["output"] = {"figures": [], "fields": False}
    return problem.build(scene.validate(raw)), raw


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="10x10, 4 steps (seconds)")
    ap.add_argument("--coarse", action="store_true",
                    help="10x10 with the scene's own ESL loop (10 inner, <= 10 outer)")
    ap.add_argument("--refine", type=int, default=8, help="true-gradient HJ iterations")
    ap.add_argument("--frequency", type=float, default=None,
                    help="a faster sine [Hz] (20 steps per period over one period, "
                         "rho_inf = 0.8; all steps weighted): inertia that matters")
    ap.add_argument("--rssr", action="store_true",
                    help="the coarse RSSR case instead (directional differences)")
    ap.add_argument("--directions", type=int, default=3)
    ap.add_argument("--fd-step", type=float, default=1e-4,
                    help="central-difference step on the unit knot direction [Heaviside widths]")
    ap.add_argument("--atol", type=float, default=None,
                    help="--rssr: solver.atol [N] (the scene's default if omitted; 3e-11 "
                         "makes the mechanism's initial acceleration, a second difference of "
                         "static solves over 1e-3 s, exact enough for its adjoint)")
    ap.add_argument("--out", default="out_bench_dynamic_gradient")
    args = ap.parse_args()
    if args.rssr:
        return rssr(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    setup, raw = build(args.quick, args.frequency, args.coarse)
    label = "" if args.frequency is None else f", {args.frequency:g} Hz sine"
    mesh = "x".join(map(str, raw["geometry"]["divisions"]))

    t0 = time.perf_counter()
    opt, hist = esl.optimize_dynamic(setup)
    t_esl = time.perf_counter() - t0
    n_outer = len(hist["outer"])
    n_cases = len(hist["weights"][0])
    static_solves = sum(hist["inner_iterations"]) * n_cases

    # the true gradient and the ESL gradient at the ESL optimum
    alpha_esl = opt.alpha.copy()
    G = dg.DynamicGradient(opt)
    t1 = time.perf_counter()
    ev = G.evaluate(alpha_esl)
    t_grad = time.perf_counter() - t1
    kkt_true = dg.kkt_residual(opt, ev["dJdphi"], ev["dVdphi"], ev["V"])
    surrogate = dg.esl_gradient(opt)
    kkt_esl = dg.kkt_residual(opt, surrogate["dJdphi"], ev["dVdphi"], ev["V"])
    kx_true = dg.knot_kkt(opt, ev["dJ"], ev["dV"], ev["V"])
    kx_esl = dg.knot_kkt(opt, opt._chain(surrogate["dJdphi"]), ev["dV"], ev["V"])
    a, b = ev["dJdphi"], surrogate["dJdphi"]
    kb_true = dg.boundary_kkt(opt, ev["density"])
    kb_esl = dg.boundary_kkt(opt, surrogate["density"])
    aa, bb = dg.l2_dot(opt, a, a), dg.l2_dot(opt, b, b)
    cosine = dg.l2_dot(opt, a, b) / np.sqrt(aa * bb) if aa * bb > 0 else float("nan")
    ev0 = G.evaluate(opt.alpha0)  # the scale: the gradient norm at the initial design
    g0 = dg.kkt_residual(opt, ev0["dJdphi"], ev0["dVdphi"], ev0["V"])["gradient_norm"]
    opt.alpha = alpha_esl.copy()

    rec = dg.refine(opt, args.refine)
    best = rec["best_iteration"]
    pick = best if best is not None else len(rec["objective"]) - 1
    which = f"best at {best}" if best is not None else "none feasible: the last"
    diff = np.sqrt(dg.l2_dot(opt, a - b, a - b) / aa) if aa > 0 else float("nan")
    ea, eb = dg._gather_density(opt, ev["density"]), dg._gather_density(opt, surrogate["density"])
    ediff = float(np.linalg.norm(ea - eb) / np.linalg.norm(ea))
    mm = 1e3
    lines = [
        f"## ESL optimum and true-gradient refinement ({mesh}, "
        f"{len(ev['weights'])} time-weighted steps{label})", "",
        f"At the ESL optimum: forward run {ev['t_forward']:.2f} s, adjoint "
        f"{ev['t_adjoint']:.2f} s ({ev['linear_solves']} transposed step solves), tape "
        f"{ev['tape_bytes'] / 1e6:.2f} MB; the surrogate's J = {surrogate['J'] * mm:.6f} mm, "
        f"the dynamic J = {ev['J'] * mm:.6f} mm (ESL property); true vs ESL gradient: "
        f"1 - cosine = {1 - cosine:.2e}, relative L2 difference {diff:.2e}; in knot values "
        f"the relative KKT residuals are {kx_true['relative']:.3f} (true) and "
        f"{kx_esl['relative']:.3f} (ESL).", "",
        f"KKT residual: the L2 norm of dJ/dphi projected on the volume-preserving directions "
        f"(the bound {'active' if kkt_true['active'] else 'inactive'} at the ESL optimum: "
        f"{'projected' if kkt_true['active'] else 'the whole gradient'}), relative to the "
        f"gradient norm at the initial design ({g0:.3e}).", "",
        f"Boundary KKT residual (`dynamic_gradient.boundary_kkt`): the RMS on the zero "
        f"contour of the work density's deviation from a constant (bound active) or of the "
        f"density itself (inactive), over its RMS on the film; work densities true vs ESL "
        f"differ by {ediff:.2e} (relative, vertex values).", "",
        "| design | dynamic objective u_X(O) [mm] | electrode fraction | KKT residual, "
        "true gradient | KKT residual, ESL gradient | boundary KKT, true | boundary KKT, ESL "
        "| cost |",
        "|---|---|---|---|---|---|---|---|",
        f"| ESL optimum | {ev['J'] * mm:.6f} | {ev['V']:.4f} | {kkt_true['norm'] / g0:.3e} | "
        f"{kkt_esl['norm'] / g0:.3e} | {kb_true['relative']:.3f} | {kb_esl['relative']:.3f} | "
        f"{t_esl:.1f} s: {n_outer} outer cycles = {n_outer} "
        f"dynamic analyses + {static_solves} static state/adjoint solves |",
        f"| refined ({args.refine} HJ its, {which}) | {rec['objective'][pick] * mm:.6f} | "
        f"{rec['volume_fraction'][pick]:.4f} | {rec['kkt'][pick] / g0:.3e} | - | "
        f"{rec['kkt_boundary'][pick]:.3f} | - | "
        f"+{rec['seconds']:.1f} s: {rec['forward_runs']} forward + {rec['adjoint_runs']} "
        f"adjoint runs |",
        "", "refinement history (objective [mm], fraction, KKT residual / initial gradient "
        "norm, boundary KKT, wall time [s]):", ""]
    for i, (J, V, k, kb, t) in enumerate(zip(rec["objective"], rec["volume_fraction"],
                                             rec["kkt"], rec["kkt_boundary"], rec["time"],
                                             strict=True)):
        lines.append(f"    {i:2d}  {J * mm:.6f}  {V:.4f}  {k / g0:.3e}  {kb:.3f}  {t:.1f}")
    text = "\n".join(lines) + "\n"
    print(text)
    (out / "bench_dynamic_gradient.md").write_text(text)
    t_cycles = np.cumsum(np.add(hist["t_dynamic"], hist["t_inner"]))
    series = [("ESL cycles", list(t_cycles), [j * mm for j in hist["dynamic_objective"]]),
              ("true-gradient HJ", list(t_esl + t_grad + np.array(rec["time"])),
               [j * mm for j in rec["objective"]])]
    figures.line_plot(out / "dynamic_objective_vs_time.png", series, xlabel="wall time [s]",
                      ylabel="dynamic objective u_X(O) [mm]",
                      title=f"ESL loop and esl.refine ({mesh})")
    print(f"wrote {out}/bench_dynamic_gradient.md")


def rssr(args):
    """The RSSR coarse case (as demos/demo_rssr_mechanism.py): ESL loop, the ESL and the
    true (adjoint) gradients' KKT residuals in knot-value space, and the slopes along
    ``--directions`` volume-preserving unit directions (the first: the ESL's projected
    gradient) by both and by central differences of the dynamic objective."""
    raw = tomllib.loads((HERE / "scenes/rssr_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    raw["esl"].update(inner_iterations=3, max_outer=2)
    if args.atol is not None:
        raw["solver"]["atol"] = args.atol
    raw["output"] = {"figures": [], "fields": False}
    setup = problem.build(scene.validate(raw))
    t0 = time.perf_counter()
    opt, hist = esl.optimize_dynamic(setup)
    t_esl = time.perf_counter() - t0
    alpha = opt.alpha.copy()
    G = dg.DynamicGradient(opt)
    ev = G.evaluate(alpha)  # the mechanism's discrete adjoint
    surrogate = dg.esl_gradient(opt)
    dJ_esl = opt._chain(surrogate["dJdphi"])
    kkt = dg.knot_kkt(opt, dJ_esl, ev["dV"], ev["V"])
    kkt_true = dg.knot_kkt(opt, ev["dJ"], ev["dV"], ev["V"])
    gt, ge = kkt_true["gradient"], kkt["gradient"]
    cos = float(gt @ ge / np.linalg.norm(gt) / np.linalg.norm(ge))
    dx = opt.rbf.solve_collocation_transpose(ev["dV"])
    P = (lambda v: v - (v @ dx) / (dx @ dx) * dx) if kkt["active"] else (lambda v: v)
    rng = np.random.default_rng(0)
    dirs = [P(kkt["gradient"])] + [P(rng.standard_normal(len(dx)))
                                   for _ in range(args.directions - 1)]
    h = args.fd_step * setup.model.heaviside_width
    lines = [f"## RSSR (12x6, coarse): ESL optimum after {len(hist['outer'])} outer cycles "
             f"({t_esl:.0f} s)", "",
             f"dynamic objective u_Z(P) = {ev['J'] * 1e3:.6f} mm (surrogate "
             f"{surrogate['J'] * 1e3:.6f} mm), electrode fraction {ev['V']:.4f}, bound "
             f"{'active' if kkt['active'] else 'inactive'}; ESL gradient's KKT residual "
             f"(knot values) {kkt['norm']:.3e} (relative {kkt['relative']:.3f}); the true "
             f"gradient's (adjoint, {ev['t_forward']:.1f} s forward + {ev['t_adjoint']:.1f} s "
             f"adjoint) {kkt_true['norm']:.3e} (relative {kkt_true['relative']:.3f}); "
             f"|true| / |ESL| = {kkt_true['gradient_norm'] / kkt['gradient_norm']:.3f}, "
             f"cosine (knot values) {cos:.3f}.", "",
             "| direction | ESL slope | true slope (adjoint) | true slope (central differences) |",
             "|---|---|---|---|"]
    t1 = time.perf_counter()
    for k, d in enumerate(dirs):
        d = d / np.linalg.norm(d)
        da = opt.rbf.fit(h * d)
        evp = G.evaluate(alpha + da, weights=ev["weights"], gradient=False)
        evm = G.evaluate(alpha - da, weights=ev["weights"], gradient=False)
        Jp, Jm = evp["J"], evm["J"]
        name = "ESL projected gradient" if k == 0 else f"random {k}"
        cut = "" if evp["steps"] == evm["steps"] == ev["steps"] else (
            f" (steps {evm['steps']} / {ev['steps']} / {evp['steps']}: a step cut between "
            f"the designs, the difference spans a jump)")
        lines.append(f"| {name} | {kkt['gradient'] @ d:.4e} | {gt @ d:.4e} | "
                     f"{(Jp - Jm) / (2 * h):.4e}{cut} |")
        print(lines[-1], flush=True)
    lines += ["", f"{2 * len(dirs)} forward runs, {time.perf_counter() - t1:.0f} s; step "
              f"{h:.1e} m on the unit knot direction; the ESL design's integration takes "
              f"{ev['steps']} steps for {len(ev['responses'])} weighted outputs "
              f"(more steps than outputs: step cuts)."]
    if args.refine > 0:  # esl.refine on the mechanism (its adjoint is exact)
        rec = dg.refine(opt, args.refine)
        pick = rec["best_iteration"] if rec["best_iteration"] is not None else -1
        lines += ["", "| design | dynamic objective u_Z(P) [mm] | electrode fraction | "
                  "KKT residual (relative, true gradient) | cost |", "|---|---|---|---|---|",
                  f"| ESL design | {rec['objective'][0] * 1e3:.6f} | "
                  f"{rec['volume_fraction'][0]:.4f} | {rec['kkt_relative'][0]:.3f} | "
                  f"{t_esl:.0f} s ESL loop |",
                  f"| refined ({args.refine} HJ its, " + (
                      f"best: iteration {pick}) | " if pick >= 0 else
                      "none within the volume bound: the last) | ") +
                  f"{rec['objective'][pick] * 1e3:.6f} | {rec['volume_fraction'][pick]:.4f} | "
                  f"{rec['kkt_relative'][pick]:.3f} | +{rec['seconds']:.0f} s: "
                  f"{rec['forward_runs']} forward + {rec['adjoint_runs']} adjoint runs |", "",
                  "refinement history (objective [mm], fraction): " + ", ".join(
                      f"{j * 1e3:.6f} / {v:.4f}" for j, v in
                      zip(rec["objective"], rec["volume_fraction"], strict=True))]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_dynamic_gradient_rssr.md").write_text(text)


if __name__ == "__main__":
    main()
