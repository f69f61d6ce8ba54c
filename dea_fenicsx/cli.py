"""The ``dea-fenicsx`` command line: run scenes, check them, document them.

Exit codes: 0 done; 2 bad input (nothing written); 3 the solver stopped early
(electromechanical instability or divergence; the results up to the last converged step
are written, with that status); 4 ``crosscheck`` found differences above tolerance;
1 an unexpected error.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_STOPPED = 0, 1, 2, 3


def _interactive() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


def _printer(enabled: bool):
    def log(msg: str) -> None:
        if enabled:
            print(msg, file=sys.stderr, flush=True)
    return log


def _run(args) -> int:
    from . import scene as scene_mod

    try:
        scene = scene_mod.load(args.scene)
    except scene_mod.SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_INPUT
    out = Path(args.out) if args.out else Path("results") / scene.name
    if out.exists() and not (out / "results.json").is_file():
        print(f"error: --out {out} exists and is not a result directory; refusing to replace it",
              file=sys.stderr)
        return EXIT_INPUT
    verbose = (args.verbose or (_interactive() and not args.quiet)) and MPI.COMM_WORLD.rank == 0
    log = _printer(verbose)
    newton_log = ((lambda it, norm: log(f"    Newton {it:2d}  |R| = {norm:.3e}"))
                  if args.verbose else None)
    if args.no_figures:
        scene.data["output"]["figures"] = []
    if args.solver == "reference":
        from . import reference_run

        return reference_run.main(scene, out, log)

    import dolfinx_solver  # noqa: F401  (must precede dolfinx)

    from . import analysis

    t0 = time.perf_counter()
    try:
        setup = analysis.build(scene, log)
    except scene_mod.SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_INPUT
    if scene["scene"]["analysis"] == "optimize":
        return _optimize(setup, out, log, args.resume, t0)
    if scene["scene"]["analysis"] in ("dynamic", "optimize_dynamic"):
        return _dynamic(setup, out, log, t0, args.resume)
    outcome = analysis.solve(setup, log, newton_log)
    _publish(out, lambda tmp: write_outputs(outcome, tmp, log))
    if MPI.COMM_WORLD.rank != 0:
        return EXIT_OK if outcome.status == "converged" else EXIT_STOPPED
    probes = ", ".join(f"{n}: u = ({p['displacement'][0]:.4e}, {p['displacement'][1]:.4e}, "
                       f"{p['displacement'][2]:.4e}) m" for n, p in outcome.probes.items())
    print(f"{scene.name}: {outcome.status} ({time.perf_counter() - t0:.1f} s) -> {out}"
          + (f"; {probes}" if probes else ""))
    if outcome.status != "converged":
        print(f"stopped: {outcome.message}", file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK


def _optimize(setup, out: Path, log, resume: bool, t0: float) -> int:
    """Run an electrode optimization; checkpoints in ``.<out>.partial/``, renamed at the end."""
    from mpi4py import MPI

    from . import analysis, optimizer

    comm = MPI.COMM_WORLD
    work = out.parent / f".{out.name}.partial"
    opt = optimizer.Optimizer(setup, log)
    if comm.rank == 0:
        if work.exists() and not resume:
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    checkpoint = work / "checkpoint.npz"
    if resume and opt.load(checkpoint):
        log(f"resuming from {work} at iteration {opt.iteration}")
    reason = opt.run(checkpoint)
    opt.set_design(opt.alpha)
    outcome = analysis.solve(setup, log)  # the optimized design, from the reference state
    h = opt.history
    extra = {"optimization": {
        "stop": reason, "iterations": len(h.objective), "method": opt.opt["method"],
        "objective": opt.opt["objective"], "probes": opt.opt["probes"],
        "history": h.__dict__, "final_objective": h.objective[-1] if h.objective else None,
        "final_volume_fraction": outcome.electrode_fraction}}
    comm.barrier()
    if comm.rank == 0:
        for f in work.glob("checkpoint.*"):
            f.unlink()
    write_outputs(outcome, work, log, extra)
    if comm.rank == 0:
        np.savez(work / "design.npz", knots=opt.rbf.knots, alpha=opt.alpha,
                 alpha_initial=opt.alpha0, shape_parameter=opt.rbf.c,
                 heaviside_width=setup.model.heaviside_width,
                 heaviside_floor=setup.model.heaviside_floor)
        _optimization_figures(opt, work, setup.scene["output"]["figures"])
        if out.exists():
            shutil.rmtree(out)
        work.rename(out)
    comm.barrier()
    if comm.rank == 0:
        J = h.objective[-1] if h.objective else float("nan")
        print(f"{setup.scene.name}: optimization {reason} after {len(h.objective)} iterations "
              f"({time.perf_counter() - t0:.1f} s) -> {out}; objective {J:.6e}, "
              f"electrode fraction {outcome.electrode_fraction:.4f}")
    return EXIT_OK if outcome.status == "converged" else EXIT_STOPPED


def _dynamic(setup, out: Path, log, t0: float, resume: bool = False) -> int:
    """Dynamic analysis, or the ESL dynamic optimization (checkpointed after every outer
    cycle in ``.<out>.partial/``); results renamed into ``out``."""
    from . import analysis, dynamics, esl

    comm = MPI.COMM_WORLD
    extra, opt = {}, None
    if setup.scene["scene"]["analysis"] == "optimize_dynamic":
        work = out.parent / f".{out.name}.partial"
        if comm.rank == 0:
            if work.exists() and not resume:
                shutil.rmtree(work)
            work.mkdir(parents=True, exist_ok=True)
        comm.barrier()
        try:
            opt, hist = esl.optimize_dynamic(setup, log, work / "checkpoint.npz", resume)
        except RuntimeError as err:
            return _fail(f"{err}; the last completed outer cycle is checkpointed in {work} "
                         "(run again with --resume to continue)")
        h = opt.history
        extra["optimization"] = {"method": opt.opt["method"], "objective": opt.opt["objective"],
                                 "probes": opt.opt["probes"], "history": h.__dict__,
                                 "esl": hist, "iterations": len(h.objective)}
    draw_mechanism = setup.joints is not None and "mechanism" in setup.scene["output"]["figures"]
    try:
        solver, traj, _ = dynamics.analyse(setup, log, keep_states=draw_mechanism)
        status, message = "converged", "converged"
    except RuntimeError as err:
        return _fail(str(err))
    hist = {"t": traj.t, "voltage": traj.voltage, "probes": traj.probes,
            "velocity": traj.velocity, "kinetic_energy": traj.kinetic,
            "potential_energy": traj.potential}
    if setup.joints is not None:  # rocker angle, joint residuals, driver torque and work
        rssr = setup.joints.rssr
        hist["mechanism"] = {**traj.extra, "theta1": [float(rssr.crank_angle(t)) for t in traj.t],
                             "theta3_rigid": np.unwrap(rssr.rocker_angle(
                                 rssr.crank_angle(np.array(traj.t)))).tolist()}
        extra["mechanism"] = {
            "max_joint_residual": max(max(traj.extra["joint_residual_A"]),
                                      max(traj.extra["joint_residual_B"])),
            "max_spin_residual": max(traj.extra["spin_residual"]),
            "driver_work": traj.extra["driver_work"][-1]}
    final = {n: {"at": [p["at"][0], p["at"][1]], "displacement": traj.probes[n][-1],
                 "velocity": traj.velocity[n][-1]}
             for n, p in zip(setup.probes, setup.scene["probe"], strict=True)}
    outcome = analysis.Outcome(setup, status, message, [], final, hist, setup.model.energies(),
                               setup.model.electrode_area(),
                               {"dynamics": traj.seconds, "newton_iterations": traj.newton_iterations,
                                "step_cuts": traj.cuts})

    def write(tmp: Path) -> None:
        write_outputs(outcome, tmp, log, extra)
        if comm.rank != 0:
            return
        if setup.scene["output"]["figures"]:
            from . import figures
            for n in traj.probes:
                u = np.array(traj.probes[n])
                figures.line_plot(tmp / f"history_{n}.png",
                                  [(f"u_{c}", traj.t, u[:, i]) for i, c in enumerate("xyz")],
                                  xlabel="t [s]", ylabel="displacement [m]", title=f"probe {n}")
        if draw_mechanism:
            from . import figures, multibody
            frames = multibody.mechanism_frames(setup, traj)
            cells = setup.plate_mesh.cells
            step = max(1, (len(frames) - 1) // 5)
            figures.mechanism_instants(tmp / "mechanism.png", frames[::step], cells,
                                       title=f"{setup.scene.name}: mechanism, displacement "
                                       "from the rigid linkage [m]")
            figures.mechanism_animation(tmp / "mechanism.gif", frames, cells,
                                        title=setup.scene.name)
            mech = hist["mechanism"]
            figures.line_plot(tmp / "history_rocker.png",
                              [("theta3 - theta3 (rigid linkage)", traj.t,
                                np.array(mech["theta3"]) - np.array(mech["theta3_rigid"]))],
                              xlabel="t [s]", ylabel="rocker angle difference [rad]",
                              title="rocker angle: DE coupler vs rigid coupler")
        if opt is not None:
            np.savez(tmp / "design.npz", knots=opt.rbf.knots, alpha=opt.alpha,
                     alpha_initial=opt.alpha0, shape_parameter=opt.rbf.c)
            _optimization_figures(opt, tmp, setup.scene["output"]["figures"])

    _publish(out, write)
    if opt is not None and comm.rank == 0:
        shutil.rmtree(out.parent / f".{out.name}.partial", ignore_errors=True)
    if comm.rank == 0:
        print(f"{setup.scene.name}: {setup.scene['scene']['analysis']} done "
              f"({time.perf_counter() - t0:.1f} s) -> {out}")
    return EXIT_OK


def _publish(out: Path, write) -> None:
    """Call ``write(tmp)`` on every process into a fresh ``.<out>.partial-<pid>`` directory
    and rename it to ``out`` when complete; nothing half-written is left behind."""
    comm = MPI.COMM_WORLD
    tmp = comm.bcast(out.parent / f".{out.name}.partial-{os.getpid()}" if comm.rank == 0
                     else None)
    try:
        if comm.rank == 0:
            tmp.mkdir(parents=True, exist_ok=False)
        comm.barrier()
        write(tmp)
        comm.barrier()
        if comm.rank == 0:
            if out.exists():
                shutil.rmtree(out)
            tmp.rename(out)
        comm.barrier()
    finally:
        if comm.rank == 0 and tmp.exists():
            shutil.rmtree(tmp)


def _fail(message: str) -> int:
    print(f"stopped: {message}", file=sys.stderr)
    return EXIT_STOPPED


def _optimization_figures(opt, directory: Path, which) -> None:
    if not which:
        return
    from . import electrode, figures

    pm, lam = opt.setup.plate_mesh, opt.setup.scale
    frame = pm.points * lam
    model = opt.setup.model
    basis = opt.rbf.basis(frame)
    probes = {n: (x * lam, y * lam) for n, (x, y) in opt.setup.probes.items()}
    ind0 = electrode.heaviside_np(basis @ opt.alpha0, model.heaviside_width, model.heaviside_floor)
    figures.electrode_layout(frame, pm.cells, ind0, directory / "electrode_initial.png",
                             title="initial electrode", probes=probes)
    it = np.arange(len(opt.history.objective))
    figures.line_plot(directory / "history_objective.png",
                      [("objective", it, opt.history.objective)], xlabel="iteration",
                      ylabel="objective [m]", title="objective history")
    figures.line_plot(directory / "history_volume.png",
                      [("electrode fraction", it, opt.history.volume_fraction)],
                      xlabel="iteration", ylabel="electrode area fraction",
                      title="volume history")


def write_outputs(outcome, directory: Path, log, extra: dict | None = None) -> None:
    """Write results.json, fields.npz, VTX fields and figures of an outcome into ``directory``.

    ``outcome`` is an :class:`analysis.Outcome`; what is written follows the scene's
    ``output`` section.  The directory must exist.
    """
    import dolfinx

    from . import __version__, analysis, results

    setup = outcome.setup
    sc = setup.scene
    t0 = time.perf_counter()
    fields = analysis.nodal_fields(setup) if sc["output"]["fields"] or sc["output"]["figures"] \
        else None
    stages = [{"name": st.name, "status": r.status, "steps": len(r.steps), "cuts": r.cuts,
               "newton_iterations": r.newton_iterations, "seconds": r.seconds,
               "last_voltage": r.last_voltage}
              for st, r in zip(setup.stages, outcome.stage_results, strict=False)]
    space = setup.space
    result = {
        "solver": {"name": "dea-fenicsx", "version": __version__, "dolfinx": dolfinx.__version__,
                   "variant": space.variant},
        "scene": {"name": sc.name, "file": str(sc.path) if sc.path else None},
        "status": outcome.status, "message": outcome.message,
        "mesh": {"cells": int(setup.plate_mesh.num_cells),
                 "vertices": int(setup.plate_mesh.num_points),
                 "unknowns": int(space.Q.dofmap.index_map.size_global
                                 * space.Q.dofmap.index_map_bs)},
        "probes": outcome.probes, "history": outcome.history, "energies": outcome.energies,
        "electrode_area": outcome.electrode_area,
        "electrode_fraction": outcome.electrode_fraction, "stages": stages,
        "last_converged_voltage": float(setup.model.voltage.value),
        "steps": sum(len(r.steps) for r in outcome.stage_results),
        "newton_iterations": sum(r.newton_iterations for r in outcome.stage_results),
        "timings": {**setup.timings, **outcome.timings},
        **({"mechanism": outcome.mechanism} if outcome.mechanism else {}),
        **(extra or {}),
    }
    if setup.mesh.comm.rank == 0:
        results.write(directory, result, fields if sc["output"]["fields"] else None)
    if sc["output"]["fields"]:
        _write_vtx(setup, directory / "fields.bp")
    if sc["output"]["figures"] and setup.mesh.comm.rank == 0:
        _figures(setup, fields, directory, sc["output"]["figures"], sc["output"]["displacement_scale"])
    result["timings"]["output"] = time.perf_counter() - t0
    if setup.mesh.comm.rank == 0:
        results.write(directory, result, None)
    log(f"wrote {directory}")


def _write_vtx(setup, path: Path) -> None:
    import dolfinx.fem as fem
    import dolfinx.io as dio
    import ufl

    V1 = fem.functionspace(setup.mesh, ("Lagrange", 1, (3,)))
    u = fem.Function(V1, name="displacement")
    r0, _ = setup.space.fields
    X = ufl.SpatialCoordinate(setup.mesh)
    u.interpolate(fem.Expression(r0 - ufl.as_vector([X[0], X[1], 0.0]),
                                 V1.element.interpolation_points))
    with dio.VTXWriter(setup.mesh.comm, str(path), [u], engine="BP4") as vtx:
        vtx.write(0.0)


def _figures(setup, fields, directory: Path, which, scale) -> None:
    import numpy as np

    from . import figures
    from .analysis import _match

    pm = setup.plate_mesh
    lam = setup.scale
    frame = pm.points * lam  # draw in scene (frame) coordinates
    order = _match(pm.points, fields["reference_coordinates"][:, :2])
    ind = fields["indicator"][order]
    probes = {n: (x * lam, y * lam) for n, (x, y) in setup.probes.items()}
    if "electrode" in which:
        figures.electrode_layout(frame, pm.cells, ind, directory / "electrode.png",
                                 title=f"{setup.scene.name}: electrode", probes=probes)
    if "deformed" in which:
        # displacement from the frame configuration (the reference without prestretch);
        # for a mechanism from the rigid linkage's placement at the final time
        base = np.column_stack([frame, np.zeros(len(frame))])
        if setup.joints is not None:
            from . import multibody
            d = setup.scene["dynamics"]
            t = d["t_end"] if setup.scene["scene"]["analysis"] != "static" else d["t_start"]
            base = multibody.rigid_positions(setup.joints, pm.points, t)
        figures.deformed_plate(base, pm.cells, fields["position"][order] - base,
                               directory / "deformed.png",
                               title=f"{setup.scene.name}: displacement [m]",
                               scale=scale, indicator=ind, probes=probes)


def _check(args) -> int:
    from . import scene as scene_mod

    try:
        sc = scene_mod.load(args.scene)
    except scene_mod.SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_INPUT
    print(f"{args.scene}: valid scene '{sc.name}'")
    return EXIT_OK


def _crosscheck(args) -> int:
    from . import crosscheck

    return crosscheck.main(args)


def _keys(_args) -> int:
    from . import scene as scene_mod

    print(scene_mod.key_table())
    return EXIT_OK


def main(argv=None) -> int:
    """Entry point of the ``dea-fenicsx`` console script."""
    parser = argparse.ArgumentParser(
        prog="dea-fenicsx",
        description="Dielectric elastomer plates (ANCF / Lagrange) in FEniCSx: run scenes.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="solve a scene and write results, fields and figures",
                       description="Solve a scene (TOML) and write results.json, fields.npz, "
                       "VTX fields and PNG figures into OUT (default results/<scene name>). "
                       "Exit 0 done, 2 bad scene (nothing written), 3 solver stopped early "
                       "(instability/divergence; results up to the last converged step).")
    p.add_argument("scene", help="scene file (.toml)")
    p.add_argument("--out", help="output directory (replaced only when the run is complete)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--verbose", action="store_true", help="progress and Newton iterations")
    p.add_argument("--no-figures", action="store_true", help="skip the figures (no pyvista)")
    p.add_argument("--resume", action="store_true",
                   help="optimizations (static and ESL): continue from the checkpoint of an "
                   "interrupted run (.<out>.partial/) instead of starting again")
    p.add_argument("--solver", choices=("fenicsx", "reference"), default="fenicsx",
                   help="fenicsx (default) or the independent NumPy reference solver "
                   "(static and dynamic ANCF scenes; writes the same result format)")
    p.set_defaults(func=_run)
    p = sub.add_parser("crosscheck", help="compare two results (exchange format)",
                       description="Compare two result directories: probe values and "
                       "histories, nodal fields matched by reference coordinates, energies. "
                       "Prints a table of absolute and relative differences; exit 0 if all "
                       "are within tolerance, 4 if any exceeds it, 2 if a result is unreadable.")
    p.add_argument("a", help="first result directory (or results.json)")
    p.add_argument("b", help="second result directory (or results.json)")
    p.add_argument("--rtol", type=float, default=1e-8, help="relative tolerance (default 1e-8)")
    p.add_argument("--atol", type=float, default=1e-12,
                   help="absolute tolerance in SI units (default 1e-12)")
    p.set_defaults(func=_crosscheck)
    p = sub.add_parser("check", help="validate a scene without running it",
                       description="Validate a scene; exit 2 with a message naming the key if "
                       "it is not valid.")
    p.add_argument("scene")
    p.set_defaults(func=_check)
    p = sub.add_parser("keys", help="print every scene key with unit, default and meaning",
                       description="Print the scene key reference as a Markdown table.")
    p.set_defaults(func=_keys)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
