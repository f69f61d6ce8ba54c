"""Plate kinematics: the ANCF plate and the Lagrange director plate, written in UFL.

Both variants describe the position of a material point of a plate of reference
thickness :math:`H` as

.. math::  r(x, y, z) = r_0(x, y) + z\\, d(x, y), \\qquad z \\in [-H/2, H/2],

so the deformation gradient is :math:`F = [\\partial_x r_0 + z \\partial_x d,\\;
\\partial_y r_0 + z \\partial_y d,\\; d]` (columns).  They differ in how
:math:`r_0` and :math:`d` are interpolated.

``ancf``
    The fully parameterized 4-node ANCF plate (Mikkola & Shabana 2003): each vertex
    carries :math:`q_k = [r, r_x, r_y, r_z]` (12 numbers, 48 per element).  In a
    cell, :math:`r_0` is the 12-term ACM interpolant of the corner values and
    parametric derivatives, and :math:`d = r_z` is bilinear.  On a rectangle this
    *is* the Mikkola-Shabana element.  DOLFINx has no Hermite map, so the element
    lives in a *broken* (cell-local) space :math:`W_b` and the global coordinates
    :math:`q` (a continuous vertex space :math:`Q`, block size 12) are mapped to it by
    a sparse matrix :math:`T` (``w_b = T q``) with, at corner :math:`k` of each cell,

    .. math::  \\partial r/\\partial \\xi = r_x J_{00} + r_y J_{10},\\quad
               \\partial r/\\partial \\eta = r_x J_{01} + r_y J_{11},

    :math:`J = \\partial x/\\partial \\xi` of the bilinear cell map at the corner.
    The residual and tangent are :math:`R = T^T R_b`, :math:`K = T^T K_b T` with
    :math:`R_b, K_b` from ``ufl.derivative``.  Because the ACM space contains the
    bilinear geometry map, any affine deformation is reproduced exactly on any
    quadrilateral mesh (the patch test), which a continuous custom element is not
    (``shared/research/ancf_probe.md``).  Parallel: rows of :math:`T` belong to cells
    and columns to vertices, so PETSc's parallel layouts hold it as is.

``lagrange``
    Absolute nodal coordinates in Lagrange spaces: :math:`r_0` in vector Q\\ :sub:`p`
    (P\\ :sub:`p` on triangles) and :math:`d` in vector Q\\ :sub:`p-1`; here
    :math:`T = I` and the form space is the state space.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import basix
import basix.ufl
import numpy as np
import ufl

from dea_fenicsx.base.mesh import POINT_RTOL
from dea_fenicsx.base.plan import OUT_OF_PLANE

# Field offsets of the ANCF vertex block q_k = [r, r_x, r_y, r_z] (3 components each).
FIELDS = {"r": 0, "r_x": 1, "r_y": 2, "r_z": 3}
KEEP_BLOCK_ANALYSIS = True
"""Keep the out-of-plane block's MUMPS instance (its analysis) from one inertia count to the
next (:meth:`PlateSpace.frozen_negative_eigenvalues`); False: a fresh one each time."""

# Vertices of the DOLFINx reference quadrilateral, in its (tensor-product) order.
_REF_VERTICES = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])


def acm_element() -> basix.finite_element.FiniteElement:
    """The broken 12-DOF ACM (incomplete bicubic Hermite) element on the unit square.

    Span :math:`\\{1, \\xi, \\eta, \\xi^2, \\xi\\eta, \\eta^2, \\xi^3, \\xi^2\\eta,
    \\xi\\eta^2, \\eta^3, \\xi^3\\eta, \\xi\\eta^3\\}`; DOF :math:`3k + j` at reference vertex
    :math:`k` is the value (j = 0), :math:`\\partial_\\xi` (j = 1) or :math:`\\partial_\\eta`
    (j = 2).  All DOFs are attached to the cell interior, so the space is discontinuous
    and no DOF is shared between cells (its continuity comes from :math:`T`).
    """
    cell = basix.CellType.quadrilateral
    pts, wts = basix.make_quadrature(cell, 8)
    legendre = basix.tabulate_polynomials(basix.PolynomialType.legendre, cell, 3, pts)
    xi, eta = pts[:, 0], pts[:, 1]
    monomials = [xi**0, xi, eta, xi**2, xi * eta, eta**2,
                 xi**3, xi**2 * eta, xi * eta**2, eta**3, xi**3 * eta, xi * eta**3]
    wcoeffs = np.array([[np.sum(m * p * wts) for p in legendre] for m in monomials])
    no_points = [np.zeros((0, 2)) for _ in range(4)]
    no_matrix = [np.zeros((0, 1, 0, 3)) for _ in range(4)]
    interior = np.zeros((12, 1, 4, 3))
    for k in range(4):
        for j in range(3):
            interior[3 * k + j, 0, k, j] = 1.0
    return basix.create_custom_element(
        cell, [], wcoeffs, [no_points, no_points, [_REF_VERTICES]],
        [no_matrix, no_matrix, [interior]], 1, basix.MapType.identity,
        basix.SobolevSpace.L2, True, 3, 3, basix.PolysetType.standard)


def deformation_gradient(r0, d, z):
    """The deformation gradient through the thickness,
    :math:`F(z) = [\\partial_x r_0 + z\\,\\partial_x d,\\
    \\partial_y r_0 + z\\,\\partial_y d,\\ d]`."""
    g0, g1 = ufl.grad(r0), ufl.grad(d)
    return ufl.as_matrix([[g0[i, 0] + z * g1[i, 0], g0[i, 1] + z * g1[i, 1], d[i]]
                          for i in range(3)])


THICKNESS_STRAINS = ("enhanced", "linear", "constant")
"""Through-thickness models of the plate's transverse normal strain (``plate.thickness_strain``):
'linear' = the enhanced gradient of :func:`enhanced_deformation_gradient`, the thickness
parameter condensed pointwise (``material.condensed_thickness_parameter``); 'constant' =
:func:`deformation_gradient` (Poisson thickness locking in bending; docs/model.md)."""


def enhanced_deformation_gradient(r0, d, z, alpha):
    """The deformation gradient with a linear thickness stretch (the enhanced assumed
    transverse normal strain of the 7-parameter shell, Buechter, Ramm & Roehl 1994),

    .. math::  F(z; \\alpha) = [\\partial_x r_0 + z\\,\\partial_x d,\\
               \\partial_y r_0 + z\\,\\partial_y d,\\ (1 + z\\alpha)\\, d],

    i.e. :func:`deformation_gradient` times :math:`\\operatorname{diag}(1, 1, 1 + z\\alpha)`:
    :math:`\\alpha` [1/m] is an enhanced strain parameter, not a displacement (the
    position stays :math:`r_0 + z d`).  :math:`\\alpha = 0` gives the constant-thickness-strain
    gradient."""
    g0, g1 = ufl.grad(r0), ufl.grad(d)
    t = 1 + z * alpha
    return ufl.as_matrix([[g0[i, 0] + z * g1[i, 0], g0[i, 1] + z * g1[i, 1], t * d[i]]
                          for i in range(3)])


def thickness_invariants(r0, d, z):
    """The scalars of :math:`F(z; \\alpha)` (:func:`enhanced_deformation_gradient`) that do
    not depend on :math:`\\alpha`, with
    :math:`g_\\beta = \\partial_\\beta r_0 + z\\,\\partial_\\beta d`:

    * ``a`` :math:`= |g_1|^2 + |g_2|^2`, ``dd`` :math:`= |d|^2`, so :math:`I_1 =
      \\operatorname{tr}C = a + t^2\\, dd` with :math:`t = 1 + z\\alpha`;
    * ``J0`` :math:`= (g_1 \\times g_2)\\cdot d`, so :math:`J = \\det F = t\\, J_0`;
    * ``area2`` :math:`= |g_1 \\times g_2|^2` (the electrostatic term's :math:`|F e_1 \\times
      F e_2|^2`, independent of :math:`t`).

    The energy is a scalar function of :math:`t` through these, which keeps the unrolled
    Newton iterations of the condensation small."""
    G0, G1 = ufl.grad(r0), ufl.grad(d)
    g1 = ufl.as_vector([G0[i, 0] + z * G1[i, 0] for i in range(3)])
    g2 = ufl.as_vector([G0[i, 1] + z * G1[i, 1] for i in range(3)])
    c = ufl.cross(g1, g2)
    return ufl.dot(g1, g1) + ufl.dot(g2, g2), ufl.dot(d, d), ufl.dot(c, d), ufl.dot(c, c)


def membrane_frame(r0):
    """Tangent vectors, unit normal and area stretch of the current mid-surface:
    :math:`a_\\alpha = \\partial_\\alpha r_0`, :math:`j = |a_1 \\times a_2|`,
    :math:`n = a_1 \\times a_2 / j` (the reference is the flat z = 0 plane, so :math:`j` is
    the area stretch)."""
    g = ufl.grad(r0)
    a1 = ufl.as_vector([g[i, 0] for i in range(3)])
    a2 = ufl.as_vector([g[i, 1] for i in range(3)])
    c = ufl.cross(a1, a2)
    j = ufl.sqrt(ufl.dot(c, c))
    return a1, a2, c / j, j


def thickness_rule(H: float, n: int) -> list[tuple[float, float]]:
    """Gauss-Legendre points and weights :math:`(z_g, w_g)` on :math:`[-H/2, H/2]`.

    Two points integrate the energy of a homogeneous state exactly (F is linear in z
    and constant for membrane states); bending needs at least two.
    """
    x, w = np.polynomial.legendre.leggauss(n)
    return [(float(0.5 * H * xg), float(0.5 * H * wg)) for xg, wg in zip(x, w, strict=True)]


@dataclass
class PlateSpace:
    """Function spaces and the map between global coordinates and form coefficients.

    Attributes:
        variant: "ancf" or "lagrange".
        mesh: the DOLFINx mesh of the reference mid-plane (gdim 2).
        W: the space the UFL forms are written on (mixed :math:`r_0 \\times d`).
        Q: the space of the unknowns (``Q is W`` for the Lagrange variant).
        w: the form coefficient on W; :math:`r_0, d` = ``ufl.split(w)``.
        q: the unknowns on Q.
        T: PETSc matrix with ``w = T q`` (None for Lagrange, i.e. identity).
    """

    variant: str
    mesh: object
    W: object
    Q: object
    w: object
    q: object
    T: object
    frozen: np.ndarray | None = None  # out-of-plane DOFs held at 0 (:meth:`set_subspace`)
    _T_assembly: object = None  # T without the frozen columns (ANCF on the subspace)
    _frozen_free: np.ndarray | None = None  # frozen DOFs that no Dirichlet condition holds
    _frozen_block: dict | None = None  # work objects of frozen_negative_eigenvalues
    _products: dict = field(default_factory=dict)  # restrict_matrix: result -> T_r^T K_b T_r

    @property
    def fields(self):
        """UFL expressions :math:`(r_0, d)` of the form coefficient (``d`` is None for the
        membrane, which has no director)."""
        if self.variant == "membrane":
            return self.w, None
        return ufl.split(self.w)

    @property
    def subspace(self) -> str:
        """'in_plane' once :meth:`set_subspace` has frozen the out-of-plane DOFs, else 'full'."""
        return "full" if self.frozen is None else "in_plane"

    def out_of_plane_dofs(self) -> np.ndarray:
        """Local indices in Q (owned and ghost) of the coordinates that vanish on a planar
        state (``base.plan.OUT_OF_PLANE``): ANCF r.z, r_x.z, r_y.z, r_z.x, r_z.y (5 of
        12 per vertex); Lagrange r0.z, d.x, d.y; membrane r0.z."""
        tdim = self.mesh.topology.dim
        dim = 0 if self.variant == "ancf" else tdim
        im = self.mesh.topology.index_map(dim)
        ents = np.arange(im.size_local + im.num_ghosts, dtype=np.int32)
        return np.unique(np.concatenate([self.dofs(f, c, dim, ents)
                                         for f, c in OUT_OF_PLANE[self.variant]]))

    def _owned_global(self, local: np.ndarray) -> np.ndarray:
        """Global (unrolled) indices of the owned entries of local Q indices."""
        im, bs = self.Q.dofmap.index_map, self.Q.dofmap.index_map_bs
        local = np.asarray(local, dtype=np.int64)
        local = local[local < im.size_local * bs]
        return (im.local_range[0] * bs + local).astype(np.int32)

    def _selection(self, local_owned: np.ndarray):
        """The Q x Q PETSc matrix with a 1 on the diagonal at the given local indices and no
        entry elsewhere (not even a structural zero)."""
        from petsc4py import PETSc

        im, bs = self.Q.dofmap.index_map, self.Q.dofmap.index_map_bs
        n = im.size_local * bs
        P = PETSc.Mat().createAIJ(((n, None), (n, None)), nnz=(1, 0), comm=self.mesh.comm)
        for g in self._owned_global(local_owned):
            P.setValue(int(g), int(g), 1.0)
        P.assemble()
        return P

    def set_subspace(self, frozen: np.ndarray | None, fixed: np.ndarray = ()) -> None:
        """Hold the local Q DOFs ``frozen`` (owned and ghost; :meth:`out_of_plane_dofs`) at their
        value 0 (``fixed``: the scene's Dirichlet DOFs, which the out-of-plane block of
        :meth:`frozen_negative_eigenvalues` leaves out): the solvers
        (``solve.newton.NewtonSolver``) add them to their Dirichlet DOFs, and for ANCF the tangent
        :math:`K = T_r^T K_b T_r` is assembled with :math:`T_r = T P`, :math:`P` the selection of
        the other DOFs, so the frozen rows and columns of :math:`K` hold no entry at all (its
        pattern, and MUMPS' fill, are those of the in-plane block; the Dirichlet rows add a
        diagonal).  On the subspace :math:`T_r q = T q`, so :meth:`prolong` and the residual are
        unchanged.  The Lagrange variant (T = I) only holds them (the pattern stays full).
        ``None``: back to the full plate."""
        if frozen is None:
            self.frozen, self._T_assembly, self._frozen_block = None, None, None
            return
        self.frozen = np.unique(np.asarray(frozen, dtype=np.int32))
        self._frozen_free = np.setdiff1d(self.frozen, np.asarray(fixed, dtype=np.int32))
        self._frozen_block = None
        if self.T is not None:
            im, bs = self.Q.dofmap.index_map, self.Q.dofmap.index_map_bs
            keep = np.setdiff1d(np.arange(im.size_local * bs), self.frozen)
            P = self._selection(keep)
            self._T_assembly = self.T.matMult(P)
            P.destroy()

    def frozen_negative_eigenvalues(self, K_form) -> int:
        """Negative eigenvalues of the out-of-plane block :math:`K_{oo}` of the full tangent
        (its frozen rows and columns less the scene's Dirichlet DOFs given to
        :meth:`set_subspace`), from the form tangent ``K_form``
        (:math:`K_{oo} = P_o T^T K_b T P_o`).

        At a planar state the full tangent is block diagonal between the in-plane and the
        out-of-plane DOFs (the coupling terms are odd in z), so by Sylvester the full
        plate's inertia is that of the in-plane block plus this one: the wrinkling and
        buckling modes still count.  MUMPS :math:`LDL^T`, INFOG(12), with null-pivot
        detection (ICNTL(24) = 1: the zero block of a stress-free membrane has no negative
        eigenvalue, and round-off must not invent one).  With :data:`KEEP_BLOCK_ANALYSIS`
        the MUMPS instance is kept, so the next count is a numeric factorization alone
        (the block's pattern never changes; the planar DEA at 80x80, twelve counts: 2.15 s
        on 1 rank and 1.15 s on 2, against 2.51 and 1.60 s with a fresh analysis each
        time); else it is freed after each call.
        """
        from petsc4py import PETSc

        if self.frozen is None:
            return 0
        blk = self._frozen_block
        if blk is None:
            free = self._frozen_free
            rows = self._owned_global(free)
            if self.mesh.comm.allreduce(len(rows)) == 0:
                self._frozen_block = {"empty": True}
                return 0
            blk = {"empty": False, "is": PETSc.IS().createGeneral(rows, comm=self.mesh.comm),
                   "K": None, "sub": None}
            if self.T is not None:
                P = self._selection(free)
                blk["T"] = self.T.matMult(P)
                P.destroy()
            ksp = PETSc.KSP().create(self.mesh.comm)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("cholesky")
            pc.setFactorSolverType("mumps")
            blk["ksp"] = ksp
            self._frozen_block = blk
        if blk["empty"]:
            return 0
        if self.T is not None:
            blk["K"] = K_form.PtAP(blk["T"]) if blk["K"] is None else \
                K_form.PtAP(blk["T"], result=blk["K"])
            K = blk["K"]
        else:
            K = K_form
        blk["sub"] = K.createSubMatrix(blk["is"], blk["is"], submat=blk["sub"])
        ksp = blk["ksp"]
        ksp.setOperators(blk["sub"])
        if not blk.get("icntl"):  # null pivots (a stress-free membrane's zero block) are
            pc = ksp.getPC()       # detected as such, not counted as negative ones
            pc.setFactorSetUpSolverType()
            pc.getFactorMatrix().setMumpsIcntl(24, 1)
            blk["icntl"] = True
        ksp.setUp()
        n = int(ksp.getPC().getFactorMatrix().getMumpsInfog(12))
        if not KEEP_BLOCK_ANALYSIS:
            # free the factorization now: a MUMPS factorization kept until the space is
            # collected corrupted the heap of the next one ('munmap_chunk(): invalid pointer')
            ksp.reset()
            blk["icntl"] = False
        return n

    def prolong(self) -> None:
        """Update the form coefficient from the unknowns: :math:`w = T q`."""
        if self.T is None:
            return
        self.q.x.scatter_forward()
        self.T.mult(self.q.x.petsc_vec, self.w.x.petsc_vec)
        self.w.x.scatter_forward()

    def restrict_vector(self, b_form, b_state) -> None:
        """:math:`b = T^T b_b` (or a copy for the Lagrange variant)."""
        if self.T is None:
            b_form.copy(b_state)
        else:
            self.T.multTranspose(b_form, b_state)

    def restrict_matrix(self, K_form, K_state=None):
        """:math:`K = T^T K_b T` (reusing ``K_state``'s structure when given)."""
        if self.T is None:
            return K_form
        if self._T_assembly is not None:
            return self._restrict_subspace(K_form, K_state)
        if K_state is None:
            return K_form.PtAP(self.T)
        K_form.PtAP(self.T, result=K_state)
        return K_state

    def _restrict_subspace(self, K_form, K_state):
        """:math:`K = T_r^T K_b T_r` on the subspace, with a structural (zero) diagonal at the
        frozen DOFs, so that their Dirichlet rows need no new entry (inserting ~5 entries
        per vertex into an assembled AIJ matrix reallocates it again and again: 9 s on
        40 x 40 cells).  The product :math:`T_r^T K_b T_r` itself is kept per result
        matrix (PETSc reuses its symbolic part) and added to it."""
        from petsc4py import PETSc

        subset = PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN
        if K_state is None:
            K_pt = K_form.PtAP(self._T_assembly)
            D = self._selection(self.frozen)
            K = K_pt.duplicate(copy=True)
            K.axpy(1.0, D, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
            K.axpy(-1.0, D, structure=subset)
            D.destroy()
            self._products[K.handle] = K_pt
            return K
        K_pt = self._products[K_state.handle]
        K_form.PtAP(self._T_assembly, result=K_pt)
        K_state.zeroEntries()
        K_state.axpy(1.0, K_pt, structure=subset)
        return K_state

    def set_affine(self, A: np.ndarray, c=(0.0, 0.0, 0.0)) -> None:
        """Set the unknowns to the affine map :math:`r = A\\,(x, y, z) + c`.

        For ANCF: :math:`r = A(x, y, 0) + c`, :math:`r_x = A e_1`, :math:`r_y = A e_2`,
        :math:`r_z = A e_3`; for Lagrange :math:`r_0 = A(x,y,0)+c`, :math:`d = A e_3`.
        ``A = I`` gives the reference configuration.
        """
        A = np.asarray(A, dtype=float)
        c = np.asarray(c, dtype=float)
        if self.variant == "ancf":
            x = self.Q.tabulate_dof_coordinates()
            n = self.Q.dofmap.index_map.size_local + self.Q.dofmap.index_map.num_ghosts
            blocks = self.q.x.array.reshape(n, 12)
            X = np.column_stack([x[:, 0], x[:, 1], np.zeros(len(x))])
            blocks[:, 0:3] = X @ A.T + c
            blocks[:, 3:6] = A[:, 0]
            blocks[:, 6:9] = A[:, 1]
            blocks[:, 9:12] = A[:, 2]
        elif self.variant == "membrane":
            self.q.interpolate(lambda x: A[:, :2] @ x[:2] + c[:, None])
        else:
            self.q.sub(0).interpolate(
                lambda x: A[:, :2] @ x[:2] + c[:, None])
            self.q.sub(1).interpolate(
                lambda x: np.tile(A[:, 2:3], (1, x.shape[1])))
        self.q.x.scatter_forward()
        self.prolong()

    def evaluate(self, points: np.ndarray) -> np.ndarray:
        """Mid-plane position :math:`r_0` at reference points ``(n, 2)``; returns ``(n, 3)``.

        Collective.  Each point is evaluated in one owned cell containing it (the exact
        element interpolant; for ANCF by tabulating the ACM basis at the pulled-back
        point) and the result is shared with all processes.  A point outside every cell but
        within ``geometry.POINT_RTOL`` of the mesh size from it (the tolerance of the scene
        validation) is snapped to the nearest point of the nearest cell; points farther
        out raise ValueError.
        """
        import dolfinx.geometry as dg
        from mpi4py import MPI


        msh = self.mesh
        tdim = msh.topology.dim
        pts = np.zeros((len(points), 3))
        pts[:, :2] = np.asarray(points, dtype=float)[:, :2]
        tree = dg.bb_tree(msh, tdim)
        coll = dg.compute_colliding_cells(msh, dg.compute_collisions_points(tree, pts), pts)
        n_owned = msh.topology.index_map(tdim).size_local
        values = np.zeros((len(pts), 3))
        found = np.zeros(len(pts))
        r0 = {"lagrange": lambda: self.w.sub(0).collapse(), "membrane": lambda: self.w,
              "ancf": lambda: None}[self.variant]()

        def value(x, c):
            if self.variant != "ancf":
                return r0.eval(x, np.array([c], dtype=np.int32))
            X = msh.geometry.cmaps[0].pull_back(x[None, :2],
                                                msh.geometry.x[msh.geometry.dofmaps[0][c], :2])
            phi = self._acm.tabulate(0, X)[0, 0, :, 0]
            w = self.w.x.array
            return [phi @ w[self._acm_dofs[j].cell_dofs(c)] for j in range(3)]

        for i in range(len(pts)):
            cells = [c for c in coll.links(i) if c < n_owned]
            if cells:
                values[i] = value(pts[i], cells[0])
                found[i] = 1.0
        missing = np.flatnonzero(msh.comm.allreduce(found, op=MPI.SUM) == 0)
        if len(missing):  # snap points within the tolerance into their nearest cell
            x = msh.geometry.x
            lo = msh.comm.allreduce(x[:, :2].min(axis=0) if len(x) else np.full(2, np.inf),
                                    op=MPI.MIN)
            hi = msh.comm.allreduce(x[:, :2].max(axis=0) if len(x) else np.full(2, -np.inf),
                                    op=MPI.MAX)
            tol = POINT_RTOL * float(np.max(hi - lo)) * (1 + 1e-6)  # + round-off of scaling
            d2 = np.full(len(missing), np.inf)
            near = np.zeros(len(missing), dtype=np.int32)
            if n_owned:
                owned = np.arange(n_owned, dtype=np.int32)
                near = dg.compute_closest_entity(dg.bb_tree(msh, tdim, entities=owned),
                                                 dg.create_midpoint_tree(msh, tdim, owned),
                                                 msh, pts[missing])
                d2 = dg.squared_distance(msh, tdim, near, pts[missing])
            best = msh.comm.allreduce(d2, op=MPI.MIN)
            rank = np.where(d2 == best, msh.comm.rank, msh.comm.size)
            winner = msh.comm.allreduce(rank, op=MPI.MIN)
            for j, i in enumerate(missing):
                if winner[j] == msh.comm.rank and np.sqrt(best[j]) <= tol:
                    c = int(near[j])
                    verts = x[msh.geometry.dofmaps[0][c]]
                    snapped = pts[i] + dg.compute_distance_gjk(verts, pts[i:i + 1])
                    values[i] = value(snapped, c)
                    found[i] = 1.0
        found = msh.comm.allreduce(found, op=MPI.SUM)
        values = msh.comm.allreduce(values, op=MPI.SUM)
        if (found == 0).any():
            missing = np.asarray(points)[found == 0]
            raise ValueError(f"points outside the plate mesh: {missing.tolist()}")
        return values / found[:, None]

    def affine_values(self, A: np.ndarray, c=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Local Q values of the affine state of :meth:`set_affine` (the state is kept)."""
        saved = self.q.x.array.copy()
        self.set_affine(A, c)
        values = self.q.x.array.copy()
        self.q.x.array[:] = saved
        self.prolong()
        return values

    def dofs(self, field: str, comp: int, dim: int, entities: np.ndarray) -> np.ndarray:
        """Local indices in Q of component ``comp`` of ``field`` on mesh entities.

        ``field`` is one of "r", "r_x", "r_y", "r_z" (ANCF) or "r", "r_z" (Lagrange, where
        "r" is :math:`r_0` and "r_z" is :math:`d`).  ANCF gradient fields exist only at
        vertices; for the Lagrange variant "r_x", "r_y" are not unknowns and are rejected.
        """
        import dolfinx.fem as fem

        self.mesh.topology.create_connectivity(dim, self.mesh.topology.dim)
        if self.variant == "ancf":
            sub = self.Q.sub(3 * FIELDS[field] + comp)
        elif self.variant == "membrane":
            if field != "r":
                raise ValueError(f"field '{field}' is not an unknown of the membrane (r only)")
            sub = self.Q.sub(comp)
        else:
            if field not in ("r", "r_z"):
                raise ValueError(f"field '{field}' is not an unknown of the Lagrange variant")
            sub = self.Q.sub(0 if field == "r" else 1).sub(comp)
        return np.asarray(fem.locate_dofs_topological(sub, dim, entities), dtype=np.int32)


def _bilinear_vertex_jacobians(xc: np.ndarray) -> np.ndarray:
    """Jacobians :math:`J_k = \\partial x / \\partial \\xi` of the bilinear map at the 4 vertices.

    ``xc``: (4, 2) vertex coordinates in DOLFINx reference order.  Returns (4, 2, 2).
    """
    J = np.empty((4, 2, 2))
    for k, (s, t) in enumerate(_REF_VERTICES):
        J[k, :, 0] = (xc[1] - xc[0]) * (1 - t) + (xc[3] - xc[2]) * t
        J[k, :, 1] = (xc[2] - xc[0]) * (1 - s) + (xc[3] - xc[1]) * s
    return J


def _ancf_transfer(mesh, W, Q):
    """Assemble the sparse map :math:`T: Q \\to W_b` (see the module docstring)."""
    from petsc4py import PETSc

    imW, imQ = W.dofmap.index_map, Q.dofmap.index_map
    n_rows, n_cols = imW.size_local, imQ.size_local * 12
    T = PETSc.Mat().createAIJ(((n_rows, None), (n_cols, None)), nnz=(3, 3), comm=mesh.comm)
    T.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
    gW = imW.local_to_global(np.arange(imW.size_local + imW.num_ghosts, dtype=np.int32))
    gQ = imQ.local_to_global(np.arange(imQ.size_local + imQ.num_ghosts, dtype=np.int32))
    x = mesh.geometry.x
    gdof = mesh.geometry.dofmaps[0]
    n_cells = mesh.topology.index_map(2).size_local
    acm = [W.sub(0).sub(j).dofmap for j in range(3)]
    dir_ = [W.sub(1).sub(j).dofmap for j in range(3)]
    for c in range(n_cells):
        J = _bilinear_vertex_jacobians(x[gdof[c], :2])
        qb = gQ[Q.dofmap.cell_dofs(c)] * 12  # global block starts of the 4 vertices
        for j in range(3):
            rows_r = gW[acm[j].cell_dofs(c)]
            rows_d = gW[dir_[j].cell_dofs(c)]
            for k in range(4):
                col = qb[k]
                T.setValue(rows_r[3 * k], col + j, 1.0)
                for a in (1, 2):  # d/dxi, d/deta
                    T.setValue(rows_r[3 * k + a], col + 3 + j, J[k, 0, a - 1])
                    T.setValue(rows_r[3 * k + a], col + 6 + j, J[k, 1, a - 1])
                T.setValue(rows_d[k], col + 9 + j, 1.0)
    T.assemble()
    return T


def plate_space(mesh, variant: str = "ancf", degree: int = 2) -> PlateSpace:
    """Create the spaces, unknowns and transfer map of a plate on ``mesh``.

    Args:
        mesh: DOLFINx mesh of the mid-plane, gdim 2, degree-1 geometry.
        variant: "ancf" (quadrilaterals only) or "lagrange".
        degree: Lagrange variant only: order p of :math:`r_0`; :math:`d` has order p - 1
            (at least 1).
    """
    import dolfinx.fem as fem

    cell = mesh.topology.cell_name()
    if variant == "ancf":
        if cell != "quadrilateral":
            raise ValueError("the ANCF plate needs a quadrilateral mesh; use variant 'lagrange'")
        acm = basix.ufl.blocked_element(basix.ufl._BasixElement(acm_element()), shape=(3,))
        dg1 = basix.ufl.element("DG", cell, 1, shape=(3,))
        W = fem.functionspace(mesh, basix.ufl.mixed_element([acm, dg1]))
        Q = fem.functionspace(mesh, basix.ufl.element("Lagrange", cell, 1, shape=(12,)))
        T = _ancf_transfer(mesh, W, Q)
        space = PlateSpace(variant, mesh, W, Q, fem.Function(W), fem.Function(Q), T)
        space._acm = acm_element()
        space._acm_dofs = [W.sub(0).sub(j).dofmap for j in range(3)]
    elif variant == "lagrange":
        if degree < 2:
            raise ValueError("the Lagrange plate needs degree >= 2 (d has degree - 1)")
        e0 = basix.ufl.element("Lagrange", cell, degree, shape=(3,))
        e1 = basix.ufl.element("Lagrange", cell, degree - 1, shape=(3,))
        W = fem.functionspace(mesh, basix.ufl.mixed_element([e0, e1]))
        w = fem.Function(W)
        space = PlateSpace(variant, mesh, W, W, w, w, None)
    elif variant == "membrane":
        if degree < 1:
            raise ValueError("the membrane needs degree >= 1")
        W = fem.functionspace(mesh, basix.ufl.element("Lagrange", cell, degree, shape=(3,)))
        w = fem.Function(W)
        space = PlateSpace(variant, mesh, W, W, w, w, None)
    else:
        raise ValueError(f"unknown plate variant '{variant}' (expected 'ancf', 'lagrange' or "
                         "'membrane')")
    space.set_affine(np.eye(3))
    return space
