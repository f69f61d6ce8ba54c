"""Assembly level of the reference solver: the problem container, the global layout of
the nodal coordinates, per-cell quadrature data, the element and global energy, residual
and tangent, the external force, min det F and the inertia of a symmetric matrix.

The model is described in :mod:`dea_fenicsx.reference.solver`, which re-exports these
names; NumPy and SciPy only.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from dea_fenicsx.reference.elements import (
    _CORNERS,
    _gauss_01,
    condense_thickness_parameter,
    element_kinematics,
    material_response,
    smoothed_heaviside,
)

_EPS = np.finfo(float).eps


# ---------------------------------------------------------------------------
# Problem container
# ---------------------------------------------------------------------------
@dataclass
class ReferenceProblem:
    """Static ANCF DE-plate problem.

    Parameters
    ----------
    points, cells : mesh, (N, 2) float and (M, 4) int, cells counter-clockwise.
    H : reference thickness.
    mu : shear modulus.
    law : "logJ" or "penalty" (see module docstring).
    lam : Lame parameter of the "logJ" law.
    kappa : penalty (bulk) modulus of the "penalty" law.
    eps : permittivity.
    voltage : Phi (full value; scaled by the load factor in :func:`solve`).
    phi : nodal level-set values (N,), or None for a full electrode (h_e = 1).
    heaviside_width : Delta of the smoothed Heaviside.
    heaviside_floor : alpha_H of the smoothed Heaviside.
    indicator_override : if not None, constant h_e used everywhere (e.g. 1.0).
    n_gauss, n_gauss_z : Gauss-Legendre points per parametric direction / in z.
    point_forces : sequence of (node, (fx, fy, fz)) dead forces acting on r.
    edge_tractions : sequence of ((n1, n2), (tx, ty, tz)): uniform dead
        traction per unit reference length on the boundary edge n1-n2 (both
        must be consecutive vertices of one cell), acting on r0; integrated
        with n_gauss Gauss-Legendre points along the edge.
    dirichlet : sequence of (node, field 0..3, comp 0..2, value).
    thickness_strain : "enhanced" (default): the enhanced gradient F(z; alpha, beta) =
        F(z) diag(1, 1, 1 + beta + z alpha), alpha and beta condensed at each in-plane
        Gauss point by a local Newton iteration (:func:`elements.condense_thickness_parameter`)
        with the stabilization mu beta^2 / 2 per unit volume added to the energy, the element
        force and tangent those of the condensed energy (K_qq - K_qp K_pp^-1 K_pq);
        "linear": beta = 0 (alpha only); "constant": F(z) (alpha = beta = 0).  With
        n_gauss_z = 1 (z = 0) "linear" is "constant" (and "enhanced" keeps beta).
    """

    points: Any
    cells: Any
    H: float
    mu: float
    law: str = "logJ"
    lam: float = 0.0
    kappa: float = 0.0
    eps: float = 0.0
    voltage: float = 0.0
    phi: Any | None = None
    heaviside_width: float = 1.0
    heaviside_floor: float = 0.0
    indicator_override: float | None = None
    n_gauss: int = 4
    n_gauss_z: int = 2
    point_forces: Sequence = ()
    edge_tractions: Sequence = ()
    dirichlet: Sequence = ()
    thickness_strain: str = "enhanced"
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=float)
        self.cells = np.asarray(self.cells, dtype=np.int64)
        if self.points.ndim != 2 or self.points.shape[1] != 2:
            raise ValueError("points must have shape (N, 2)")
        if self.cells.ndim != 2 or self.cells.shape[1] != 4:
            raise ValueError("cells must have shape (M, 4)")
        if self.law not in ("logJ", "penalty"):
            raise ValueError(f"unknown law {self.law!r}")
        if self.thickness_strain not in ("enhanced", "linear", "constant"):
            raise ValueError(f"unknown thickness strain {self.thickness_strain!r}")

    @property
    def enhanced(self) -> bool:
        """True if thickness parameters are condensed: 'enhanced', or 'linear' with more
        than one point through the thickness."""
        return self.thickness_strain == "enhanced" or (self.thickness_strain == "linear"
                                                       and int(self.n_gauss_z) > 1)

    @property
    def mean_enhanced(self) -> bool:
        """True if the constant-in-z thickness parameter beta is condensed too."""
        return self.thickness_strain == "enhanced"

    @property
    def num_nodes(self) -> int:
        return self.points.shape[0]

    @property
    def num_dofs(self) -> int:
        return 12 * self.points.shape[0]


def dof_index(node: int, fld: int, comp: int) -> int:
    """Global DOF index of coordinate ``comp`` of field ``fld`` at ``node``."""
    return 12 * int(node) + 3 * int(fld) + int(comp)


def reference_state(points) -> np.ndarray:
    """Undeformed state: r = (x, y, 0), r_x = e1, r_y = e2, r_z = e3; shape (N, 4, 3)."""
    points = np.asarray(points, dtype=float)
    q0 = np.zeros((points.shape[0], 4, 3))
    q0[:, 0, :2] = points
    q0[:, 1, 0] = 1.0
    q0[:, 2, 1] = 1.0
    q0[:, 3, 2] = 1.0
    return q0


# ---------------------------------------------------------------------------
# Element and assembly
# ---------------------------------------------------------------------------
def _geometry(problem: ReferenceProblem):
    """Per-cell quadrature data, cached on the problem (keyed on mesh/quadrature)."""
    key = (problem.points.tobytes(), problem.cells.tobytes(), float(problem.H),
           int(problem.n_gauss), int(problem.n_gauss_z))
    cache = problem._cache
    if cache.get("geom_key") == key:
        return cache["geom"]
    g1, w1 = _gauss_01(problem.n_gauss)
    xi, eta = [a.ravel() for a in np.meshgrid(g1, g1, indexing="ij")]
    w2 = np.outer(w1, w1).ravel()
    zq, wzq = np.polynomial.legendre.leggauss(int(problem.n_gauss_z))
    z = 0.5 * problem.H * zq
    wz = 0.5 * problem.H * wzq
    M = problem.cells.shape[0]
    G, Z = xi.size, z.size
    Ball = np.empty((M, G * Z, 16, 3))
    Wall = np.empty((M, G * Z))
    N4all = np.empty((M, G, 4))
    for c in range(M):
        xe = problem.points[problem.cells[c]]
        B, _, detJ, N4 = element_kinematics(xe, xi, eta, z)
        if np.any(detJ <= 0):
            raise ValueError(f"cell {c} has non-positive Jacobian (not CCW or degenerate)")
        Ball[c] = B.reshape(G * Z, 16, 3)
        Wall[c] = (w2 * detJ)[:, None].repeat(Z, 1).ravel() * np.tile(wz, G)
        N4all[c] = N4
    dofs = (12 * problem.cells[:, :, None] + np.arange(12)[None, None, :]).reshape(M, 48)
    geom = dict(B=Ball, W=Wall, N4=N4all, dofs=dofs, G=G, Z=Z, z=z)
    cache["geom_key"] = key
    cache["geom"] = geom
    return geom


def _indicator(problem: ReferenceProblem, geom) -> np.ndarray:
    """Electrode indicator h_e at all material points, (M, G*Z)."""
    M = problem.cells.shape[0]
    GZ = geom["G"] * geom["Z"]
    if problem.indicator_override is not None:
        return np.full((M, GZ), float(problem.indicator_override))
    if problem.phi is None:
        return np.ones((M, GZ))
    phi = np.asarray(problem.phi, dtype=float)
    phig = np.einsum("cga,ca->cg", geom["N4"], phi[problem.cells])
    h = smoothed_heaviside(phig, problem.heaviside_width, problem.heaviside_floor)
    return np.repeat(h, geom["Z"], axis=1)


def _cell_response(problem, geom, h, cells_idx, qe, load_factor, order=2):
    """Energies (m,), forces (m, 48) and stiffnesses (m, 48, 48) of selected cells."""
    B = geom["B"][cells_idx]                      # (m, Q, 16, 3)
    W = geom["W"][cells_idx]                      # (m, Q)
    E16 = qe.reshape(-1, 16, 3)                   # (m, 16, 3): e_{A i}
    F = np.einsum("cAi,cqAJ->cqiJ", E16, B)
    efield = np.array([0.0, 0.0, load_factor * problem.voltage / problem.H])
    if problem.enhanced:
        return _enhanced_cell_response(problem, geom, h[cells_idx], B, W, F, efield, order)
    out = material_response(F, law=problem.law, mu=problem.mu, lam=problem.lam,
                            kappa=problem.kappa, eps=problem.eps, efield=efield,
                            indicator=h[cells_idx], order=order)
    psi, P = out[0], out[1]
    energy = np.einsum("cq,cq->c", W, psi)
    force = np.einsum("cq,cqiJ,cqAJ->cAi", W, P, B).reshape(-1, 48)
    if order < 2:
        return energy, force, None
    A = out[2]
    WB = W[:, :, None, None] * B
    tmp = np.einsum("cqAJ,cqiJkL->cqAikL", WB, A, optimize=True)
    K = np.einsum("cqAikL,cqBL->cAiBk", tmp, B, optimize=True).reshape(-1, 48, 48)
    return energy, force, K


def _thickness_condensation(problem, geom, h, W, F, efield):
    """Condense the thickness parameters p at the (m, G) in-plane points of the cells (F
    the (m, G*Z, 3, 3) gradients at p = 0): returns p (m, G, n), t (m, G*Z), psi, P, A (at
    the enhanced F) and E_pp (m, G, n, n)."""
    m, G, Z = F.shape[0], geom["G"], geom["Z"]

    def response(Fe):
        return material_response(Fe, law=problem.law, mu=problem.mu, lam=problem.lam,
                                 kappa=problem.kappa, eps=problem.eps, efield=efield,
                                 indicator=h.reshape(m, G, Z), order=2)

    p, t, psi, P, A, Epp = condense_thickness_parameter(
        F.reshape(m, G, Z, 3, 3), geom["z"], W.reshape(m, G, Z), response,
        mean=problem.mean_enhanced, stab=problem.mu, linear=int(problem.n_gauss_z) > 1)
    Q = G * Z
    return (p, t.reshape(m, Q), psi.reshape(m, Q), P.reshape(m, Q, 3, 3),
            A.reshape(m, Q, 3, 3, 3, 3), Epp)


def _enhanced_cell_response(problem, geom, h, B, W, F, efield, order):
    """:func:`_cell_response` of the condensed enhanced energy.  With Bt = B with its
    director column scaled by t (F(z; p)_{iJ} = sum_A e_{Ai} Bt_{AJ}), D_A = B_{A2} and
    c_alpha = z, c_beta = 1:
        energy     = sum W (psi + mu beta^2 / 2)         (beta: 'enhanced' only)
        force_{Ai} = sum W P_{iJ} Bt_{AJ}                (E_p = 0 at the root)
        K_qq       = sum W Bt_{AJ} A_{iJkL} Bt_{BL}
        K_qj[Ai]   = sum_z W c_j (d_k A_{k2iJ} Bt_{AJ} + P_{i2} D_A)
        K          = K_qq - sum_g K_qp E_pp^-1 K_pq."""
    m, G, Z = F.shape[0], geom["G"], geom["Z"]
    p, t, psi, P, A, Epp = _thickness_condensation(problem, geom, h, W, F, efield)
    Bt = B.copy()
    Bt[..., 2] *= t[..., None]
    energy = np.einsum("cq,cq->c", W, psi)
    if problem.mean_enhanced:
        energy += problem.mu / 2 * np.einsum("cgz,cg->c", W.reshape(m, G, Z), p[..., -1] ** 2)
    force = np.einsum("cq,cqiJ,cqAJ->cAi", W, P, Bt).reshape(-1, 48)
    if order < 2:
        return energy, force, None
    WB = W[:, :, None, None] * Bt
    tmp = np.einsum("cqAJ,cqiJkL->cqAikL", WB, A, optimize=True)
    K = np.einsum("cqAikL,cqBL->cAiBk", tmp, Bt, optimize=True).reshape(-1, 48, 48)
    d = F[..., :, 2]
    dA = np.einsum("cqk,cqkiJ->cqiJ", d, A[:, :, :, 2, :, :])
    kq = (np.einsum("cqiJ,cqAJ->cqAi", dA, Bt)
          + np.einsum("cqi,cqA->cqAi", P[..., :, 2], B[..., 2])) * W[..., None, None]
    kq = kq.reshape(m, G, Z, 48)
    z = geom["z"]
    c = np.stack(([z] if Z > 1 else []) + ([np.ones_like(z)] if problem.mean_enhanced else []))
    kqp = np.einsum("cgza,jz->cgja", kq, c)                 # (m, G, n, 48)
    K -= np.einsum("cgja,cgjl,cglb->cab", kqp, np.linalg.inv(Epp), kqp)
    return energy, force, K


def element_energy_force_stiffness(problem: ReferenceProblem, cell_index: int, q_e,
                                   load_factor: float = 1.0):
    """Internal (elastic + electric) energy, force (48,) and stiffness (48, 48) of one cell.

    ``q_e`` holds the 48 coordinates of the cell's 4 vertices in cell order,
    index 12*vertex + 3*field + comp.  force = dPi_e/dq_e, stiffness = d^2Pi_e/dq_e^2.
    """
    geom = _geometry(problem)
    h = _indicator(problem, geom)
    qe = np.asarray(q_e, dtype=float).reshape(1, 48)
    e, f, K = _cell_response(problem, geom, h, np.array([cell_index]), qe, load_factor)
    return float(e[0]), f[0], K[0]


def external_force(problem: ReferenceProblem, load_factor: float = 1.0) -> np.ndarray:
    """Consistent dead external load vector (12N,) of point forces and edge tractions."""
    f = np.zeros(problem.num_dofs)
    for node, vec in problem.point_forces:
        f[12 * int(node): 12 * int(node) + 3] += np.asarray(vec, dtype=float)
    if len(problem.edge_tractions):
        g1, w1 = _gauss_01(problem.n_gauss)
        for (n1, n2), tvec in problem.edge_tractions:
            tvec = np.asarray(tvec, dtype=float)
            hit = None
            for c, cell in enumerate(problem.cells):
                for k in range(4):
                    a, b = cell[k], cell[(k + 1) % 4]
                    if {int(a), int(b)} == {int(n1), int(n2)}:
                        hit = (c, k)
                        break
                if hit:
                    break
            if hit is None:
                raise ValueError(f"edge ({n1}, {n2}) is not an edge of any cell")
            c, k = hit
            p0, p1 = _CORNERS[k], _CORNERS[(k + 1) % 4]
            xi = p0[0] + g1 * (p1[0] - p0[0])
            eta = p0[1] + g1 * (p1[1] - p0[1])
            xe = problem.points[problem.cells[c]]
            _, S0, _, _ = element_kinematics(xe, xi, eta, [0.0])
            length = np.linalg.norm(xe[(k + 1) % 4] - xe[k])   # straight edge: |dx/ds| const
            wts = w1 * length
            fe = np.einsum("g,gA,i->Ai", wts, S0, tvec).reshape(48)
            dofs = (12 * problem.cells[c][:, None] + np.arange(12)[None, :]).ravel()
            np.add.at(f, dofs, fe)
    return load_factor * f


def _assemble(problem, q, load_factor=1.0, order=2):
    problem._cache["load_factor"] = float(load_factor)
    geom = _geometry(problem)
    h = _indicator(problem, geom)
    q = np.asarray(q, dtype=float).reshape(-1)
    dofs = geom["dofs"]
    M = dofs.shape[0]
    energies, forces, Ks = _cell_response(problem, geom, h, np.arange(M), q[dofs],
                                          load_factor, order=order)
    n = problem.num_dofs
    R = np.zeros(n)
    np.add.at(R, dofs.ravel(), forces.ravel())
    fext = external_force(problem, load_factor)
    q_ref = reference_state(problem.points).reshape(-1)
    pi_int = float(np.sum(energies))
    energy = pi_int - float(fext @ (q - q_ref))
    R -= fext
    if order < 2:
        return energy, R, None, pi_int
    rows = np.repeat(dofs[:, :, None], 48, axis=2).ravel()
    cols = np.repeat(dofs[:, None, :], 48, axis=1).ravel()
    K = sp.coo_matrix((Ks.ravel(), (rows, cols)), shape=(n, n)).tocsr()
    return energy, R, K, pi_int


def assemble(problem: ReferenceProblem, q, load_factor: float = 1.0):
    """Total potential, residual dPi/dq - f_ext (12N,) and tangent (CSR, 12N x 12N).

    ``q`` may be (N, 4, 3) or flat (12N,).  Voltage and external loads are
    scaled by ``load_factor`` (1 = full values).  Dirichlet conditions are not
    applied here.
    """
    energy, R, K, _ = _assemble(problem, q, load_factor)
    return energy, R, K


def finite_assembly(problem: ReferenceProblem, q, load_factor: float = 1.0,
                    errors=(np.linalg.LinAlgError, FloatingPointError, ValueError)):
    """:func:`assemble` at q, or None if it raises one of ``errors`` or its energy,
    residual or tangent is not finite (e.g. det F <= 0 at a material point)."""
    try:
        energy, R, K, _ = _assemble(problem, q, load_factor)
    except errors:
        return None
    if not (np.isfinite(energy) and np.all(np.isfinite(R)) and np.all(np.isfinite(K.data))):
        return None
    return energy, R, K


def min_det_F(problem: ReferenceProblem, q, load_factor: float | None = None) -> float:
    """Smallest J = det F of the state q over all material points of the assembly rule
    (n_gauss x n_gauss in-plane points times n_gauss_z points in z, every cell); a
    non-finite value counts as -inf.  The enhanced plate: J = t det F(z; 0) with the
    condensed alpha of q at ``load_factor`` (None: that of the last assembly, else 1)."""
    geom = _geometry(problem)
    q = np.asarray(q, dtype=float).reshape(-1)
    qe = q[geom["dofs"]].reshape(-1, 16, 3)
    F = np.einsum("cAi,cqAJ->cqiJ", qe, geom["B"])
    J = np.linalg.det(F)
    if problem.enhanced and np.all(np.isfinite(J)) and np.all(J > 0):
        s = problem._cache.get("load_factor", 1.0) if load_factor is None else load_factor
        efield = np.array([0.0, 0.0, s * problem.voltage / problem.H])
        h = _indicator(problem, geom)
        t = _thickness_condensation(problem, geom, h, geom["W"], F, efield)[1]
        J = t * J
    return float(J.min()) if np.all(np.isfinite(J)) else -np.inf


def negative_eigenvalues(A) -> int:
    """Number of negative eigenvalues of the symmetric sparse matrix A (Sylvester's law).

    An LDL^T-type factorization P A P^T = L U (SuperLU in symmetric mode: minimum-degree
    ordering of A + A^T, diagonal pivots only, so U = D L^T) gives the inertia as the
    signs of diag(U).  It is used only if its row and column orderings agree and a solve
    with it is accurate; otherwise the dense Bunch-Kaufman LDL^T (scipy.linalg.ldl),
    with the eigenvalues of its 1x1 and 2x2 blocks.
    """
    A = sp.csc_matrix(A)
    n = A.shape[0]
    if n == 0:
        return 0
    try:
        lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
        d = lu.U.diagonal()
        if np.array_equal(lu.perm_r, lu.perm_c) and np.all(np.isfinite(d)) and np.all(d != 0):
            b = np.cos(np.arange(n) + 1.0)
            x = lu.solve(b)
            if np.all(np.isfinite(x)) and np.linalg.norm(A @ x - b) <= 1e-8 * np.linalg.norm(b):
                return int(np.count_nonzero(d < 0))
    except RuntimeError:
        pass
    import scipy.linalg as sla

    _, D, _ = sla.ldl(A.toarray())
    return int(np.count_nonzero(np.linalg.eigvalsh(D) < 0))
