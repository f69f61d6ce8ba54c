"""Connected electrodes: terminals, the virtual conductor and the count of components.

An electrode patch with no wire to a terminal is not actuated in a device.  The scene
names where the wiring is (``[[terminal]]``: a segment of a bounding-box edge or a small
circular patch), and this module

* **counts** the connected components of an electrode (:func:`electrode_components`):
  the cells whose level set at the centre is positive (:math:`h_e > 1/2`: the midpoint
  value of the bilinear level set, the mean of its vertex values), connected through
  shared facets (``scipy.sparse.csgraph.connected_components`` on the cell adjacency);
  a component *touches* a terminal if one of its cells has a vertex in the terminal
  region, and an *island* is a component that touches none;

* **bounds** the islands away in an optimization by the virtual-conductor (virtual
  temperature) method (:class:`VirtualConductor`): the linear conduction problem on the
  design domain

  .. math::  \\int_A k(h_e)\\, \\nabla T\\cdot\\nabla v\\, dA = \\int_A h_e\\, v\\, dA
     \\quad \\forall v,\\qquad T = 0 \\text{ on the terminals},\\qquad
     k(h_e) = k_{min} + (1 - k_{min})\\, h_e^p,

  (the electrode conducts and is heated uniformly, the passive film barely conducts), and
  the temperature norm over the electrode

  .. math::  g = \\Big(\\frac{\\int_A h_e T^q\\, dA}{\\int_A h_e\\, dA}\\Big)^{1/q}.

  A patch joined to a terminal through electrode stays cool (:math:`T \\sim` its
  distance to the terminal squared), an island cut off by passive film heats up by
  :math:`\\sim 1/k_{min}`.  The bound is :math:`g \\le T_{max}\\, g_{full}` with
  :math:`g_{full}` the :math:`g` of the full electrode (:math:`h_e = 1`) on the same
  terminals (so ``temperature_max`` is free of units and of the mesh scale).

The shape derivative is the adjoint one of the same forms: with
:math:`G = g^q = N/D` (:math:`N = \\int h_e T^q`, :math:`D = \\int h_e`) and the
Lagrangian :math:`\\mathcal L = G(T) - [a(T, \\lambda) - b(\\lambda)]`, the adjoint
:math:`a(\\delta T, \\lambda) = \\partial G/\\partial T[\\delta T]` (the same symmetric
matrix and its factorization, :math:`\\lambda = 0` on the terminals), and

.. math::  \\frac{dG}{d\\varphi_v} = \\frac{1}{D}\\Big(\\frac{\\partial N}{\\partial\\varphi_v}
   - G\\frac{\\partial D}{\\partial\\varphi_v}\\Big)
   - \\frac{\\partial}{\\partial\\varphi_v}\\big[a(T,\\lambda) - b(\\lambda)\\big],
   \\qquad \\frac{dg}{d\\varphi} = \\frac{g^{1-q}}{q}\\frac{dG}{d\\varphi},

every partial derivative by ``ufl.derivative`` with respect to the level set.  As
:math:`\\varphi` enters only through :math:`h_e = H_s(\\varphi)`,
:math:`dg/d\\varphi = \\delta_s(\\varphi)\\, d_g` with the density

.. math::  d_g = \\frac{g^{1-q}}{q}\\Big[\\frac{T^q - G}{D}
   - k'(h_e)\\,\\nabla T\\cdot\\nabla\\lambda + \\lambda\\Big]

(``ufl.diff`` with respect to :math:`h_e`), defined on the whole domain: the
Hamilton-Jacobi velocity's natural extension, as the objective's work density.

In the HJ update (:meth:`Connectivity.velocity`) the bound enters by an augmented
Lagrangian on the normal velocity: with the violation :math:`c = 1 - T_{max} g_{full}/g`
(positive when violated, at most 1 however hot an island is) and the
multiplier :math:`\\mu \\leftarrow w = \\max(0, \\mu + \\rho c)`,

.. math::  V_n = \\frac{V_J - w\\, \\hat d_g}{1 + w}, \\qquad
   \\hat d_g = d_g / \\max|d_g|,

a convex combination of the two normalised velocities (so the CFL bound
:math:`|V_n| \\le 1` of the objective's velocity still holds).  A connected design
(:math:`c < 0`, :math:`\\mu = 0`) moves exactly as without the bound; once an island
appears, :math:`w` grows with the violation and stays while it is needed (the
multiplier), and falls back to 0 when the bound holds with margin.  A plain penalty
would either cost objective on connected designs or let islands survive; MMA takes the
bound as a second constraint (:meth:`Connectivity.mma_rows`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import ufl

from dea_fenicsx.base.scene import SceneError
from dea_fenicsx.physics import jit

LOG = logging.getLogger(__name__)

EDGE_AXIS = {"left": (0, 0), "right": (0, 1), "bottom": (1, 0), "top": (1, 1)}
"""edge -> (coordinate normal to it, 0 = min / 1 = max side of the box)."""


# ------------------------------------------------------------------------------------
# terminal regions
# ------------------------------------------------------------------------------------
def terminal_mask(terminal, x: np.ndarray, y: np.ndarray, box, tol: float) -> np.ndarray:
    """Points (x, y) [m, scene frame] in a terminal region (``terminal``: a plan
    ``Terminal`` or anything with its attributes ``type``, ``edge``, ``range``,
    ``center``, ``radius``): on the bounding-box ``edge`` (within ``tol``) and within
    ``range`` along it, or in the closed disc of the patch (enlarged by ``tol``)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if terminal.type == "patch":
        (cx, cy), r = terminal.center, terminal.radius
        return np.hypot(x - cx, y - cy) <= r + tol
    normal, side = EDGE_AXIS[terminal.edge]
    coords = (x, y)
    level = box[2 + normal] if side else box[normal]
    on = np.abs(coords[normal] - level) <= tol
    if terminal.range:
        a, b = terminal.range
        t = coords[1 - normal]
        on &= (t >= a - tol) & (t <= b + tol)
    return on


# ------------------------------------------------------------------------------------
# the connected components
# ------------------------------------------------------------------------------------
@dataclass
class Components:
    """The connected components of an electrode.

    ``count``: components; ``terminals``: per component the names of the terminals it
    touches; ``islands``: components touching no terminal (None without terminals);
    ``area_fraction``: per component its area over the domain's; ``labels``: per owned
    cell of this process its component (-1: not electrode).  Components are numbered by
    decreasing area.
    """

    count: int
    terminals: list = field(default_factory=list)
    area_fraction: list = field(default_factory=list)
    islands: int | None = None
    labels: np.ndarray | None = None

    def as_dict(self) -> dict:
        """The results.json entry (``design``): components, islands, and per component
        the terminals and area fraction."""
        return {"components": self.count, "islands": self.islands,
                "component_terminals": self.terminals,
                "component_area_fraction": self.area_fraction}

    def summary(self) -> str:
        s = f"{self.count} connected component{'s' if self.count != 1 else ''}"
        if self.islands is not None:
            s += (f", {self.islands} island{'s' if self.islands != 1 else ''} "
                  "(components with no terminal)")
        return s


def count_components(cell_facets: np.ndarray, electrode: np.ndarray,
                     touches: np.ndarray | None = None, areas: np.ndarray | None = None,
                     names=None) -> Components:
    """Connected components of the electrode cells of a mesh given by its cell-facet
    table (``cell_facets``: (cells, facets per cell) global facet numbers; two cells
    sharing a facet are adjacent), ``electrode`` (bool per cell), ``touches`` (bool
    (cells, terminals): the cell has a vertex in the terminal region), ``areas`` (per
    cell) and the terminal ``names``.  Pure NumPy/SciPy (all cells of the mesh)."""
    import scipy.sparse as sps
    from scipy.sparse.csgraph import connected_components

    cell_facets = np.asarray(cell_facets)
    electrode = np.asarray(electrode, bool)
    n = len(electrode)
    areas = np.ones(n) if areas is None else np.asarray(areas, float)
    cells = np.repeat(np.arange(n), cell_facets.shape[1])
    facets = cell_facets.ravel()
    order = np.argsort(facets, kind="stable")
    f, c = facets[order], cells[order]
    same = np.flatnonzero(f[1:] == f[:-1])  # a facet is shared by at most two cells
    i, j = c[same], c[same + 1]
    keep = electrode[i] & electrode[j]
    graph = sps.coo_matrix((np.ones(keep.sum()), (i[keep], j[keep])), shape=(n, n))
    _, raw = connected_components(graph, directed=False)
    labels = np.full(n, -1)
    ids = np.unique(raw[electrode])
    total = areas.sum()
    comp_area = np.array([areas[electrode & (raw == k)].sum() for k in ids])
    rank = np.argsort(-comp_area, kind="stable")
    for new, k in enumerate(ids[rank]):
        labels[electrode & (raw == k)] = new
    count = len(ids)
    out = Components(count=count, labels=labels,
                     area_fraction=[float(a / total) for a in comp_area[rank]])
    if touches is not None and np.asarray(touches).shape[1] > 0:
        touches = np.asarray(touches, bool)
        names = names or [f"terminal{t}" for t in range(touches.shape[1])]
        out.terminals = [[names[t] for t in range(touches.shape[1])
                          if touches[labels == k, t].any()] for k in range(count)]
        out.islands = sum(1 for t in out.terminals if not t)
    return out


def electrode_components(model, phi: np.ndarray | None = None, terminal_dofs=(),
                         names=None) -> Components:
    """The connected components of the electrode of ``model`` (a ``PlateModel`` with a
    level set; ``phi``: its local DOF values, default the model's), an electrode cell
    one whose level set at the centre (the mean of its vertex values) is positive.
    ``terminal_dofs``: per terminal a bool array over the local level-set DOFs (the
    vertices in the region).  Collective: every process returns the same counts and its
    own ``labels``."""
    import dolfinx.fem as fem

    V = model.V_phi
    msh = V.mesh
    comm = msh.comm
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim, tdim - 1)
    n_cells = msh.topology.index_map(tdim).size_local
    c2f = msh.topology.connectivity(tdim, tdim - 1)
    per = comm.allreduce(len(c2f.links(0)) if n_cells else 0, op=_max())
    local_f = c2f.array[: n_cells * per].reshape(n_cells, per) if n_cells else \
        np.zeros((0, per), dtype=np.int32)
    facets = msh.topology.index_map(tdim - 1).local_to_global(local_f.ravel()).reshape(
        local_f.shape)
    values = model.phi.x.array if phi is None else np.asarray(phi)
    dofs = V.dofmap.list[:n_cells]
    electrode = values[dofs].mean(axis=1) > 0.0
    touches = np.zeros((n_cells, len(terminal_dofs)), bool)
    for t, mask in enumerate(terminal_dofs):
        touches[:, t] = np.asarray(mask, bool)[dofs].any(axis=1)
    DG0 = fem.functionspace(msh, ("DG", 0))
    w = ufl.TestFunction(DG0)
    vol = fem.assemble_vector(jit.form(w * ufl.dx)).array
    areas = vol[DG0.dofmap.list[:n_cells, 0]]  # per cell (the DG0 DOFs may be permuted)

    def gather(a):
        return np.concatenate(comm.allgather(a)) if comm.size > 1 else a

    comps = count_components(gather(facets), gather(electrode), gather(touches),
                             gather(areas), names)
    start = comm.exscan(n_cells) if comm.size > 1 else 0
    comps.labels = comps.labels[(start or 0):(start or 0) + n_cells]
    return comps


def _max():
    from mpi4py import MPI

    return MPI.MAX


# ------------------------------------------------------------------------------------
# the virtual conductor
# ------------------------------------------------------------------------------------
class VirtualConductor:
    """The virtual heat conduction through the electrode of ``model`` (see the module
    docstring): :meth:`solve` for the temperature and :math:`g`, :meth:`adjoint` for
    :math:`dg/d\\varphi_v` and the density :math:`d_g`.

    Args:
        model: a ``PlateModel`` with a level set (its ``indicator`` :math:`h_e`, its
            level-set space carries T and the adjoint).
        terminal_dofs: bool array over the local level-set DOFs: T = 0 there.
        k_min, exponent, norm: :math:`k_{min}`, :math:`p`, :math:`q`.
    """

    def __init__(self, model, terminal_dofs: np.ndarray, k_min: float = 1e-3,
                 exponent: float = 3.0, norm: float = 8.0):
        import dolfinx.fem as fem
        from petsc4py import PETSc

        self.model = model
        V = model.V_phi
        msh = V.mesh
        self.comm = msh.comm
        self.q = float(norm)
        self.T = fem.Function(V, name="virtual_temperature")
        self.lam = fem.Function(V)
        dofs = np.flatnonzero(np.asarray(terminal_dofs, bool)).astype(np.int32)
        self.bc = fem.dirichletbc(PETSc.ScalarType(0.0), dofs, V)
        h = ufl.variable(model.indicator)
        k = k_min + (1.0 - k_min) * h ** float(exponent)
        md = {"quadrature_degree": model.quadrature_degree}
        dx = ufl.Measure("dx", domain=msh, metadata=md)
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        T, lam, phi = self.T, self.lam, model.phi
        Tq = (T * T) ** (self.q / 2)
        self.a_form = jit.form(k * ufl.inner(ufl.grad(u), ufl.grad(v)) * dx)
        self.b_form = jit.form(h * v * dx)
        N, D = h * Tq * dx, h * dx
        self.N_form, self.D_form = jit.form(N), jit.form(D)
        self.dN_dT = jit.form(ufl.derivative(N, T, v))
        state = k * ufl.inner(ufl.grad(T), ufl.grad(lam)) * dx - h * lam * dx
        self.dN_dphi = jit.form(ufl.derivative(N, phi, v))
        self.dD_dphi = jit.form(ufl.derivative(D, phi, v))
        self.dS_dphi = jit.form(ufl.derivative(state, phi, v))
        # per unit change of h_e: the densities of N, D and of the state term
        self._G = fem.Constant(msh, 0.0)
        self._Dc = fem.Constant(msh, 1.0)
        dens = ((ufl.diff(h * Tq, h) - self._G) / self._Dc
                - ufl.diff(k * ufl.inner(ufl.grad(T), ufl.grad(lam)) - h * lam, h))
        self.density_form = jit.form(dens * v * dx)
        self.mass_form = jit.form(v * dx)
        self._mass = None
        self.A = None
        self.ksp = PETSc.KSP().create(self.comm)
        self.ksp.setType("preonly")
        pc = self.ksp.getPC()
        pc.setType("lu")
        pc.setFactorSolverType("mumps")
        self.g = self.G = self.D = None

    def _vector(self, form) -> np.ndarray:
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        vec = fp.assemble_vector(form)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        out = vec.array.copy()
        vec.destroy()
        return out

    def _scalar(self, form) -> float:
        import dolfinx.fem as fem

        return float(self.comm.allreduce(fem.assemble_scalar(form)))

    def solve(self) -> float:
        """Assemble and factorize the conduction matrix of the current design, solve for
        T; returns :math:`g`."""
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        if self.A is not None:
            self.A.destroy()
        self.A = fp.assemble_matrix(self.a_form, bcs=[self.bc])
        self.A.assemble()
        self.ksp.setOperators(self.A)
        b = fp.assemble_vector(self.b_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fp.set_bc(b, [self.bc])
        self.ksp.solve(b, self.T.x.petsc_vec)
        self.T.x.scatter_forward()
        b.destroy()
        self.D = self._scalar(self.D_form)
        self.G = self._scalar(self.N_form) / self.D
        self.g = self.G ** (1.0 / self.q)
        return self.g

    def adjoint(self) -> tuple[np.ndarray, np.ndarray]:
        """After :meth:`solve`: the adjoint solve (the same factorization) and
        (:math:`dg/d\\varphi_v`, :math:`d_g` at the level-set DOFs), owned and ghost
        entries (the gradient's ghosts are partial sums: use the owned part)."""
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        rhs = fp.assemble_vector(self.dN_dT)
        rhs.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        rhs.scale(1.0 / self.D)
        fp.set_bc(rhs, [self.bc])
        self.ksp.solve(rhs, self.lam.x.petsc_vec)
        self.lam.x.scatter_forward()
        rhs.destroy()
        dG = ((self._vector(self.dN_dphi) - self.G * self._vector(self.dD_dphi)) / self.D
              - self._vector(self.dS_dphi))
        factor = self.G ** (1.0 / self.q - 1.0) / self.q
        self._G.value, self._Dc.value = self.G, self.D
        if self._mass is None:
            self._mass = self._vector(self.mass_form)
        density = self._vector(self.density_form) / self._mass
        return factor * dG, factor * density

    def destroy(self) -> None:
        if self.A is not None:
            self.A.destroy()
        self.ksp.destroy()


# ------------------------------------------------------------------------------------
# the optimizer's side
# ------------------------------------------------------------------------------------
class Connectivity:
    """The terminals of a built setup, its component count and (``connectivity.type =
    'virtual_conductor'``) the bound on the virtual temperature in the optimizer.

    ``history``: per evaluated design the relative temperature :math:`g/g_{full}`, the
    multiplier weight :math:`w` used in its update; ``mu``: the current multiplier.
    """

    def __init__(self, setup):
        plan = setup.plan
        self.setup = setup
        self.settings = plan.connectivity
        model = setup.model
        V = model.V_phi
        lam = setup.scale
        xy = V.tabulate_dof_coordinates()[:, :2] * lam  # frame coordinates
        box = plan.domain_box()
        tol = 1e-6 * max(box[2] - box[0], box[3] - box[1])
        self.names = [t.name or f"terminal{i}" for i, t in enumerate(plan.terminal)]
        self.masks = []
        n_owned = V.dofmap.index_map.size_local
        comm = setup.mesh.comm
        for name, t in zip(self.names, plan.terminal, strict=True):
            mask = terminal_mask(t, xy[:, 0], xy[:, 1], box, tol)
            if comm.allreduce(int(mask[:n_owned].sum())) == 0:
                raise SceneError(f"terminal '{name}': its region holds no mesh vertex "
                                 "(enlarge the patch radius or the range)")
            self.masks.append(mask)
        self.conductor = None
        self.g_full = None
        self.mu = 0.0
        self.history = {"temperature": [], "weight": []}
        c = self.settings
        if c.type == "virtual_conductor" and model.phi is not None:
            if not self.masks:
                raise SceneError("connectivity.type: 'virtual_conductor' needs a [[terminal]]")
            allt = np.logical_or.reduce(self.masks)
            self.conductor = VirtualConductor(model, allt, c.k_min, c.exponent, c.norm)
            self.g_full = self._full_temperature()

    @property
    def active(self) -> bool:
        """The bound is part of the optimization."""
        return self.conductor is not None

    def _full_temperature(self) -> float:
        """:math:`g` of the full electrode (the level set set far above the Heaviside
        band for one solve, then restored)."""
        phi = self.setup.model.phi
        saved = phi.x.array.copy()
        phi.x.array[:] = 1e3 * max(self.setup.model.heaviside_width, 1e-300)
        g = self.conductor.solve()
        phi.x.array[:] = saved
        return g

    # -- the functional -------------------------------------------------------------
    def evaluate(self) -> dict:
        """For the current design: ``temperature`` = :math:`g/g_{full}`, its gradient
        ``temperature_gradient`` (local level-set DOF values, owned part meaningful) and
        the density ``temperature_density`` (local)."""
        g = self.conductor.solve()
        dg, dens = self.conductor.adjoint()
        return {"temperature": g / self.g_full, "temperature_gradient": dg / self.g_full,
                "temperature_density": dens / self.g_full}

    def violation(self, ev) -> float:
        """:math:`c = 1 - T_{max} g_{full}/g` of an evaluation (> 0: violated; at most 1
        however hot an island is, so that the multiplier grows by at most :math:`\\rho`
        per iteration)."""
        return 1.0 - self.settings.temperature_max / ev["temperature"]

    def feasible(self, ev) -> bool:
        return ev["temperature"] <= self.settings.temperature_max * (1 + 1e-3)

    def satisfied(self) -> bool:
        """The last evaluated design meets the bound (to 1e-3 relative)."""
        h = self.history["temperature"]
        return bool(h) and h[-1] / self.settings.temperature_max - 1.0 <= 1e-3

    def velocity(self, vn: np.ndarray, ev, gather) -> np.ndarray:
        """The HJ normal velocity at the vertices with the bound (module docstring):
        :math:`(V_J - w\\hat d_g)/(1 + w)`, :math:`w = \\max(0, \\mu + \\rho c)`, and
        :math:`\\mu \\leftarrow w`.  ``gather``: local owned values -> all vertices."""
        w = max(0.0, self.mu + self.settings.penalty * self.violation(ev))
        self.mu = w
        self.history["weight"].append(w)
        if w == 0.0:
            return vn
        d = gather(ev["temperature_density"])
        d = d / max(np.abs(d).max(), 1e-300)
        return (vn - w * d) / (1.0 + w)

    def record(self, ev) -> None:
        self.history["temperature"].append(float(ev["temperature"]))

    def mma_rows(self, ev, to_x):
        """The MMA constraint row of the bound: value :math:`c` and its gradient in the
        MMA variables (``ev["dT"]``: :math:`d(g/g_{full})/d\\alpha`; ``to_x``:
        d alpha -> dx)."""
        return (ev["temperature"] / self.settings.temperature_max - 1.0,
                to_x(ev["dT"]) / self.settings.temperature_max)

    # -- checkpoint ---------------------------------------------------------------------
    def state_arrays(self) -> dict:
        import json

        return {"connectivity_mu": self.mu,
                "connectivity_history": json.dumps(self.history)}

    def load_state(self, data) -> None:
        import json

        if "connectivity_mu" in data:
            self.mu = float(data["connectivity_mu"])
            self.history = json.loads(str(data["connectivity_history"]))

    # -- the count ------------------------------------------------------------------------
    def components(self, phi: np.ndarray | None = None) -> Components:
        """The connected components of the current (or the given) design."""
        return electrode_components(self.setup.model, phi, self.masks, self.names)

    def report(self) -> dict:
        """results.json ``design``: the components of the current design, and with the
        bound its settings, the final relative temperature and its history."""
        comps = self.components()
        LOG.info(f"electrode: {comps.summary()}")
        out = comps.as_dict()
        out["terminals"] = self.names
        if self.active:
            ev_g = self.conductor.solve() / self.g_full
            out["connectivity"] = {
                "type": self.settings.type, "temperature": ev_g,
                "temperature_max": self.settings.temperature_max, "multiplier": self.mu,
                "history": self.history}
        return out


def for_setup(setup) -> Connectivity | None:
    """The :class:`Connectivity` of an optimization's setup with a level-set electrode,
    or None if it has neither terminals nor a connectivity bound (nothing to do)."""
    plan = setup.plan
    if setup.model.phi is None:
        return None
    if not plan.terminal and (plan.connectivity is None or plan.connectivity.type == "none"):
        return None
    return Connectivity(setup)


def report(opt) -> dict:
    """results.json ``design`` of an optimizer ``opt`` (its current design): the connected
    components (with terminals: the islands) and the bound's record."""
    conn = getattr(opt, "connectivity", None)
    if conn is None:
        comps = electrode_components(opt.setup.model)
        LOG.info(f"electrode: {comps.summary()}")
        return comps.as_dict()
    return conn.report()


def note(design: dict) -> str:
    """``'; 2 electrode components, 1 island'`` of a :func:`report` (for a summary
    line; islands only with terminals)."""
    n = design["components"]
    s = f"; {n} electrode component{'s' if n != 1 else ''}"
    if design.get("islands") is not None:
        k = design["islands"]
        s += f", {k} island{'s' if k != 1 else ''}"
    return s
