"""The ``dea-fenicsx`` command line: run scenes, check them, document them.

Exit codes: 0 done; 2 bad input (nothing written): a bad scene, an ``--out`` the tool
refuses (see below), an ``--out`` another run is writing to, or a ``--resume``
checkpoint of another problem; 3 the solver stopped early (electromechanical
instability or divergence; the results up to the last converged step are written, with
that status -- static, dynamic and mechanism runs alike; an optimization keeps its
checkpoint); 4 ``crosscheck`` found differences above tolerance; 130 / 143 interrupted by
SIGINT / SIGTERM (stopped at the next safe point between solver steps; an optimization's
checkpoint is kept and the ``--resume`` command printed; nothing half-written); 1 an
unexpected error (one ``error:`` line; the traceback with ``DEA_FENICSX_TRACEBACK=1``).

Output directories (:mod:`outdir`): a result directory carries a manifest
(``.dea-manifest.json``) of what the tool wrote; re-running into it replaces only those
entries and keeps any other file.  A non-empty directory without a manifest is never
touched, nor are ``/``, the home directory, the working directory or its ancestors.  A
lock file ``.<name>.lock`` next to the output directory is held for the whole run.
Under MPI only rank 0 touches the file system; its decisions are broadcast so that all
ranks exit with the same code.

Progress and messages go to the ``dea_fenicsx`` logger (stdlib :mod:`logging`), printed on
stderr by rank 0 only: with ``--verbose`` at DEBUG (with the Newton iterations), by default
at INFO on a terminal, and at WARNING (only what went wrong) with ``--quiet``, without a
terminal or under CI.  The solver layers get a ``log`` callable that forwards to it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import shlex
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mpi4py import MPI

from dea_fenicsx.base import interrupt
from dea_fenicsx.base import scene as scene_mod
from dea_fenicsx.base.checkpoint import CheckpointMismatch
from dea_fenicsx.base.plan import as_plan
from dea_fenicsx.base.rssr import rigid_positions
from dea_fenicsx.face import outdir
from dea_fenicsx.face.outdir import on_root

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_STOPPED = 0, 1, 2, 3

LOG = logging.getLogger("dea_fenicsx")


def _interactive() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


class _Rank0(logging.Filter):
    """Only rank 0 speaks."""

    def filter(self, record: logging.LogRecord) -> bool:
        return MPI.COMM_WORLD.rank == 0


class _Stderr(logging.Handler):
    """Each record as its message alone, one line on the current ``sys.stderr``, flushed."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(self.format(record), file=sys.stderr, flush=True)
        except Exception:  # noqa: BLE001  (logging's own policy)
            self.handleError(record)


def _handler() -> _Stderr:
    """The command line's handler of the ``dea_fenicsx`` logger (installed once)."""
    for h in LOG.handlers:
        if isinstance(h, _Stderr):
            return h
    h = _Stderr()
    h.addFilter(_Rank0())
    LOG.addHandler(h)
    LOG.propagate = False
    if LOG.level == logging.NOTSET:
        LOG.setLevel(logging.WARNING)
    return h


def _configure_logging(args) -> None:
    """--verbose: DEBUG (Newton lines); a terminal without --quiet and CI: INFO; else
    WARNING."""
    _handler()
    if getattr(args, "verbose", False):
        LOG.setLevel(logging.DEBUG)
    elif _interactive() and not getattr(args, "quiet", False):
        LOG.setLevel(logging.INFO)
    else:
        LOG.setLevel(logging.WARNING)


def _log(msg: str) -> None:
    """The ``log`` callable handed to the solver layers: progress at INFO."""
    LOG.info(msg)


def _newton_log(it: int, norm: float) -> None:
    LOG.debug(f"    Newton {it:2d}  |R| = {norm:.3e}")


def _say(msg: str) -> None:
    """One line on stderr, from rank 0 only, whatever the verbosity (WARNING)."""
    _handler()
    LOG.warning(msg)


@dataclass
class _Run:
    """One ``run``: its arguments, the scene and the output directory."""

    args: argparse.Namespace
    scene: object
    out: Path
    lock: outdir.Lock | None = None

    def resume_command(self) -> str:
        cmd = ["dea-fenicsx", "run", str(self.args.scene)]
        if self.args.out:
            cmd += ["--out", str(self.args.out)]
        if self.args.no_figures:
            cmd.append("--no-figures")
        return shlex.join([*cmd, "--resume"])


def _run(args) -> int:

    _configure_logging(args)
    restore = interrupt.install(immediate=args.solver == "reference")
    ctx = None
    try:
        scene = scene_mod.load(args.scene)
        out = Path(os.path.normpath(args.out)) if args.out else outdir.default_out(scene.name)
        ctx = _Run(args, scene, out, outdir.Lock(out))
        on_root(outdir.check_target, out)  # before creating anything (the lock file)
        on_root(ctx.lock.acquire)
        on_root(outdir.check_target, out)  # again, now that no other run can change it
        return _solve(ctx)
    except (scene_mod.SceneError, outdir.OutDirError) as err:
        _say(f"error: {err}")
        return EXIT_INPUT
    except (interrupt.Interrupted, KeyboardInterrupt) as stop:
        stop = stop if isinstance(stop, interrupt.Interrupted) else interrupt.Interrupted(2)
        where = f" ({ctx.out} unchanged)" if ctx else ""
        _say(f"interrupted by {stop.name}: no result written{where}")
        return stop.exit_code
    except Exception as err:  # noqa: BLE001  (one line, never a traceback)
        return _unexpected(err)
    finally:
        if ctx is not None and ctx.lock is not None:
            ctx.lock.release()
        restore()


def _unexpected(err: BaseException) -> int:
    comm = MPI.COMM_WORLD
    what = "cannot write the result" if isinstance(err, OSError) else \
        f"unexpected {type(err).__name__}"
    rank = f" (rank {comm.rank})" if comm.size > 1 else ""
    print(f"error{rank}: {what}: {err}", file=sys.stderr, flush=True)
    if os.environ.get("DEA_FENICSX_TRACEBACK"):
        import traceback
        traceback.print_exception(err)
    if comm.size > 1 and not getattr(err, "collective", False):
        comm.Abort(EXIT_ERROR)  # the other ranks may wait in a collective: end them all
    return EXIT_ERROR


def _solve(ctx: _Run) -> int:
    from dea_fenicsx.face.writer import publish, write_outputs
    args, scene = ctx.args, ctx.scene
    newton_log = _newton_log if LOG.isEnabledFor(logging.DEBUG) else None
    est = getattr(scene, "estimate", None)
    if est and est.get("large"):  # large but feasible work: say what is coming
        _say(f"{scene.name}: {est['summary']}")
    if args.solver == "reference":
        return _reference(ctx, _log)

    import dolfinx_solver  # noqa: F401  (must precede dolfinx)

    from petsc4py import PETSc  # noqa: F401  (initialized now, then our signal handlers)

    from dea_fenicsx.solve import problem

    interrupt.reassert()
    t0 = time.perf_counter()
    plan = as_plan(scene)
    if args.no_figures:
        plan = plan.with_output(figures=())
    setup = problem.build(plan)
    interrupt.check()
    out = ctx.out
    if plan.analysis == "optimize":
        return _optimize(setup, ctx, t0)
    if plan.analysis in ("dynamic", "optimize_dynamic"):
        return _dynamic(setup, ctx, t0)
    outcome = problem.solve(setup, newton_log)
    publish(out, lambda tmp: write_outputs(outcome, tmp), scene.name)
    if MPI.COMM_WORLD.rank != 0:
        return EXIT_OK if outcome.status == "converged" else EXIT_STOPPED
    probes = ", ".join(f"{n}: u = ({p['displacement'][0]:.4e}, {p['displacement'][1]:.4e}, "
                       f"{p['displacement'][2]:.4e}) m" for n, p in outcome.probes.items())
    print(f"{scene.name}: {outcome.status} ({time.perf_counter() - t0:.1f} s) -> {out}"
          + (f"; {probes}" if probes else ""))
    if outcome.status != "converged":
        _say(f"stopped: {outcome.message}")
        return EXIT_STOPPED
    return EXIT_OK


def _reference(ctx: _Run, log) -> int:
    """The reference solver (serial NumPy) writes into a private staging directory; its
    result is then installed into ``out`` like any other (manifest, user files kept)."""
    from dea_fenicsx.reference import run as reference_run

    comm, out = MPI.COMM_WORLD, ctx.out
    code = None
    if comm.rank == 0:
        stage = outdir.sibling(out, f".partial-{os.getpid()}")
        target = stage / "result"
        stage.mkdir()
        try:
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                code = reference_run.main(ctx.scene, target,
                                          lambda m: log(m.replace(str(target), str(out))))
            if target.is_dir():
                outdir.install(target, out, ctx.scene.name)
            sys.stdout.write(buf.getvalue().replace(str(target), str(out)))
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    return comm.bcast(code) if comm.size > 1 else code


def _stop_optimization(ctx: _Run, work: Path, head: str, code: int) -> int:
    """End an optimization that did not finish: keep its checkpoint (and say how to
    continue) or, if it has none, remove its work directory; one line; exit ``code``."""
    kept = on_root(outdir.discard_work, work)
    if MPI.COMM_WORLD.size > 1:
        kept = MPI.COMM_WORLD.bcast(kept)
    if kept:
        _say(f"{head}; checkpoint kept in {work}; continue with: {ctx.resume_command()}")
    else:
        _say(f"{head}; no checkpoint yet, nothing written")
    return code


def _mismatch(ctx: _Run, work: Path, err: CheckpointMismatch) -> int:
    _say(f"error: --resume: {err}; it is kept: resume with the scene and the number of "
         "processes it was written for, or run without --resume to start afresh (which "
         "deletes it)")
    return EXIT_INPUT


def _context(setup, target, resume: bool) -> _Run:
    """``target``: the run's context, or (called from Python) just the output path."""
    if isinstance(target, _Run):
        return target
    args = argparse.Namespace(scene=str(setup.plan.path or "SCENE"), out=str(target),
                              no_figures=False, resume=resume)
    return _Run(args, setup.plan, Path(target))


def _optimize(setup, target, t0: float, resume: bool = False) -> int:
    """Run an electrode optimization; checkpoints in ``.<out>.partial/``, the result
    published into ``out`` at the end, then the checkpoints removed.  ``target``: a
    :class:`_Run` or the output directory."""
    from dea_fenicsx.design import connectivity, optimizer
    from dea_fenicsx.face.writer import publish, write_outputs
    from dea_fenicsx.solve import problem

    ctx = _context(setup, target, resume)
    comm, out, resume = MPI.COMM_WORLD, ctx.out, ctx.args.resume
    opt = optimizer.Optimizer(setup)
    work = on_root(outdir.prepare_work, out, resume)
    work = comm.bcast(work) if comm.size > 1 else work
    checkpoint = work / "checkpoint.npz"
    try:
        try:
            if resume and opt.load(checkpoint):
                LOG.info(f"resuming from {work} at iteration {opt.iteration}")
        except CheckpointMismatch as err:
            return _mismatch(ctx, work, err)
        try:
            reason = opt.run(checkpoint)
        except RuntimeError as err:
            return _stop_optimization(ctx, work, f"stopped: {err}", EXIT_STOPPED)
        # one design in every output: the last evaluated one (after max_iterations,
        # opt.alpha is its not yet evaluated update)
        final = opt.alpha if opt.alpha_evaluated is None else opt.alpha_evaluated
        opt.set_design(final)
        case = opt.states.scene_state() if opt.alpha_evaluated is not None else None
        if case is not None:  # the state of the final design is in hand: no re-solve
            setup.model.voltage.value = case.voltage
            setup.model.load_factor.value = setup.stages[-1].load_factor[1]
            outcome = problem.state_outcome(
                setup, case.q, name="optimized design",
                negative_eigenvalues=getattr(opt.states, "stable_inertia", None) or 0)
        else:  # the optimized design, from the reference state
            outcome = problem.solve(setup)
        h = opt.history
        extra = {"optimization": {
            "stop": reason, "iterations": len(h.objective), "method": opt.opt["method"],
            "objective": opt.opt["objective"], "probes": opt.opt["probes"],
            "history": h.__dict__, "final_objective": h.objective[-1] if h.objective else None,
            "final_volume_fraction": outcome.electrode_fraction}}
        opt.set_design(final)
        extra["design"] = connectivity.report(opt)  # components, islands, the bound
        try:
            publish(out, lambda tmp: write_outputs(outcome, tmp, extra, opt=opt,
                                                   alpha=final), setup.plan.name)
        except outdir.OutDirError as err:
            return _stop_optimization(ctx, work, f"error: {err}", EXIT_INPUT)
    except interrupt.Interrupted as stop:
        return _stop_optimization(ctx, work, f"interrupted by {stop.name}", stop.exit_code)
    on_root(shutil.rmtree, work, True)  # published: the checkpoint has served
    if comm.rank == 0:
        J = h.objective[-1] if h.objective else float("nan")
        print(f"{setup.plan.name}: optimization {reason} after {len(h.objective)} iterations "
              f"({time.perf_counter() - t0:.1f} s) -> {out}; objective {J:.6e}, "
              f"electrode fraction {outcome.electrode_fraction:.4f}"
              + connectivity.note(extra["design"]))
    if outcome.status != "converged":
        _say(f"stopped: {outcome.message}")
        return EXIT_STOPPED
    return EXIT_OK


def _rigid_baseline(setup, traj) -> None:
    """Probe displacements of a mechanism's partial trajectory from the rigid linkage
    (as ``mechanism.analyse`` does for a complete one)."""

    names = list(setup.probes)
    if not names:
        return
    pts = np.array([setup.probes[n] for n in names])
    for k, t in enumerate(traj.t):
        base = rigid_positions(setup.joints, pts, t)
        for i, n in enumerate(names):
            traj.probes[n][k] = (np.asarray(traj.probes[n][k]) - base[i]).tolist()


def _dynamic(setup, target, t0: float, resume: bool = False) -> int:
    """Dynamic analysis, or the ESL dynamic optimization (checkpointed after every outer
    cycle in ``.<out>.partial/``); results published into ``out``.  A time integration
    that stops early writes its results up to the last converged output instant with
    the stop status (exit 3).  ``target``: a :class:`_Run` or the output directory."""
    from dea_fenicsx.design import connectivity, esl
    from dea_fenicsx.face.writer import draws_mechanism, dynamic_outcome, publish, write_outputs
    from dea_fenicsx.solve import dynamics, problem

    ctx = _context(setup, target, resume)
    comm, out = MPI.COMM_WORLD, ctx.out
    extra, opt, work = {}, None, None
    status, message = "converged", "converged"
    if setup.plan.analysis == "optimize_dynamic":
        work = on_root(outdir.prepare_work, out, ctx.args.resume)
        work = comm.bcast(work) if comm.size > 1 else work
        try:
            opt, hist = esl.optimize_dynamic(setup, work / "checkpoint.npz",
                                             ctx.args.resume)
        except CheckpointMismatch as err:
            return _mismatch(ctx, work, err)
        except interrupt.Interrupted as stop:
            return _stop_optimization(ctx, work, f"interrupted by {stop.name}", stop.exit_code)
        except RuntimeError as err:
            return _stop_optimization(ctx, work, f"stopped: {err}", EXIT_STOPPED)
        h = opt.history
        extra["optimization"] = {"method": opt.opt["method"], "objective": opt.opt["objective"],
                                 "probes": opt.opt["probes"], "history": h.__dict__,
                                 "esl": hist, "iterations": len(h.objective)}
        extra["design"] = connectivity.report(opt)  # components, islands, the bound
    try:
        try:
            _, traj, _ = problem.analyse_dynamics(setup,
                                                  keep_states=draws_mechanism(setup))
        except dynamics.DynamicsStopped as err:
            if err.trajectory is None or not err.trajectory.t:
                raise
            traj, status, message = err.trajectory, err.status, str(err)
            if setup.joints is not None:
                _rigid_baseline(setup, traj)
    except interrupt.Interrupted as stop:
        if work is not None:
            return _stop_optimization(ctx, work, f"interrupted by {stop.name}", stop.exit_code)
        raise
    except RuntimeError as err:  # before the first time step: nothing to write
        if work is not None:
            return _stop_optimization(ctx, work, f"stopped: {err}", EXIT_STOPPED)
        return _fail(f"{err}; no result written (the time integration did not start)")
    outcome, more = dynamic_outcome(setup, traj, status, message)
    extra.update(more)
    try:
        publish(out, lambda tmp: write_outputs(outcome, tmp, extra, trajectory=traj,
                                               opt=opt), setup.plan.name)
    except (interrupt.Interrupted, outdir.OutDirError) as stop:
        if work is None:
            raise
        head = (f"interrupted by {stop.name}" if isinstance(stop, interrupt.Interrupted)
                else f"error: {stop}")
        code = stop.exit_code if isinstance(stop, interrupt.Interrupted) else EXIT_INPUT
        return _stop_optimization(ctx, work, head, code)
    if work is not None:
        on_root(shutil.rmtree, work, True)  # published: the checkpoint has served
    if comm.rank == 0:
        print(f"{setup.plan.name}: {setup.plan.analysis} "
              f"{'done' if status == 'converged' else status} "
              f"({time.perf_counter() - t0:.1f} s) -> {out}")
    if status != "converged":
        return _fail(message)
    return EXIT_OK



def _fail(message: str) -> int:
    _say(f"stopped: {message}")
    return EXIT_STOPPED



def _check(args) -> int:

    try:
        sc = scene_mod.load(args.scene)
    except scene_mod.SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_INPUT
    print(f"{args.scene}: valid scene '{sc.name}'"
          + (f"; {sc.estimate['summary']}" if getattr(sc, "estimate", None) else ""))
    return EXIT_OK


def _crosscheck(args) -> int:
    from dea_fenicsx.face import crosscheck

    return crosscheck.main(args)


def _export(args) -> int:
    _configure_logging(args)
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)

    from dea_fenicsx.face import export

    return export.main(args)


def _keys(_args) -> int:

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
                       "VTX fields and PNG figures into OUT (default results/<scene name>), "
                       "listed in OUT/.dea-manifest.json. Exit 0 done; 2 bad input, nothing "
                       "written (bad scene; an OUT that is /, the home or working directory "
                       "or an ancestor of it, or a non-empty directory without a manifest; "
                       "an OUT another run holds the lock .<name>.lock on; a --resume "
                       "checkpoint of another scene, mesh or process count); 3 solver "
                       "stopped early (instability/divergence; results up to the last "
                       "converged step, with that status); 130/143 interrupted by "
                       "SIGINT/SIGTERM at the next safe point (an optimization's checkpoint "
                       "kept, the --resume command printed); 1 unexpected error.")
    p.add_argument("scene", help="scene file (.toml)")
    p.add_argument("--out", help="output directory; written when the run is complete. An "
                   "existing one is replaced only if it is empty or was written by "
                   "dea-fenicsx (has .dea-manifest.json), and then only the entries the "
                   "manifest lists: other files in it are kept")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--verbose", action="store_true", help="progress and Newton iterations")
    p.add_argument("--no-figures", action="store_true", help="skip the figures (no pyvista)")
    p.add_argument("--resume", action="store_true",
                   help="optimizations (static and ESL): continue from the checkpoint of an "
                   "interrupted or stopped run (.<out>.partial/) instead of starting again; "
                   "refused (exit 2) if the checkpoint was written for another scene, mesh "
                   "or number of processes")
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
    p = sub.add_parser("export", help="device files (SVG, DXF, msh) of a result's design",
                       description="Export the electrode of a result directory (its "
                       "design.npz, else its scene's electrode) into it: electrode.svg and "
                       "electrode.dxf (outline, closed polylines in mm, holes as inner loops), "
                       "electrode.msh (conforming quadrilateral mesh, m, physical groups "
                       "electrode / passive) and electrode.json; with --sharp also the sharp "
                       "re-analysis on that mesh with the scene's own analysis and objective "
                       "(static; dynamic for an ESL optimization, of the plate or the mechanism: "
                       "the time-weighted objective) against the same objective of the smoothed "
                       "design (sharp.json). Exit 0 done, 2 bad input, 3 the sharp "
                       "re-analysis stopped early. See docs/device.md.")
    p.add_argument("result", help="result directory of a run (with design.npz)")
    p.add_argument("--scene", help="scene file (default: the one named in results.json)")
    p.add_argument("--formats", nargs="+", default=["svg", "dxf", "msh"],
                   choices=("svg", "dxf", "msh"), help="files to write (default all)")
    p.add_argument("--sharp", action="store_true",
                   help="also re-analyse the design with the sharp electrode (the "
                   "scene's own static, dynamic or mechanism analysis)")
    p.add_argument("--element-size", type=float, default=None,
                   help="element size h [m] of the conforming mesh (default the scene's)")
    p.set_defaults(func=_export)
    p = sub.add_parser("keys", help="print every scene key with unit, default and meaning",
                       description="Print the scene key reference as a Markdown table.")
    p.set_defaults(func=_keys)
    _stress_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def _stress(args) -> int:
    from dea_fenicsx.face import stress

    return stress.main(args)


def _stress_parser(sub) -> None:
    """``dea-fenicsx stress``: the stress suite (:mod:`face.stress`)."""
    p = sub.add_parser("stress", help="run the solver stress suite (table + heat map)",
                       description="Sweep the solvers over voltage step counts (1-200, "
                       "across pull-in), bulk ratios (1e1-1e5, both laws), mesh distortion "
                       "(0-0.3), grading and cell aspect ratio (to 1:50), thickness/size "
                       "(1e-1-1e-4), prestretch (1-6), time steps (1e-5-0.1 s) with rho_inf "
                       "(0-1) and random electrode designs, on coarse meshes. Every cell is "
                       "judged 'correct' (closed form met), 'clean' (converged or stopped "
                       "with a status; det F > 0, the expected inertia and a small residual "
                       "at every accepted state) or FAIL. Writes OUT/stress.csv, "
                       "OUT/stress.md and OUT/stress.png (only those files). Exit 0 if no "
                       "cell fails, 3 if one does, 2 on bad arguments.")
    p.add_argument("--out", default="results/stress",
                   help="directory of the table and figure (default results/stress)")
    p.add_argument("--full", action="store_true",
                   help="the full sweep (about 100 cells) instead of the coarse one (~50)")
    p.add_argument("--only", action="append", metavar="DIMENSION",
                   help="run only this dimension (repeatable): steps, bulk, mesh, "
                   "thickness, prestretch, dynamics, design")
    p.add_argument("--timeout", type=float, default=120.0,
                   help="seconds per cell before it is stopped at a safe point (a FAIL)")
    p.add_argument("--quiet", action="store_true", help="no line per cell")
    p.set_defaults(func=_stress)


if __name__ == "__main__":
    sys.exit(main())
