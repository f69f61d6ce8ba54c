"""The FEM problem of a scene (:func:`build`: mesh, plate, electrode, boundary conditions,
load stages), which system it is (a plate held by its conditions or the coupler of a
mechanism: :func:`static_solver`, :func:`analyse_dynamics`) and its static analysis
(:func:`solve`).

The stages of a scene, each run only if the scene asks for it:

1. ``prestretch`` (``prestretch.mode = 'stage'``): the unstretched film (mesh / lambda_p)
   is stretched equibiaxially to the frame by its boundary conditions; the predictor of
   each step is the homogeneous state diag(l, l, l3) with l3 from S33 = 0.
2. ``load``: point and edge loads and prescribed displacements ramped to their values.
3. ``voltage``: the voltage ramped from 0 to ``voltage.value``.

Probe displacements are measured from the state at the start of the first stage after
the prestretch (the frame configuration), or from the reference if there is none.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dea_fenicsx.base import levelset
from dea_fenicsx.base.mesh import PlateMesh
from dea_fenicsx.base.plan import (
    Plan,
    as_plan,
    bc_components,
    homogeneous_thickness_stretch,
    plate_mesh,
)
from dea_fenicsx.base.results import stage_history
from dea_fenicsx.base.scene import Scene, SceneError
from dea_fenicsx.physics import forms, kinematics
from dea_fenicsx.physics.forms import vertex_at
from dea_fenicsx.physics.mesh import to_dolfinx
from dea_fenicsx.solve import dynamics, linsolve, mechanism, newton

LOG = logging.getLogger(__name__)  # progress at INFO (the CLI shows it, rank 0)

_AXIS = {"x": 0, "y": 1, "z": 2}


@dataclass
class Setup:
    """Everything built from a scene before solving."""

    scene: Scene
    plate_mesh: PlateMesh  # reference mesh (unstretched for prestretch 'stage')
    mesh: object
    space: object
    model: object
    bc_dofs: np.ndarray
    stages: list
    probes: dict[str, tuple[float, float]]  # name -> reference point
    scale: float  # frame coordinates = scale * reference coordinates
    A_pre: np.ndarray  # homogeneous prestretch map
    newton_options: object = None
    timings: dict = field(default_factory=dict)
    joints: object = None  # base.rssr.Joints of a [mechanism] scene, else None
    plan: Plan | None = None  # the scene's typed, immutable plan (base.plan.Plan)




def _edge_facets(msh, box, edge: str):
    import dolfinx.mesh as dmesh

    xmin, ymin, xmax, ymax = box
    tol = 1e-9 * max(xmax - xmin, ymax - ymin)
    where = {"left": lambda x: np.abs(x[0] - xmin) < tol,
             "right": lambda x: np.abs(x[0] - xmax) < tol,
             "bottom": lambda x: np.abs(x[1] - ymin) < tol,
             "top": lambda x: np.abs(x[1] - ymax) < tol}[edge]
    msh.topology.create_connectivity(1, 2)
    facets = dmesh.locate_entities_boundary(msh, 1, where)
    if msh.comm.allreduce(len(facets)) == 0:
        raise SceneError(f"no mesh edge lies on the '{edge}' side of the domain")
    return facets




def _rim_facets(msh):
    """Every exterior facet (the rim of a disc)."""
    import dolfinx.mesh as dmesh

    msh.topology.create_connectivity(1, 2)
    return dmesh.locate_entities_boundary(msh, 1, lambda x: np.full(x.shape[1], True))


def _follower_loads(plan: Plan, msh, box, lam_p) -> tuple[list, list]:
    """The moment loads [(kind, vertex | facets, M)] and pressures [p] of the plan."""
    moments, pressures = [], []
    for i, ld in enumerate(plan.load):
        if ld.type == "pressure":
            pressures.append(float(ld.pressure))
        elif ld.type == "moment" and ld.where == "edge":
            moments.append(("edge", _edge_facets(msh, box, ld.edge), np.asarray(ld.moment)))
        elif ld.type == "moment":
            pt = np.asarray(ld.at) / lam_p
            if not vertex_at(msh, pt):
                raise SceneError(f"load[{i}].at: the point {list(ld.at)} is not a mesh vertex")
            moments.append(("point", pt, np.asarray(ld.moment, dtype=float)))
    return moments, pressures


def _boundary_dofs(plan: Plan, space, msh, box, scale) -> tuple[np.ndarray, np.ndarray]:
    """Dirichlet DOFs and the prescribed displacement increment per DOF (r only)."""
    import dolfinx.mesh as dmesh


    variant = plan.plate.variant
    all_dofs, disp = [], []
    for i, bc in enumerate(plan.bc):
        where = bc.where
        if where == "point":
            pt = np.asarray(bc.at) / scale
            if not vertex_at(msh, pt):
                raise SceneError(f"bc[{i}].at: the point {list(bc.at)} is not a mesh vertex")
            h = 1e-8 * max(box[2] - box[0], box[3] - box[1])
            ents = [(0, dmesh.locate_entities(
                msh, 0, lambda x, p=pt, h=h: np.hypot(x[0] - p[0], x[1] - p[1]) < h),
                     "point")]
        elif where == "boundary" and plan.geometry.type == "disc":  # the rim
            ents = [(1, _rim_facets(msh), "boundary")]
        elif where == "boundary":
            ents = [(1, _edge_facets(msh, box, e), e) for e in ("left", "right", "bottom", "top")]
        else:
            ents = [(1, _edge_facets(msh, box, where), where)]
        for dim, entities, edge in ents:
            for fld, comp in bc_components(variant, bc.type, edge, bc.components):
                dofs = space.dofs(fld, comp, dim, entities)
                all_dofs.append(dofs)
                d = bc.displacement[comp] if fld == "r" else 0.0
                disp.append(np.full(len(dofs), d))
    if not all_dofs:
        return np.zeros(0, np.int32), np.zeros(0)
    # A DOF named by several conditions keeps the displacement of the last one.
    prescribed = dict(zip(np.concatenate(all_dofs).tolist(), np.concatenate(disp).tolist(),
                          strict=True))
    dofs = np.array(sorted(prescribed), dtype=np.int32)
    return dofs, np.array([prescribed[d] for d in dofs])


def build(scene: Scene | Plan) -> Setup:
    """Build mesh, spaces, forms, boundary conditions and stages of a scene, from its
    :class:`base.plan.Plan` (a :class:`base.scene.Scene` is turned into its plan first;
    ``Setup.scene`` is then the scene, else None).

    Raises:
        SceneError: for problems only visible once the mesh exists (a point condition
            that is not at a vertex, an edge without mesh edges).
    """
    from mpi4py import MPI

    t0 = time.perf_counter()
    plan = as_plan(scene)
    lam_p = plan.lam_p
    pm = plan.reference_mesh(plate_mesh(plan))
    msh = to_dolfinx(pm, MPI.COMM_WORLD)
    box = pm.bounding_box()
    plate, mat = plan.plate, plan.material
    mu, bulk = plan.mu, plan.bulk
    material = forms.Material(mu, bulk, mat.law, plan.eps, mat.density)
    space = kinematics.plate_space(msh, plate.variant, plate.degree)
    el = plan.electrode
    width = plan.heaviside_width(pm)
    edge_loads, point_loads = [], []
    moment_loads, pressure_loads = _follower_loads(plan, msh, box, lam_p)
    for i, ld in enumerate(plan.load):
        if ld.type in ("moment", "pressure"):
            continue
        if ld.type == "edge":
            edge_loads.append((_edge_facets(msh, box, ld.edge), ld.force))
        else:
            pt = np.asarray(ld.at) / lam_p
            if not vertex_at(msh, pt):
                raise SceneError(f"load[{i}].at: the point {list(ld.at)} is not a mesh vertex")
            point_loads.append((pt, ld.force))
    t1 = time.perf_counter()
    model = forms.PlateModel(
        space, plan.thickness, material, quadrature_degree=plate.quadrature_degree,
        thickness_points=plate.thickness_points, electrode=plan.electrode_model,
        thickness_strain=plate.thickness_strain,
        heaviside_width=width, heaviside_floor=el.heaviside_floor,
        edge_loads=edge_loads, point_loads=point_loads, moment_loads=moment_loads,
        pressure_loads=pressure_loads)
    t2 = time.perf_counter()
    if el.type != "full":
        model.set_level_set(plan.level_set)

    bc_dofs, bc_disp = _boundary_dofs(plan, space, msh, box, lam_p)
    if plan.subspace == "in_plane":  # planar: hold the out-of-plane coordinates at 0
        space.set_subspace(space.out_of_plane_dofs(), fixed=bc_dofs)
    l3 = homogeneous_thickness_stretch(lam_p, mu, bulk, mat.law) if lam_p != 1.0 else 1.0
    A_pre = np.diag([lam_p, lam_p, l3])
    base = space.affine_values(A_pre)
    target = base.copy()
    target[bc_dofs] += bc_disp

    def predictor(s, sp, lp=lam_p):
        lam = 1 + s * (lp - 1)
        sp.set_affine(np.diag([lam, lam, homogeneous_thickness_stretch(
            lam, mu, bulk, mat.law)]))

    stages = []
    for spec in plan.stages(moved=bool(np.any(bc_disp != 0))):
        if spec.name == "prestretch":
            st = newton.Stage(spec.name, spec.steps, bc_target=base, predictor=predictor)
        else:
            st = newton.Stage(spec.name, spec.steps, voltage=spec.voltage,
                              load_factor=spec.load_factor, bc_target=target)
        st.max_cuts = spec.max_cuts
        stages.append(st)
    joints = plan.joints
    if joints is not None:
        mech = plan.mechanism
        for key in ("joint_A", "joint_B", "centre"):
            if not vertex_at(msh, getattr(mech, key)):
                raise SceneError(f"mechanism.{key}: the point {list(getattr(mech, key))} is "
                                 "not a mesh vertex")
        for st in stages:  # the joints set the prescribed values, not the stages
            st.bc_target = None
    probes = plan.probe_points
    if probes:
        space.evaluate(np.array(list(probes.values())))  # raises if a probe is outside
    timings = {"mesh": t1 - t0, "forms": t2 - t1, "setup": time.perf_counter() - t0}
    unknowns = space.Q.dofmap.index_map.size_global * space.Q.dofmap.index_map_bs
    LOG.info(f"mesh: {pm.num_cells} {pm.cell_type} cells, {unknowns} unknowns ({plate.variant})")
    if space.frozen is not None:
        n_frozen = msh.comm.allreduce(len(space._owned_global(space.frozen)))
        LOG.info(f"subspace: in_plane (planar scene; {n_frozen} out-of-plane unknowns held "
                 f"at 0, plate.subspace = '{plate.subspace}')")
    else:
        why = ("plate.subspace = 'full'" if plate.subspace == "full"
               else f"not planar: {plan.planar_obstacle}")
        LOG.info(f"subspace: full ({why})")
    sc = plan.solver
    opts = newton.NewtonOptions(rtol=sc.rtol, atol=plan.newton_atol,
                                 max_it=sc.max_iterations, linesearch=sc.linesearch,
                                 reuse=sc.newton == "reuse",
                                 linear=_linear_settings(sc))
    return Setup(scene if isinstance(scene, Scene) else None, pm, msh, space, model, bc_dofs,
                 stages, probes, lam_p, A_pre, opts, timings, joints, plan)


def _linear_settings(sc) -> linsolve.LinearSolverSettings | None:
    """The MUMPS settings of the scene's kept factorization: the process-wide
    :data:`linsolve.settings` with ``solver.blr_tolerance`` if that is > 0, else None
    (the process-wide settings themselves)."""
    if sc.blr_tolerance <= 0:
        return None
    return dataclasses.replace(linsolve.settings, blr_tolerance=float(sc.blr_tolerance))


def static_solver(setup: Setup, options=None):
    """The static solver of a built scene: :class:`newton.NewtonSolver` with the scene's
    Dirichlet DOFs, or for a [mechanism] the bordered plate + rocker-angle solver
    (:func:`mechanism.static_solver`, the coupler placed at ``dynamics.t_start``)."""

    if setup.joints is not None:
        return mechanism.static_solver(setup, options)
    return newton.NewtonSolver(setup.model, setup.bc_dofs, options or setup.newton_options)


def analyse_dynamics(setup: Setup, keep_states: bool = True):
    """Dynamic analysis of a built scene from ``dynamics.t_start`` to ``t_end``: the plate
    (:func:`dynamics.analyse`) or a [mechanism]'s coupler (:func:`mechanism.analyse`).
    Returns (solver, trajectory, static_state)."""
    if setup.joints is not None:
        return mechanism.analyse(setup, keep_states)
    return dynamics.analyse(setup, keep_states)


@dataclass
class Outcome:
    """What a static run produced (the CLI writes it to disk)."""

    setup: Setup
    status: str
    message: str
    stage_results: list
    probes: dict[str, dict]
    history: dict
    energies: dict
    electrode_area: float  # [m^2] on the reference mid-plane
    timings: dict
    mechanism: dict | None = None  # rocker angle, joint residuals and forces of a mechanism
    stages: list | None = None  # the stages the results belong to (None: the scene's)
    linear: dict | None = None  # what the linear solves cost (linear_record)

    @property
    def electrode_fraction(self) -> float:
        """Electrode area over design-domain area (the same in frame and reference)."""
        return self.electrode_area / self.setup.plate_mesh.area()


def solve(setup: Setup, newton_log: Callable[[int, float], None] | None = None) -> Outcome:
    """Run the stages of a built scene from its reference state; stop at the first stage
    that does not converge.

    The state, the voltage and the load factor are reset first (the reference
    configuration, zero loads), so that the Dirichlet targets and the probe baselines are
    those of the scene, whatever an earlier solve (an optimization) left in the model.
    ``newton_log(iteration, |R|)`` monitors the Newton iterations."""
    opts = dataclasses.replace(setup.newton_options, monitor=newton_log)
    t0 = time.perf_counter()
    setup.space.set_affine(np.eye(3))
    if getattr(setup.model, "follower", None) is not None:
        setup.model.follower.reset()  # the moments' angles from the reference state
    setup.model.voltage.value = 0.0
    setup.model.load_factor.value = 0.0
    solver = static_solver(setup, opts)
    names = list(setup.probes)
    pts = np.array([setup.probes[n] for n in names]) if names else np.zeros((0, 2))
    baseline = {"r": np.column_stack([pts, np.zeros(len(pts))]) if names else None}

    def probe():
        if not names:
            return {}
        r = setup.space.evaluate(pts)
        return {n: (r[i] - baseline["r"][i]).tolist() for i, n in enumerate(names)}

    results, status, message = [], newton.STATUS_OK, "converged"
    for stage in setup.stages:
        if stage.name != "prestretch" and names and baseline.get("frozen") is None:
            baseline["r"], baseline["frozen"] = setup.space.evaluate(pts), True
        res = newton.run_stage(solver, stage, probe, LOG.info)
        results.append(res)
        if res.status != newton.STATUS_OK:
            status, message = res.status, res.message
            break
    t_solve = time.perf_counter() - t0
    history = stage_history(results, names)
    final = setup.space.evaluate(pts) if names else np.zeros((0, 3))
    probes = _probe_records(setup, names, final, baseline["r"])
    mechanism_record = None
    if setup.joints is not None:
        rA, rB = solver.joint_residuals()
        mechanism_record = {"time": solver.time, "theta1": float(setup.joints.rssr.crank_angle(
            solver.time)), "theta3": solver.theta3, "joint_residual_A": rA,
            "joint_residual_B": rB, "spin_residual": solver.spin_residual(),
            "joint_forces": solver.joint_forces().tolist()}
        LOG.info(f"mechanism: theta3 = {solver.theta3:.9f} rad, joint residuals {rA:.2e}, "
            f"{rB:.2e} m")
    newton_timings = dict(solver.timings)
    newton_timings["linear_solve"] = newton_timings["newton"] - newton_timings["residual"] \
        - newton_timings["tangent"] - newton_timings["transfer"]
    linear = linear_record(solver)
    LOG.info(linear_summary(linear))
    outcome = Outcome(setup, status, message, results, probes, history,
                      setup.model.energies(), setup.model.electrode_area(),
                      {"solve": t_solve, **{f"newton_{k}": v for k, v in newton_timings.items()}},
                      mechanism_record, linear=linear)
    # free the SNES (its MUMPS factorizations and MPI communicators) now: its Python
    # callbacks hold the solver in a cycle the garbage collector cannot see, and a process
    # that solves a few hundred scenes (the test session) runs out of communicators
    solver.snes.destroy()
    return outcome


def linear_record(solver) -> dict:
    """What the linear solves of ``solver`` (a :class:`newton.NewtonSolver`) cost: the
    Newton corrections, the MUMPS factorizations of the system (kept ones with
    ``solver.newton = 'reuse'``; with 'full' one per Newton iteration plus one per exact
    inertia) and of the out-of-plane block on the in-plane subspace, the Krylov iterations
    (matrix-free tangent actions), the BLR tolerance (0: full rank) and, of the last kept
    factorization, the MUMPS statistics: flops RINFOG(3) (the full-rank count, also with
    BLR), factor entries INFOG(29), largest front INFOG(11)."""
    reuse = getattr(solver, "reuse", None)
    cfg = getattr(solver.options, "linear", None) or linsolve.settings
    rec = {"mode": "reuse" if reuse is not None else "full",
           "newton_iterations": int(solver.iterations),
           "factorizations": int(reuse.factorizations if reuse is not None else
                                 solver.iterations + getattr(solver, "inertia_checks", 0)),
           "block_factorizations": int(getattr(solver, "block_factorizations", 0)),
           "krylov_iterations": int(reuse.krylov_iterations) if reuse is not None else 0,
           "blr_tolerance": float(cfg.blr_tolerance) if reuse is not None else 0.0}
    if reuse is not None and reuse.factorized:
        F = linsolve.factor_matrix(reuse.ksp.getPC())
        rec.update(flops=float(F.getMumpsRinfog(3)), factor_entries=float(F.getMumpsInfog(29)),
                   max_front=int(F.getMumpsInfog(11)))
    return rec


def linear_summary(rec: dict) -> str:
    """One log line of :func:`linear_record`."""
    blr = (f"BLR cntl_7 = {rec['blr_tolerance']:g}" if rec["blr_tolerance"] > 0
           else "full rank")
    text = (f"linear solves: {rec['factorizations']} MUMPS LDL^T factorizations ({blr}, "
            f"Newton '{rec['mode']}'), {rec['block_factorizations']} of the out-of-plane "
            f"block, {rec['krylov_iterations']} Krylov iterations, "
            f"{rec['newton_iterations']} Newton corrections")
    if "flops" in rec:
        text += (f"; last factorization {rec['flops']:.3g} flops, "
                 f"{rec['factor_entries']:.3g} factor entries")
    return text


def _probe_records(setup: Setup, names, final: np.ndarray, base) -> dict[str, dict]:
    """Per probe: its scene point, final position and displacement from ``base``."""
    return {n: {"at": list(setup.plan.probe[i].at), "position": final[i].tolist(),
                "displacement": (final[i] - base[i]).tolist()}
            for i, n in enumerate(names)}


def state_outcome(setup: Setup, q: np.ndarray, *, name: str = "design",
                  newton_iterations: int = 0, negative_eigenvalues: int = -1,
                  seconds: float = 0.0) -> Outcome:
    """The :class:`Outcome` of a state in hand, without solving anything: ``q`` (local
    array on Q) is an equilibrium at the model's current voltage and load factor (e.g.
    the optimizer's state of its last design).  Its history is one step of one stage
    ``name``; the probe displacements are measured from the frame configuration
    (``scale`` times the reference points), as the optimizer's objectives are."""
    space, model = setup.space, setup.model
    space.q.x.array[: len(q)] = q
    space.q.x.scatter_forward()
    space.prolong()
    names = list(setup.probes)
    pts = np.array([setup.probes[n] for n in names]) if names else np.zeros((0, 2))
    base = np.column_stack([setup.scale * pts, np.zeros(len(pts))])
    final = space.evaluate(pts) if names else np.zeros((0, 3))
    probes = _probe_records(setup, names, final, base)
    voltage, factor = float(model.voltage.value), float(model.load_factor.value)
    step = newton.StepRecord(name, 1.0, voltage, factor, newton_iterations,
                             negative_eigenvalues,
                             {n: probes[n]["displacement"] for n in names},
                             model.min_jacobian())
    result = newton.StageResult(newton.STATUS_OK, "converged", 1.0, voltage, [step], 0,
                                newton_iterations, seconds, None, negative_eigenvalues, 0)
    return Outcome(setup, newton.STATUS_OK, "converged", [result], probes,
                   stage_history([result], names), model.energies(), model.electrode_area(),
                   {"solve": seconds}, None, [newton.Stage(name, 1)])


def nodal_fields(setup: Setup) -> dict[str, np.ndarray] | None:
    """Vertex fields gathered on rank 0 (None elsewhere), in the exchange-format layout.

    Reference coordinates are those of the model's reference mid-plane (for prestretch
    'stage' the unstretched film).  ANCF results also carry the nodal gradients.
    """
    import dolfinx.fem as fem

    space, msh = setup.space, setup.mesh
    if space.variant == "ancf":
        im = space.Q.dofmap.index_map
        n = im.size_local
        X = space.Q.tabulate_dof_coordinates()[:n]
        blocks = space.q.x.array.reshape(-1, 12)[:n]
        local = {"reference_coordinates": X, "position": blocks[:, 0:3],
                 "r_x": blocks[:, 3:6], "r_y": blocks[:, 6:9], "r_z": blocks[:, 9:12]}
    else:
        V1 = fem.functionspace(msh, ("Lagrange", 1, (3,)))
        n = V1.dofmap.index_map.size_local
        r0, d = space.fields
        out = {}
        for name, expr in (("position", r0), ("r_z", d)) if d is not None else \
                (("position", r0),):
            f = fem.Function(V1)
            f.interpolate(fem.Expression(expr, V1.element.interpolation_points))
            out[name] = f.x.array.reshape(-1, 3)[:n]
        local = {"reference_coordinates": V1.tabulate_dof_coordinates()[:n], **out}
    X = local["reference_coordinates"].copy()
    X[:, 2] = 0.0
    local["reference_coordinates"] = X
    local["displacement"] = local["position"] - X
    model = setup.model
    if model.phi is not None:
        phi = model.phi
        Vp = phi.function_space
        ip = Vp.dofmap.index_map.size_local
        # degree-1 Lagrange on the same mesh: match vertices by coordinates
        xp = Vp.tabulate_dof_coordinates()[:ip, :2]
        order = match_vertices(X[:, :2], xp)
        local["level_set"] = phi.x.array[:ip][order]
        local["indicator"] = levelset.heaviside_np(
            local["level_set"], model.heaviside_width, model.heaviside_floor)
    else:
        local["indicator"] = np.ones(len(X))
    gathered = {k: msh.comm.gather(v, root=0) for k, v in local.items()}
    if msh.comm.rank != 0:
        return None
    return {k: np.concatenate(v) for k, v in gathered.items()}


def match_vertices(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Indices ``i`` with ``b[i] == a`` row by row (same point sets)."""
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(b).query(a)
    if len(dist) and dist.max() > 1e-9 * (np.ptp(b) + 1e-300):
        raise RuntimeError("vertex sets do not match")
    return idx
