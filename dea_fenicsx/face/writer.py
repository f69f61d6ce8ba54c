"""The output writer: results.json, fields.npz, VTX fields, figures and design.npz of a run,
published atomically into its result directory (``face.outdir``).

One path for every analysis: :func:`write_outputs` writes a static or dynamic
:class:`problem.Outcome` (the result dict by :func:`base.results.record`, as the reference
solver's), with a dynamic run's trajectory figures (:func:`dynamic_figures`) and an
optimization's design (:func:`write_design`, :func:`optimization_figures`); :func:`publish`
makes it appear in the result directory at once.  Progress goes to the ``dea_fenicsx``
logger (``log`` callables that forward to it are passed by the command line).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from mpi4py import MPI

from dea_fenicsx import __version__
from dea_fenicsx.base import interrupt, levelset, results
from dea_fenicsx.base.rssr import rigid_positions
from dea_fenicsx.face import export, outdir
from dea_fenicsx.solve.problem import Outcome, match_vertices, nodal_fields

if TYPE_CHECKING:
    from dea_fenicsx.face.figures_mechanism import MechanismFrame

LOG = logging.getLogger("dea_fenicsx")


def publish(out: Path, write, scene_name: str | None = None) -> None:
    """Call ``write(tmp)`` on every process into a fresh ``.<out>.partial-<pid>`` directory
    and install it into ``out`` when complete (:func:`outdir.install`: the manifest's
    entries replaced, the user's files kept); nothing half-written is left behind."""
    comm = MPI.COMM_WORLD
    interrupt.check()  # the last safe point: once writing has begun, it is finished
    tmp = outdir.sibling(out, f".partial-{os.getpid()}")
    tmp = comm.bcast(tmp) if comm.size > 1 else tmp
    try:
        outdir.on_root(tmp.mkdir, 0o777, True, False)
        comm.barrier()
        write(tmp)
        comm.barrier()
        outdir.on_root(outdir.install, tmp, out, scene_name)
    finally:
        if comm.rank == 0 and tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def write_design(opt, directory: Path, setup, alpha: np.ndarray | None = None) -> None:
    """``design.npz`` of an optimization (static or ESL): the RBF knots and shape
    parameter, the coefficients ``alpha`` (default ``opt.alpha``) and ``alpha_initial``,
    and the smoothed Heaviside's ``heaviside_width`` and ``heaviside_floor``."""
    np.savez(directory / "design.npz", knots=opt.rbf.knots,
             alpha=opt.alpha if alpha is None else alpha, alpha_initial=opt.alpha0,
             shape_parameter=opt.rbf.c, heaviside_width=setup.model.heaviside_width,
             heaviside_floor=setup.model.heaviside_floor)


def optimization_figures(opt, directory: Path, which) -> None:
    """The initial electrode and the objective and volume histories of an optimization."""
    if not which:
        return
    from dea_fenicsx.face import figures  # pyvista: only when figures are asked for

    pm, lam = opt.setup.plate_mesh, opt.setup.scale
    frame = pm.points * lam
    model = opt.setup.model
    basis = opt.rbf.basis(frame)
    probes = {n: (x * lam, y * lam) for n, (x, y) in opt.setup.probes.items()}
    ind0 = levelset.heaviside_np(basis @ opt.alpha0, model.heaviside_width, model.heaviside_floor)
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


def result_record(outcome, extra: dict | None = None) -> dict:
    """The version-1 result dict of an outcome of the FEniCSx solver."""
    import dolfinx

    setup = outcome.setup
    space = setup.space
    return results.record(
        solver={"name": "dea-fenicsx", "version": __version__, "dolfinx": dolfinx.__version__,
                "variant": space.variant, "subspace": space.subspace},
        scene=setup.plan, status=outcome.status, message=outcome.message,
        mesh=(setup.plate_mesh.num_cells, setup.plate_mesh.num_points,
              space.Q.dofmap.index_map.size_global * space.Q.dofmap.index_map_bs),
        probes=outcome.probes, history=outcome.history, energies=outcome.energies,
        electrode_area=outcome.electrode_area, electrode_fraction=outcome.electrode_fraction,
        stages=outcome.stages or setup.stages, stage_results=outcome.stage_results,
        last_converged_voltage=setup.model.voltage.value,
        timings={**setup.timings, **outcome.timings},
        extras={**({"mechanism": outcome.mechanism} if outcome.mechanism else {}),
                **({"linear_solver": outcome.linear} if getattr(outcome, "linear", None)
                   else {}),
                **(extra or {})})


def write_outputs(outcome, directory: Path, extra: dict | None = None, *,
                  trajectory=None, opt=None, alpha: np.ndarray | None = None) -> None:
    """Write results.json, fields.npz, VTX fields and figures of an outcome into ``directory``.

    ``outcome`` is a :class:`problem.Outcome` (static, or dynamic by
    :func:`dynamic_outcome`); what is written follows the scene's ``output`` section.
    ``extra``: further top-level entries of results.json; ``trajectory``: a dynamic run's
    (its figures by :func:`dynamic_figures`); ``opt``: an optimizer, whose design
    (``alpha``, default ``opt.alpha``) :func:`write_design` writes, with its figures.
    The directory must exist; where it was written is logged at INFO.
    """
    setup = outcome.setup
    output = setup.plan.output
    which = output.figures
    root = setup.mesh.comm.rank == 0
    t0 = time.perf_counter()
    fields = nodal_fields(setup) if output.fields or which else None
    result = result_record(outcome, extra)
    if root:
        results.write(directory, result, fields if output.fields else None)
    if output.fields:
        _write_vtx(setup, directory / "fields.bp")
    if which and root:
        _figures(setup, fields, directory, which, output.displacement_scale)
    if trajectory is not None and root:
        dynamic_figures(outcome, trajectory, directory)
    if opt is not None and root:
        write_design(opt, directory, setup, alpha)
        optimization_figures(opt, directory, which)
    if output.export and root:  # device files: SVG/DXF outline, conforming .msh
        export.write_device_files(setup.plan, export.plan_phi(setup.plan, opt, alpha),
                                  directory, log=LOG.info)
    result["timings"]["output"] = time.perf_counter() - t0
    if root:
        results.write(directory, result, None)
    LOG.info(f"wrote {directory}")


def dynamic_outcome(setup, traj, status: str, message: str) -> tuple[Outcome, dict]:
    """The outcome of a time integration (complete or stopped early, ``traj`` up to its
    last converged output instant) and the further result entries of a mechanism
    (``{"mechanism": ...}``: largest joint and spin residuals, driver work; else ``{}``).
    Sets the model's voltage to the last output instant's."""
    setup.model.voltage.value = traj.voltage[-1]  # the last output instant's (converged)
    hist = {"t": traj.t, "voltage": traj.voltage, "probes": traj.probes,
            "velocity": traj.velocity, "kinetic_energy": traj.kinetic,
            "potential_energy": traj.potential}
    extra = {}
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
    final = {n: {"at": [p.at[0], p.at[1]], "displacement": traj.probes[n][-1],
                 "velocity": traj.velocity[n][-1]}
             for n, p in zip(setup.probes, setup.plan.probe, strict=True)}
    outcome = Outcome(setup, status, message, [], final, hist, setup.model.energies(),
                      setup.model.electrode_area(),
                      {"dynamics": traj.seconds, "newton_iterations": traj.newton_iterations,
                       "step_cuts": traj.cuts})
    return outcome, extra


def draws_mechanism(setup) -> bool:
    """Whether the run draws its mechanism (the trajectory must then keep its states)."""
    return setup.joints is not None and "mechanism" in setup.plan.output.figures


def dynamic_figures(outcome, traj, directory: Path) -> None:
    """The figures of a time integration (rank 0): the probe histories and, for a
    mechanism (:func:`draws_mechanism`), six instants, the animation and the rocker angle
    against the rigid linkage's."""
    setup = outcome.setup
    if not setup.plan.output.figures:
        return
    from dea_fenicsx.face import figures, figures_mechanism  # pyvista

    for n in traj.probes:
        u = np.array(traj.probes[n])
        figures.line_plot(directory / f"history_{n}.png",
                          [(f"u_{c}", traj.t, u[:, i]) for i, c in enumerate("xyz")],
                          xlabel="t [s]", ylabel="displacement [m]", title=f"probe {n}")
    if not draws_mechanism(setup):
        return
    frames = mechanism_frames(setup, traj)
    cells = setup.plate_mesh.cells
    step = max(1, (len(frames) - 1) // 5)
    figures_mechanism.mechanism_instants(directory / "mechanism.png", frames[::step], cells,
                                         title=f"{setup.plan.name}: mechanism, displacement "
                                         "from the rigid linkage [m]")
    figures_mechanism.mechanism_animation(directory / "mechanism.gif", frames, cells,
                                          title=setup.plan.name)
    mech = outcome.history["mechanism"]
    figures.line_plot(directory / "history_rocker.png",
                      [("theta3 - theta3 (rigid linkage)", traj.t,
                        np.array(mech["theta3"]) - np.array(mech["theta3_rigid"]))],
                      xlabel="t [s]", ylabel="rocker angle difference [rad]",
                      title="rocker angle: DE coupler vs rigid coupler")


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
    from dea_fenicsx.face import figures  # pyvista

    pm = setup.plate_mesh
    lam = setup.scale
    frame = pm.points * lam  # draw in scene (frame) coordinates
    order = match_vertices(pm.points, fields["reference_coordinates"][:, :2])
    ind = fields["indicator"][order]
    probes = {n: (x * lam, y * lam) for n, (x, y) in setup.probes.items()}
    if "electrode" in which:
        figures.electrode_layout(frame, pm.cells, ind, directory / "electrode.png",
                                 title=f"{setup.plan.name}: electrode", probes=probes)
    if "deformed" in which:
        # displacement from the frame configuration (the reference without prestretch);
        # for a mechanism from the rigid linkage's placement at the final time
        base = np.column_stack([frame, np.zeros(len(frame))])
        if setup.joints is not None:
            d = setup.plan.dynamics
            t = d.t_end if setup.plan.analysis != "static" else d.t_start
            base = rigid_positions(setup.joints, pm.points, t)
        figures.deformed_plate(base, pm.cells, fields["position"][order] - base,
                               directory / "deformed.png",
                               title=f"{setup.plan.name}: displacement [m]",
                               scale=scale, indicator=ind, probes=probes)


def mechanism_frames(setup, traj) -> list[MechanismFrame] | None:
    """Drawing data of a mechanism trajectory (``keep_states=True``) for
    ``figures_mechanism.mechanism_instants`` / ``mechanism_animation``, gathered on rank 0
    (None elsewhere): per output instant (a :class:`MechanismFrame`) the plate's vertex
    positions (in ``setup.plate_mesh``
    order), the displacement from the rigid linkage's placement (what the plate's
    deformation adds), the electrode indicator, the rigid links (crank A0-A, rocker B0-B,
    ground A0-B0) and the joints."""
    from dea_fenicsx.face.figures_mechanism import MechanismFrame  # (pyvista inside)

    joints, m = setup.joints, setup.joints.rssr
    space, pm = setup.space, setup.plate_mesh
    frames = []
    n = len(space.q.x.array)
    for k, t in enumerate(traj.t):
        space.q.x.array[:] = traj.q[k][:n]
        space.q.x.scatter_forward()
        space.prolong()
        fields = nodal_fields(setup)
        if fields is None:
            continue
        order = match_vertices(pm.points, fields["reference_coordinates"][:, :2])
        pos = fields["position"][order]
        A = m.crank_tip(m.crank_angle(t))
        B = m.rocker_tip(traj.extra["theta3"][k])
        A0, B0 = np.array(m.A0), np.array(m.B0)
        P = space.evaluate(np.array([joints.point_P]))[0]
        frames.append(MechanismFrame(
            time=float(t), points=pos,
            displacement=pos - rigid_positions(joints, pm.points, t),
            indicator=fields["indicator"][order], links=[(A0, A), (B0, B), (A0, B0)],
            joints={"A0": A0, "B0": B0, "A": A, "B": B, "P": P}))
    return frames if setup.mesh.comm.rank == 0 else None
