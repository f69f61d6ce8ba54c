"""The electrode area of a level set by NumPy quadrature: the volume bisection at no cost.

The HJ update searches the volume multiplier :math:`\\ell` by bisection, and each trial
needs the electrode area of :math:`\\varphi(\\ell) = \\varphi_a - \\ell\\varphi_b` (the
level set is linear in :math:`\\ell`).  Assembling :math:`\\int_A H_s(\\varphi)\\,dA` each
time (a form assembly plus a dense RBF evaluation, ~60 times per iteration) is replaced
by the same quadrature done once in advance:

.. math::  A(\\varphi) = \\sum_{c} \\sum_{g} w_g\\, |J_c(\\xi_g)|\\,
   H_s\\Big(\\sum_i N_i(\\xi_g)\\, \\varphi_{c,i}\\Big),

with the reference rule :math:`(\\xi_g, w_g)` of the model's quadrature degree (the rule
of ``PlateModel.electrode_area_form``), :math:`N_i` the degree-1 Lagrange basis of the
level-set space and :math:`|J_c|` the cell's Jacobian determinant at the points (a
``fem.Expression``).  The result equals the assembled form to round-off (a test checks
it); each evaluation is a small dense product over the owned cells and one allreduce.
"""

from __future__ import annotations

import numpy as np

from dea_fenicsx.base.levelset import heaviside_np


class AreaQuadrature:
    """:math:`\\int_A H_s(\\varphi)\\,dA` of the level-set space of ``model`` (a
    :class:`physics.forms.PlateModel`) for level sets given at its local DOFs."""

    def __init__(self, model):
        import basix
        import dolfinx.fem as fem
        import ufl

        V = model.V_phi
        msh = V.mesh
        self.comm = msh.comm
        self.width, self.floor = model.heaviside_width, model.heaviside_floor
        n_cells = msh.topology.index_map(msh.topology.dim).size_local
        cells = np.arange(n_cells, dtype=np.int32)
        pts, wts = basix.make_quadrature(msh.basix_cell(), model.quadrature_degree)
        element = V.element.basix_element
        self.N = element.tabulate(0, pts)[0, :, :, 0]  # (points, basis functions)
        detJ = fem.Expression(abs(ufl.JacobianDeterminant(msh)), pts)
        jac = detJ.eval(msh, cells).reshape(n_cells, len(pts)) if n_cells else \
            np.zeros((0, len(pts)))
        self.weights = jac * wts[None, :]  # (cells, points)
        self.dofs = V.dofmap.list[:n_cells]  # (cells, basis functions), local DOFs

    def area(self, phi: np.ndarray) -> float:
        """The electrode area [m^2 of the mesh] of the level set with local DOF values
        ``phi`` (owned and ghosts)."""
        from mpi4py import MPI

        at_points = phi[self.dofs] @ self.N.T  # (cells, points)
        local = float(np.sum(self.weights * heaviside_np(at_points, self.width, self.floor)))
        return self.comm.allreduce(local, op=MPI.SUM)
