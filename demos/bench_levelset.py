"""Benchmark: a bounded level set.  The HJ optimization of the default main job
(``planar_dea_optimize.toml``, 20 x 20, knots on the vertices) run for a fixed number of
iterations with the stopping test off, without a bound, with the rescale of the RBF
coefficients (``levelset.rescale_band``: phi -> c phi, the front kept) and with the
re-fit to the signed distance to the zero contour (``levelset.reinitialize_every``,
``levelset.reinitialize_band``).  Printed side by side: the objective history, max |alpha|
and |grad phi| over the zero contour (mean, max), the front's displacement by each re-fit
(in knot spacings) and the run time; plotted to ``docs/levelset_bound.png``.  Then the
default job itself (its own stopping test) with each variant: stop reason, iterations,
objective, electrode fraction, the bounds' counts and the sharp re-analysis of the final
design (``design.sharp.sharp_reanalysis``, what ``dea-fenicsx export --sharp`` runs).

    python demos/bench_levelset.py [--iterations 300] [--quick]
        [--variants "none cap=1e8 cap=8 band=4:16/slope=8"]
        [--figure docs/levelset_bound.png] [--no-default-job | --default-job-only]
        [--no-sharp]

Variants: ``none`` (no bound), ``cap=b`` (the rescale ``levelset.rescale_band = [0, b]``;
the default is ``cap=1e8``), ``rescale=a:b``, the re-fits ``every=N``, ``band=a:b``,
``slope=s``, joined by ``/``.  ``--quick``: the 10 x 10 scene of the tests, 60
iterations.  Run with ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1``.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
import tomllib
from pathlib import Path
from types import SimpleNamespace

import dolfinx_solver  # noqa: F401

import numpy as np

from dea_fenicsx.base import scene
from dea_fenicsx.design import optimizer, sharp
from dea_fenicsx.solve import problem

HERE = Path(__file__).resolve().parent


def variant(spec: str) -> tuple[str, dict]:
    """A variant from a token: 'none' (no bound at all), or '/'-separated 'every=N',
    'band=a:b', 'slope=s' (the re-fit), 'cap=b' (the rescale to mean |grad phi| <= b),
    'rescale=a:b' (the rescale into [a, b]) (e.g. 'band=0.5:2', 'every=10/slope=4', 'cap=8')."""
    ls = {"reinitialize_every": 0, "reinitialize_band": [0.0, 0.0], "reinitialize_slope": 1.0,
          "rescale_band": [0.0, 0.0]}
    if spec == "none":
        return "none", ls
    for item in spec.split("/"):
        key, value = item.split("=")
        if key == "every":
            ls["reinitialize_every"] = int(value)
        elif key == "band":
            ls["reinitialize_band"] = [float(v) for v in value.split(":")]
        elif key == "slope":
            ls["reinitialize_slope"] = float(value)
        elif key == "cap":
            ls["rescale_band"] = [0.0, float(value)]
        elif key == "rescale":
            ls["rescale_band"] = [float(v) for v in value.split(":")]
        else:
            raise SystemExit(f"unknown variant item '{item}' "
                             "(every=N, band=a:b, slope=s, cap=b, rescale=a:b)")
    return spec, ls


def scene_raw(quick: bool) -> dict:
    raw = tomllib.loads((HERE / "scenes/planar_dea_optimize.toml").read_text())
    raw["output"] = {"figures": [], "fields": False}
    if quick:  # the coarse scene of tests/test_optimize.py
        raw["geometry"]["divisions"] = [10, 10]
        raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
        raw["voltage"]["steps"] = 4
        raw["electrode"]["heaviside_width"] = 4e-3
    return raw


def run(raw: dict, ls: dict, opt: dict) -> tuple[optimizer.Optimizer, str, float]:
    raw = copy.deepcopy(raw)
    raw["levelset"].update(ls)
    raw["optimization"].update(opt)
    t0 = time.perf_counter()
    o = optimizer.Optimizer(problem.build(scene.validate(raw)))
    reason = o.run()
    return o, reason, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--variants", default="none cap=1e8 cap=8 band=4:16/slope=8",
                    help="space-separated variants: none, cap=b, rescale=a:b, every=N, band=a:b, "
                         "slope=s (joined by '/')")
    ap.add_argument("--figure", default=str(HERE.parent / "docs" / "levelset_bound.png"))
    ap.add_argument("--json", default=None, help="also write the histories here")
    ap.add_argument("--from-json", default=None,
                    help="only print and plot the histories of an earlier --json run")
    ap.add_argument("--no-default-job", action="store_true")
    ap.add_argument("--no-sharp", action="store_true",
                    help="without the sharp re-analysis of the default job's designs")
    ap.add_argument("--default-job-only", action="store_true",
                    help="only the default job with its own stopping test (the second table)")
    ap.add_argument("--designs", default=None,
                    help="also draw the final electrode of each variant to this PNG")
    args = ap.parse_args()
    its = args.iterations or (60 if args.quick else 300)
    raw = scene_raw(args.quick)
    variants = [variant(s) for s in args.variants.split()]
    runs, designs = {}, {}
    if args.from_json:
        spacing = 0.04 / raw["levelset"]["knots"][0]
        for name, h in json.loads(Path(args.from_json).read_text()).items():
            t = h.pop("time")
            runs[name] = (SimpleNamespace(**h), t, spacing)
        its = len(next(iter(runs.values()))[0].objective)
        variants = []
    for name, ls in [] if args.default_job_only else variants:
        # stopping test off: a window longer than the run
        o, _, t = run(raw, ls, {"max_iterations": its, "tolerance": 1e-12, "window": its + 1})
        runs[name] = (o.history, t, o.rbf.spacing)
        designs[name] = (o.all_vertices, o.E @ o.alpha_evaluated, o.rbf.front(o.alpha_evaluated),
                         o.setup.model.heaviside_width)
        print(f"{name}: {its} iterations in {t:.1f} s", flush=True)

    if runs:
        print(f"\n{its} iterations, stopping test off ({'10x10' if args.quick else '20x20'}; "
              "shift: the largest over the re-fits of the front's max and mean displacement):")
        print("| variant | final J [m] | best J [m] | max |alpha| | max mean |grad phi| | "
              "max max |grad phi| | final mean |grad phi| | re-fits | shift / h: max, mean | "
              "time [s] |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name, (h, t, sp) in runs.items():
            shifts = np.array(h.reinitialize_shift)
            n_fit = int((shifts > 0).sum())
            means = np.array(h.reinitialize_shift_mean)[shifts > 0]
            mean = means.max() / sp if len(means) else 0.0
            print(f"| {name} | {h.objective[-1]:.6e} | {max(h.objective):.6e} | "
                  f"{max(h.alpha_max):.3g} | {np.nanmax(h.front_gradient_mean):.3g} | "
                  f"{np.nanmax(h.front_gradient_max):.3g} | {h.front_gradient_mean[-1]:.3g} | "
                  f"{n_fit} | {shifts.max() / sp:.3f}, {mean:.3f} | {t:.1f} |")
        names = list(runs)
        print("\nobjective history side by side [m]:")
        print("| iteration | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 1) + "|")
        for i in sorted(set(list(range(0, its, max(1, its // 15))) + [its - 1])):
            print(f"| {i} | " + " | ".join(f"{runs[n][0].objective[i]:.6e}" for n in names) + " |")

        if args.json and variants:
            Path(args.json).write_text(json.dumps({n: {**h.__dict__, "time": t}
                                                   for n, (h, t, _) in runs.items()}))
        _plot(runs, Path(args.figure), its)
        if args.designs and designs:
            _plot_designs(runs, designs, Path(args.designs), its)

    if not args.no_default_job and variants:
        print("\nthe default job (its own stopping test; sharp: the sharp re-analysis of the "
              "final design, design.sharp_reanalysis, as `dea-fenicsx export --sharp`):")
        print("| variant | stop | iterations | final J [m] | fraction | max |alpha| | "
              "max mean |grad phi| | max max |grad phi| | rescales | re-fits | sharp J [m] | "
              "time [s] |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name, ls in variants:
            o, reason, t = run(raw, ls, {})
            h = o.history
            sharp_j = float("nan")
            if not args.no_sharp:
                design = {"knots": o.rbf.knots, "alpha": o.alpha_evaluated,
                          "shape_parameter": o.rbf.c}
                sharp_j = sharp.sharp_reanalysis(o.setup.plan, design).objective
            print(f"| {name} | {reason} | {len(h.objective)} | {h.objective[-1]:.6e} | "
                  f"{h.volume_fraction[-1]:.4f} | {max(h.alpha_max):.3g} | "
                  f"{np.nanmax(h.front_gradient_mean):.3g} | "
                  f"{np.nanmax(h.front_gradient_max):.3g} | "
                  f"{sum(c != 1.0 for c in h.rescale_factor)} | "
                  f"{sum(x > 0 for x in h.reinitialize_shift)} | {sharp_j:.6e} | {t:.1f} |",
                  flush=True)


def _plot(runs, path: Path, its: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 4, figsize=(19, 4.4))
    top = max(max(h.objective) for h, _, _ in runs.values()) * 1e3
    for name, (h, t, _) in runs.items():
        it = np.arange(len(h.objective))
        ax[0].plot(it, np.array(h.objective) * 1e3, label=f"{name} ({t:.0f} s)")
        ax[1].plot(it, np.array(h.objective) * 1e3, label=name)
        ax[2].semilogy(it, h.alpha_max, label=name)
        line, = ax[3].semilogy(it, h.front_gradient_mean, label=f"{name}: mean")
        ax[3].semilogy(it, h.front_gradient_max, ":", color=line.get_color(), label=f"{name}: max")
    ax[0].set(xlabel="iteration", ylabel="u_X(O) [mm]", title="objective")
    ax[1].set(xlabel="iteration", ylabel="u_X(O) [mm]", title="objective (top 5 %)",
              ylim=(0.95 * top, 1.005 * top))
    ax[2].set(xlabel="iteration", ylabel="max |alpha|", title="RBF coefficients")
    ax[3].set(xlabel="iteration", ylabel="|grad phi| on the zero contour",
              title="front gradient (mean solid, max dotted)")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"bounded level set: {its} HJ iterations, stopping test off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"figure: {path}")


def _plot_designs(runs, designs, path: Path, its: int) -> None:
    """The smoothed electrode H_s(phi) at the vertices and the RBF zero contour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dea_fenicsx.base.levelset import heaviside_np

    fig, ax = plt.subplots(1, len(designs), figsize=(5 * len(designs), 5), squeeze=False)
    for a, (name, (v, phi, seg, width)) in zip(ax[0], designs.items(), strict=True):
        h = runs[name][0]
        a.scatter(v[:, 0] * 1e3, v[:, 1] * 1e3, c=heaviside_np(phi, width), s=14,
                  cmap="viridis", vmin=0, vmax=1)
        for q in seg:
            a.plot(q[:, 0] * 1e3, q[:, 1] * 1e3, "r", lw=0.8)
        a.set(aspect="equal", xlabel="x [mm]", ylabel="y [mm]",
              title=f"{name}: J = {h.objective[-1] * 1e3:.4f} mm, "
                    f"fraction {h.volume_fraction[-1]:.3f}")
    fig.suptitle(f"electrode after {its} iterations (H_s at the vertices, zero contour red)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    print(f"figure: {path}")


if __name__ == "__main__":
    main()
