"""Benchmark: run time against error on the planar DEA with a partial electrode, per model.

Models (each at 3-4 mesh sizes, n x n elements in the plane):

* ANCF (full)            ``plate.variant = "ancf"``
* ANCF in-plane subspace ``plate.subspace = <--subspace-value>`` (skipped while the
                         schema does not know the key)
* Lagrange Q2/Q1         ``plate.variant = "lagrange"``, ``plate.degree = 2``
* membrane               ``plate.variant = "membrane"`` (skipped while unknown)
* 3D solid               written here only (:func:`solid_run`): Q2 hexahedra, two through
                         the thickness, the same energy as the plate --
                         ``material.neo_hookean`` + the electrode indicator
                         :math:`H_s(\\varphi)` times ``material.electrostatic_enthalpy`` of
                         the 3D :math:`F = I + \\nabla u` with the nominal field
                         :math:`\\Phi/H` through the thickness -- the same level set, the
                         same prestretch (the unstretched film, its lateral faces moved to
                         the frame) and frame conditions (in-plane displacement of the whole
                         lateral faces and the vertical one of their mid-plane nodes fixed:
                         the analogue of ``pinned``, which fixes the mid-plane position and
                         leaves the director free), its own SNES Newton + MUMPS.

Error: :math:`|u_X(O) - u_X^{ref}(O)| / |u_X^{ref}(O)|`, the displacement of the centre O
from the frame configuration at the final voltage, against the reference = the finest ANCF
run of the study (80x80; 16x16 with ``--quick``); the table also gives each model's
error against its own finest run (its discretisation error alone).  Time: the wall time and
the CPU time of the static analysis (forms compiled beforehand); the plot uses the CPU
time, which other jobs on a shared machine disturb less.

    python demos/bench_accuracy.py [--quick] [--out out_bench_accuracy]

Writes bench_accuracy.md (the table) and bench_accuracy.png (error against time, one line
per model).
"""

from __future__ import annotations

import argparse
import copy
import time
import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401

import numpy as np

from dea_fenicsx.base import scene
from dea_fenicsx.base.plan import as_plan, homogeneous_thickness_stretch, plate_mesh
from dea_fenicsx.base.scene import SceneError
from dea_fenicsx.physics import material
from dea_fenicsx.physics.forms import heaviside
from dea_fenicsx.solve import problem

HERE = Path(__file__).resolve().parent


def load(n: int) -> dict:
    raw = tomllib.loads((HERE / "scenes" / "planar_dea.toml").read_text())
    raw["output"] = {"figures": [], "fields": False}
    raw["geometry"]["divisions"] = [n, n]
    return raw


def plate_models(subspace_value: str):
    """(label, changes of the [plate] table) of the plate models."""
    yield "ANCF (full)", {"variant": "ancf", "quadrature_degree": 5}
    yield "ANCF in-plane subspace", {"variant": "ancf", "quadrature_degree": 5,
                                     "subspace": subspace_value}
    yield "Lagrange Q2/Q1", {"variant": "lagrange", "degree": 2, "quadrature_degree": 4}
    yield "membrane", {"variant": "membrane"}


def plate_run(n: int, changes: dict) -> tuple[float, float, int, float]:
    """(u_X(O) [m], wall time [s], unknowns, CPU time [s]) of the static analysis;
    SceneError if the schema does not know a key or value of ``changes``."""
    raw = load(n)
    raw["plate"].update(changes)
    sc = scene.validate(copy.deepcopy(raw))
    t0, c0 = time.perf_counter(), time.process_time()
    out = problem.solve(problem.build(sc))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if out.status != "converged":
        raise RuntimeError(f"{changes} {n}x{n}: {out.message}")
    space = out.setup.space
    n_dofs = int(space.Q.dofmap.index_map.size_global * space.Q.dofmap.index_map_bs)
    return float(out.probes["O"]["displacement"][0]), wall, n_dofs, cpu


def solid_run(n: int, nz: int = 2, degree: int = 2, quadrature_degree: int = 4,
              log=print) -> tuple[float, float, int, float]:
    """The 3D solid of the planar DEA on n x n x nz Q2 hexahedra: (u_X(O) [m], wall time
    [s], unknowns, CPU time [s]).

    Reference body: the unstretched film, (frame box) / lam_p x [-H/2, H/2].  Stage 1
    (prestretch): the lateral faces are moved to the frame, x = lam_p X, y = lam_p Y; the
    initial guess is the homogeneous state diag(lam_p, lam_p, lam_3) (lam_3 from
    S_33 = 0), which is the equilibrium.  Stage 2: the voltage ramped 0 -> voltage.value
    in voltage.steps steps (Newton from the previous state, a failed step halved).
    """
    import dolfinx.fem as fem
    import dolfinx.fem.petsc as fp
    import dolfinx.mesh as dmesh
    import ufl
    from mpi4py import MPI

    t0, c0 = time.perf_counter(), time.process_time()
    plan = as_plan(scene.validate(load(n)))
    lp, H = plan.lam_p, plan.thickness
    g = plan.geometry
    lo = np.asarray(g.lower, float) / lp
    hi = (np.asarray(g.lower, float) + np.asarray(g.size, float)) / lp
    msh = dmesh.create_box(MPI.COMM_WORLD, [[lo[0], lo[1], -H / 2], [hi[0], hi[1], H / 2]],
                           [n, n, nz], dmesh.CellType.hexahedron)
    V = fem.functionspace(msh, ("Lagrange", degree, (3,)))
    u = fem.Function(V)
    F = ufl.Identity(3) + ufl.grad(u)
    V1 = fem.functionspace(msh, ("Lagrange", 1))
    phi = fem.Function(V1)
    phi.interpolate(lambda x: plan.level_set(x[0], x[1]))
    pm = plan.reference_mesh(plate_mesh(plan))
    h_e = heaviside(phi, plan.heaviside_width(pm), plan.electrode.heaviside_floor)
    voltage = fem.Constant(msh, 0.0)
    law = plan.material.law
    mu, bulk = fem.Constant(msh, plan.mu), fem.Constant(msh, plan.bulk)
    W = material.neo_hookean(F, mu, bulk, law) \
        + h_e * material.electrostatic_enthalpy(F, fem.Constant(msh, plan.eps), voltage / H)
    dx = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": quadrature_degree})
    v, du = ufl.TestFunction(V), ufl.TrialFunction(V)
    R = ufl.derivative(W * dx, u, v)
    J = ufl.derivative(R, u, du)

    tol = 1e-9 * float(np.max(hi - lo))

    def lateral(x):
        return (np.isclose(x[0], lo[0], atol=tol) | np.isclose(x[0], hi[0], atol=tol)
                | np.isclose(x[1], lo[1], atol=tol) | np.isclose(x[1], hi[1], atol=tol))

    bcs = []
    for comp in range(3):
        Vc, _ = V.sub(comp).collapse()
        where = lateral if comp < 2 else (lambda x: lateral(x) & (np.abs(x[2]) < tol))
        dofs = fem.locate_dofs_geometrical((V.sub(comp), Vc), where)
        g_c = fem.Function(Vc)
        g_c.interpolate(lambda x, c=comp: (lp - 1.0) * x[c] if c < 2 else 0.0 * x[0])
        bcs.append(fem.dirichletbc(g_c, dofs, V.sub(comp)))
    l3 = homogeneous_thickness_stretch(lp, plan.mu, plan.bulk, law)
    stretch = np.array([lp, lp, l3]) - 1.0
    u.interpolate(lambda x: stretch[:, None] * x)
    stiff = max(plan.mu, plan.bulk)
    L = float(np.max(hi - lo))
    opts = {"snes_type": "newtonls", "snes_linesearch_type": "basic", "snes_rtol": 1e-12,
            "snes_atol": 1e-13 * stiff * H * L, "snes_stol": 0.0, "snes_max_it": 25,
            "ksp_type": "preonly", "pc_type": "cholesky", "pc_factor_mat_solver_type": "mumps"}
    prob = fp.NonlinearProblem(R, u, petsc_options_prefix="bench_solid_", bcs=bcs, J=J,
                               petsc_options=opts)
    snes = prob.solver

    def newton() -> tuple[bool, int]:
        prob.solve()
        ok = snes.getConvergedReason() > 0 and bool(np.isfinite(u.x.array).all())
        return ok, snes.getIterationNumber()

    ok, its = newton()  # the prestretch (the initial guess is its solution)
    if not ok:
        raise RuntimeError("3D solid: the prestretch did not converge")
    x_O = np.array([[0.0, 0.0, 0.0]])
    u_frame = _eval(u, x_O)
    s, ds, total = 0.0, 1.0 / plan.voltage.steps, its
    saved = u.x.array.copy()
    while s < 1.0 - 1e-12:
        s_try = min(1.0, s + ds)
        voltage.value = s_try * plan.voltage.value
        ok, its = newton()
        total += its
        if ok:
            s, saved[:] = s_try, u.x.array
        else:
            u.x.array[:] = saved
            ds /= 2
            if ds < 1e-4:
                raise RuntimeError(f"3D solid {n}x{n}: the voltage ramp stopped at s = {s}")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    u_O = _eval(u, x_O) - u_frame
    n_dofs = V.dofmap.index_map.size_global * V.dofmap.index_map_bs
    log(f"  3D solid {n}x{n}x{nz}: {n_dofs} unknowns, {total} Newton its, {wall:.1f} s")
    return float(u_O[0]), wall, int(n_dofs), cpu


def _eval(u, x: np.ndarray) -> np.ndarray:
    """u at one point (serial)."""
    import dolfinx.geometry as dg

    msh = u.function_space.mesh
    tree = dg.bb_tree(msh, msh.topology.dim)
    cells = dg.compute_colliding_cells(msh, dg.compute_collisions_points(tree, x), x)
    return u.eval(x, np.array([cells.links(0)[0]], dtype=np.int32))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarse meshes only (< 1 min)")
    ap.add_argument("--subspace-value", default="in_plane",
                    help="value of plate.subspace for the in-plane subspace model")
    ap.add_argument("--out", default="out_bench_accuracy")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        sizes, solid_sizes, ref_n = (4, 8), (4, 8), 16
    else:
        sizes, solid_sizes, ref_n = (10, 20, 40), (8, 16, 32), 80
    # compile every form once (a 2x2 run per model), so no JIT is timed
    available = []
    for label, changes in plate_models(args.subspace_value):
        try:
            plate_run(2, changes)
            available.append((label, changes))
        except SceneError as exc:
            print(f"skipped {label}: the schema does not know it yet ({exc})")
    solid_run(2, log=lambda _m: None)

    u_ref, t_ref, n_ref, _ = plate_run(ref_n, {"variant": "ancf", "quadrature_degree": 5})
    print(f"reference: ANCF {ref_n}x{ref_n}, {n_ref} unknowns, u_X(O) = {u_ref * 1e3:.6f} mm "
          f"({t_ref:.1f} s)", flush=True)
    rows, series = [], []
    runs = [(label, lambda n, c=changes: plate_run(n, c), sizes) for label, changes in available]
    runs.append(("3D solid (Q2 hex, 2 layers)", lambda n: solid_run(n), solid_sizes))
    for label, fn, ns in runs:
        res = [(n, *fn(n)) for n in ns]
        own = res[-1][1]
        xs, ys = [], []
        for n, u_o, wall, dofs, cpu in res:
            err = abs(u_o / u_ref - 1)
            err_own = abs(u_o / own - 1)
            rows.append(f"| {label} | {n}x{n} | {dofs} | {wall:.2f} | {cpu:.2f} | "
                        f"{u_o * 1e3:.6f} | "
                        f"{err:.2e} | {'(own ref.)' if n == res[-1][0] else f'{err_own:.2e}'} |")
            print(rows[-1], flush=True)
            xs.append(cpu)
            ys.append(max(err, 1e-16))
        series.append((label, xs, ys))
    for label, _ in plate_models(args.subspace_value):
        if label not in [a for a, _ in available]:
            rows.append(f"| {label} | - | - | - | - | - | (not yet in the schema) | - |")
    lines = ["# Run time against error: planar DEA with a partial electrode", "",
             f"Reference: ANCF {ref_n}x{ref_n} ({n_ref} unknowns), u_X(O) = "
             f"{u_ref * 1e3:.6f} mm.  Time: wall time of the static analysis (prestretch + "
             "voltage ramp), forms compiled beforehand, one process; CPU: its process time "
             "(what the plot shows: robust on a shared machine).", "",
             "| model | mesh | unknowns | time [s] | CPU [s] | u_X(O) [mm] | "
             "error vs reference | error vs own finest |", "|---|---|---|---|---|---|---|---|",
             *rows]
    text = "\n".join(lines) + "\n"
    (out / "bench_accuracy.md").write_text(text)
    print("\n" + text)
    _plot(out / "bench_accuracy.png", series, f"ANCF {ref_n}x{ref_n}")
    print(f"wrote {out}/bench_accuracy.md and bench_accuracy.png")


def _plot(path: Path, series, ref_label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for label, xs, ys in series:
        ax.loglog(xs, ys, "o-", label=label)
    ax.set_xlabel("run time (CPU) [s]")
    ax.set_ylabel(f"relative error of u_X(O) (reference: {ref_label})")
    ax.set_title("Planar DEA, partial electrode")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
