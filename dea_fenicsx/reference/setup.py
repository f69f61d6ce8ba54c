"""A scene on the reference solver's mesh: the reference problem, loads, Dirichlet DOFs
and stages built from a :class:`base.plan.Plan` (:func:`build`), the probes (containing
cell, inverse bilinear map, ACM interpolation), the energies and the electrode area.

Part of the reference run (:mod:`dea_fenicsx.reference.run`, which re-exports these
names); independent of the FEniCSx path as described there.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from dea_fenicsx.base.plan import Plan, as_plan, bc_components, plate_mesh
from dea_fenicsx.base.scene import Scene, SceneError
from dea_fenicsx.reference import solver as rs
from dea_fenicsx.reference.assembly import _thickness_condensation

_FIELDS = {"r": 0, "r_x": 1, "r_y": 2, "r_z": 3}


# ---------------------------------------------------------------------------
# Setup
# ---------------------------------------------------------------------------
@dataclasses.dataclass
class _Stage:
    name: str
    steps: int
    voltage: tuple[float, float]
    load_factor: tuple[float, float]
    bc_target: np.ndarray          # values at the Dirichlet DOFs at the end of the stage
    predictor: Callable | None = None   # s -> full state (N, 4, 3)
    max_cuts: int = 14


@dataclasses.dataclass
class _Setup:
    scene: Scene
    points: np.ndarray      # reference mesh (unstretched for prestretch 'stage')
    cells: np.ndarray
    problem: rs.ReferenceProblem
    point_loads: list       # [(node, force (3,))] at load factor 1
    edge_loads: list        # [((n1, n2), traction (3,))] at load factor 1
    d_idx: np.ndarray       # Dirichlet DOFs (sorted, unique)
    stages: list
    probes: dict            # name -> reference point (x, y)
    scale: float            # lambda_p
    q0: np.ndarray          # reference state, flat
    timings: dict
    plan: Plan | None = None  # the scene's base.plan.Plan


def _affine_state(points: np.ndarray, A: np.ndarray) -> np.ndarray:
    """r = A (x, y, 0), r_x = A e1, r_y = A e2, r_z = A e3; shape (N, 4, 3)."""
    q = np.zeros((len(points), 4, 3))
    X = np.column_stack([points, np.zeros(len(points))])
    q[:, 0] = X @ A.T
    q[:, 1], q[:, 2], q[:, 3] = A[:, 0], A[:, 1], A[:, 2]
    return q


def thickness_stretch(stretch: float, problem: rs.ReferenceProblem) -> float:
    """lambda_3 of the equibiaxial state diag(l, l, lambda_3) with P_33 = 0 (no field).

    Uses the reference solver's own first Piola stress (:func:`reference_solver.material_response`).
    """
    from scipy.optimize import brentq

    def p33(l3):
        F = np.diag([stretch, stretch, l3])
        _, P = rs.material_response(F, law=problem.law, mu=problem.mu, lam=problem.lam,
                                    kappa=problem.kappa, order=1)
        return P[2, 2]

    return float(brentq(p33, 1e-6, 10.0, xtol=1e-15, rtol=1e-15))


def _boundary_edges(cells: np.ndarray) -> np.ndarray:
    """Edges (n1, n2) that belong to exactly one cell, in that cell's CCW order."""
    e = np.concatenate([cells[:, [k, (k + 1) % 4]] for k in range(4)])
    key = np.sort(e, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return e[counts[inv.ravel()] == 1]


def _edge_on_side(points, cells, box, edge: str, what: str) -> np.ndarray:
    """Boundary edges with both vertices on one side of the bounding box."""
    xmin, ymin, xmax, ymax = box
    tol = 1e-9 * max(xmax - xmin, ymax - ymin)
    axis, value = {"left": (0, xmin), "right": (0, xmax), "bottom": (1, ymin),
                   "top": (1, ymax)}[edge]
    be = _boundary_edges(cells)
    on = np.abs(points[be, axis] - value) < tol
    sel = be[on.all(axis=1)]
    if len(sel) == 0:
        raise SceneError(f"{what}: no mesh edge lies on the '{edge}' side of the domain")
    return sel


def _vertex(points, pt, box, what: str) -> int:
    h = 1e-8 * max(box[2] - box[0], box[3] - box[1])
    d = np.hypot(points[:, 0] - pt[0], points[:, 1] - pt[1])
    i = int(np.argmin(d))
    if d[i] >= h:
        raise SceneError(f"{what}: the point {list(np.asarray(pt).tolist())} is not a mesh vertex")
    return i


def build(scene: Scene | Plan, log: Callable[[str], None] | None = None) -> _Setup:
    """Mesh, reference problem, Dirichlet DOFs and stages of a static ANCF scene, from its
    :class:`base.plan.Plan` (the plan of a :class:`base.scene.Scene`)."""
    log = log or (lambda _m: None)
    t0 = time.perf_counter()
    plan = as_plan(scene)
    if plan.analysis not in ("static", "dynamic"):
        raise SceneError(f"scene.analysis: the reference solver runs only 'static' and "
                         f"'dynamic' scenes, got {plan.analysis!r}")
    plate = plan.plate
    if plate.variant != "ancf":
        raise SceneError(f"plate.variant: the reference solver implements only the 'ancf' "
                         f"plate, got {plate.variant!r}")
    mat, el = plan.material, plan.electrode
    lam_p = plan.lam_p
    pm = plate_mesh(plan)
    if pm.cell_type != "quadrilateral":
        raise SceneError(f"geometry.cell_type: the reference ANCF solver needs quadrilateral "
                         f"cells, got {pm.cell_type!r}")
    ref_mesh = plan.reference_mesh(pm)
    points = np.array(ref_mesh.points, dtype=float)
    cells = np.array(pm.cells, dtype=np.int64)
    xmin, ymin = points.min(axis=0)
    xmax, ymax = points.max(axis=0)
    box = (float(xmin), float(ymin), float(xmax), float(ymax))

    mu, bulk = plan.mu, plan.bulk
    width = plan.heaviside_width(ref_mesh)
    phi = plan.level_set(points[:, 0], points[:, 1])
    q_deg = plate.quadrature_degree
    problem = rs.ReferenceProblem(
        points=points, cells=cells, H=plan.thickness, mu=mu, law=mat.law,
        lam=bulk if mat.law == "logJ" else 0.0,
        kappa=bulk if mat.law == "penalty" else 0.0,
        eps=plan.eps, voltage=0.0, phi=phi,
        heaviside_width=width, heaviside_floor=el.heaviside_floor,
        # basix's default rule on quadrilaterals: Gauss-Jacobi (= Gauss-Legendre),
        # (degree + 2) // 2 points per direction
        n_gauss=(q_deg + 2) // 2, n_gauss_z=plate.thickness_points,
        thickness_strain=plate.thickness_strain)

    # loads (at load factor 1)
    point_loads, edge_loads = [], []
    for i, ld in enumerate(plan.load):
        if ld.type == "point":
            n = _vertex(points, np.asarray(ld.at) / lam_p, box, f"load[{i}].at")
            point_loads.append((n, np.asarray(ld.force, dtype=float)))
        else:
            for e in _edge_on_side(points, cells, box, ld.edge, f"load[{i}].edge"):
                edge_loads.append(((int(e[0]), int(e[1])), np.asarray(ld.force, dtype=float)))

    # Dirichlet DOFs and the prescribed displacement per DOF (last condition wins)
    prescribed: dict[int, float] = {}
    for i, bc in enumerate(plan.bc):
        where = bc.where
        if where == "point":
            groups = [([_vertex(points, np.asarray(bc.at) / lam_p, box, f"bc[{i}].at")],
                       "point")]
        else:
            sides = ("left", "right", "bottom", "top") if where == "boundary" else (where,)
            groups = [(np.unique(_edge_on_side(points, cells, box, s, f"bc[{i}].where")), s)
                      for s in sides]
        for nodes, side in groups:
            for fld, comp in bc_components("ancf", bc.type, side, bc.components):
                d = bc.displacement[comp] if fld == "r" else 0.0
                for n in nodes:
                    prescribed[rs.dof_index(n, _FIELDS[fld], comp)] = d
    d_idx = np.array(sorted(prescribed), dtype=np.int64)
    d_disp = np.array([prescribed[k] for k in d_idx.tolist()])

    # stages
    q0 = rs.reference_state(points).reshape(-1)
    l3 = thickness_stretch(lam_p, problem) if lam_p != 1.0 else 1.0
    base = _affine_state(points, np.diag([lam_p, lam_p, l3])).reshape(-1)
    target = base[d_idx] + d_disp

    def predictor(s, lp=lam_p):
        lam = 1.0 + s * (lp - 1.0)
        return _affine_state(points, np.diag([lam, lam, thickness_stretch(lam, problem)]))

    stages = []
    for spec in plan.stages(moved=bool(np.any(d_disp != 0))):
        if spec.name == "prestretch":
            stages.append(_Stage(spec.name, spec.steps, spec.voltage, spec.load_factor,
                                 base[d_idx], predictor, max_cuts=spec.max_cuts))
        else:
            stages.append(_Stage(spec.name, spec.steps, spec.voltage, spec.load_factor,
                                 target, max_cuts=spec.max_cuts))
    probes = plan.probe_points
    if probes:
        locate(points, cells, np.array(list(probes.values())))  # raises if outside
    log(f"mesh: {len(cells)} quadrilateral cells, {problem.num_dofs} unknowns (ancf, reference)")
    return _Setup(scene if isinstance(scene, Scene) else None, points, cells, problem,
                  point_loads, edge_loads, d_idx, stages, probes, lam_p, q0,
                  {"setup": time.perf_counter() - t0}, plan)


# ---------------------------------------------------------------------------
# Probes: containing cell, inverse bilinear map, ACM interpolation
# ---------------------------------------------------------------------------
def _pull_back(xe: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Parametric point (xi, eta) in [0, 1]^2 of the bilinear map of ``xe`` (4, 2) at p."""
    xi = np.array([0.5, 0.5])
    for _ in range(50):
        N, Nx, Ne = rs.bilinear_shape_functions(xi[0], xi[1])
        r = N @ xe - p
        J = np.column_stack([Nx @ xe, Ne @ xe])
        dxi = np.linalg.solve(J, -r)
        xi = xi + dxi
        if np.abs(dxi).max() < 1e-15:
            break
    return xi


def locate(points: np.ndarray, cells: np.ndarray, pts: np.ndarray):
    """For each point (n, 2): (cell index, parametric point) of a cell containing it.

    Raises SceneError for points outside the mesh.
    """
    xe_all = points[cells]                              # (M, 4, 2)
    lo, hi = xe_all.min(axis=1), xe_all.max(axis=1)
    h = 1e-10 * float(np.ptp(points, axis=0).max())
    out = []
    for p in np.asarray(pts, dtype=float).reshape(-1, 2):
        cand = np.nonzero(np.all((lo - h <= p) & (p <= hi + h), axis=1))[0]
        best = None
        for c in cand:
            xi = _pull_back(xe_all[c], p)
            excess = float(np.max(np.maximum(np.maximum(-xi, xi - 1.0), 0.0)))
            if best is None or excess < best[2]:
                best = (int(c), xi, excess)
            if excess == 0.0:
                break
        if best is None or best[2] > 1e-9:
            raise SceneError(f"probe: point {p.tolist()} is outside the plate mesh")
        out.append((best[0], np.clip(best[1], 0.0, 1.0)))
    return out


def evaluate(setup: _Setup, q: np.ndarray, located) -> np.ndarray:
    """Mid-plane position r0 at points located by :func:`locate`; (n, 3)."""
    return _evaluate(setup.points, setup.cells, q, located)


def _evaluate(points, cells, q, located) -> np.ndarray:
    q = np.asarray(q).reshape(-1, 4, 3)
    vals = np.zeros((len(located), 3))
    for i, (c, xi) in enumerate(located):
        xe = points[cells[c]]
        _, S0, _, _ = rs.element_kinematics(xe, [xi[0]], [xi[1]], [0.0])
        e = q[cells[c]].reshape(16, 3)          # A = 4 * vertex + field
        vals[i] = S0[0] @ e
    return vals


def interpolate(points, cells, q, pts) -> np.ndarray:
    """Mid-plane position r0 (n, 3) of the ANCF state q (N, 4, 3) at reference points (n, 2).

    The containing cell is searched, the bilinear map inverted by Newton's method and
    the reference solver's ACM interpolant evaluated there.
    """
    points = np.asarray(points, dtype=float)
    cells = np.asarray(cells, dtype=np.int64)
    return _evaluate(points, cells, q, locate(points, cells, pts))


# ---------------------------------------------------------------------------
# Energies
# ---------------------------------------------------------------------------
def energies(setup: _Setup, q: np.ndarray) -> dict[str, float]:
    """Elastic, electric (enthalpy), external and total energy at the problem's loads.

    Same conventions as ``model.PlateModel.energies``: external = -(f . (q - q_ref)),
    the consistent load vector f of the point forces and edge tractions at the current
    load factor (= -s f.(q - q_ref) - s int t.u0 ds).
    """
    pb = setup.problem
    geom = rs._geometry(pb)
    h = rs._indicator(pb, geom)
    q = np.asarray(q, dtype=float).reshape(-1)
    qe = q[geom["dofs"]].reshape(len(setup.cells), 16, 3)
    F = np.einsum("cAi,cqAJ->cqiJ", qe, geom["B"])
    efield = np.array([0.0, 0.0, pb.voltage / pb.H])
    stab = 0.0
    if pb.enhanced:  # the condensed thickness parameters: F(z; p), and mu beta^2 / 2
        p, t = _thickness_condensation(pb, geom, h, geom["W"], F, efield)[:2]
        F = F.copy()
        F[..., :, 2] *= t[..., None]
        if pb.mean_enhanced:
            Z = geom["Z"]
            stab = pb.mu / 2 * float(np.sum(geom["W"].reshape(p.shape[0], -1, Z)
                                            * p[..., -1:] ** 2))
    psi_m, _ = rs.material_response(F, law=pb.law, mu=pb.mu, lam=pb.lam, kappa=pb.kappa,
                                    order=1)
    # with all moduli zero the density is the electric enthalpy alone (W_m = 0 exactly)
    psi_e, _ = rs.material_response(F, law=pb.law, mu=0.0, lam=0.0, kappa=0.0, eps=pb.eps,
                                    efield=efield, indicator=h, order=1)
    W = geom["W"]
    elastic = float(np.sum(W * psi_m)) + stab
    electric = float(np.sum(W * psi_e)) if pb.eps != 0.0 and pb.voltage != 0.0 else 0.0
    fext = rs.external_force(pb, 1.0)
    external = 0.0 - float(fext @ (q - setup.q0))
    return {"elastic": elastic, "electric": electric, "external": external,
            "total": elastic + electric + external}


def _mesh_area(setup: _Setup) -> float:
    x, y = setup.points[setup.cells, 0], setup.points[setup.cells, 1]
    return float(0.5 * np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y))


def electrode_area(setup: _Setup) -> float:
    """int_A H_s(phi) dA over the reference mid-plane (same in-plane rule as the forms)."""
    pb = setup.problem
    geom = rs._geometry(pb)
    h = rs._indicator(pb, geom)
    return float(np.sum(geom["W"] * h)) / pb.H
