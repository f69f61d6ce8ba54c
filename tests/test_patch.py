"""Patch test: a homogeneous in-plane stretch is reproduced to round-off on any mesh.

Boundary vertices carry the exact affine state r = A X (all coordinates); the interior
starts perturbed; Newton must return the affine state, which is the exact solution
(homogeneous F = A with S33 = 0 from the choice of A[2, 2]).
"""

import dolfinx.mesh as dmesh
import numpy as np
import pytest
from mpi4py import MPI
from scipy.optimize import brentq

from dea_fenicsx.base import mesh as meshes
from dea_fenicsx.physics import forms, kinematics, material
from dea_fenicsx.physics import mesh as dolfinx_mesh
from dea_fenicsx.solve import newton

E, NU = 1.0e6, 0.3
MU, LAM = material.lame_from_young(E, NU)
# Both stretches > 1: a tensile state.  (With a compressive one, e.g. 0.9, the thin plate
# may legitimately buckle away from the flat state: its tangent is indefinite there.)
L1, L2 = 1.2, 1.1


def _lambda3():
    # S33 = 0 for F = diag(L1, L2, l3) and the logJ law: mu (l3^2 - 1) + lam ln J = 0
    return brentq(lambda l3: MU * (l3**2 - 1) + LAM * np.log(L1 * L2 * l3), 0.3, 2.0, xtol=1e-15)


MESHES = {
    "uniform": lambda ct: meshes.rectangle(0, 0, 1, 1, 4, 4, cell_type=ct),
    "graded": lambda ct: meshes.rectangle(0, 0, 1, 1, 4, 4, cell_type=ct, grading=(1.6, 0.7)),
    "distorted": lambda ct: meshes.rectangle(0, 0, 1, 1, 4, 4, cell_type=ct, distortion=0.25,
                                               seed=3),
    "gmsh": lambda ct: meshes.gmsh_rectangle(0, 0, 1, 1, 0.3, cell_type=ct),
}
CASES = [(v, m, "quadrilateral") for v in ("ancf", "lagrange") for m in MESHES] + \
    [("lagrange", m, "triangle") for m in ("uniform", "distorted")]


@pytest.mark.parametrize(("variant", "mesh_kind", "cell_type"), CASES)
def test_homogeneous_stretch_is_exact(variant, mesh_kind, cell_type):
    pm = MESHES[mesh_kind](cell_type)
    msh = dolfinx_mesh.to_dolfinx(pm, MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, variant, 2)
    m = forms.PlateModel(space, 0.01, forms.Material(MU, LAM, "logJ"), quadrature_degree=4)
    msh.topology.create_connectivity(1, 2)
    facets = dmesh.exterior_facet_indices(msh.topology)
    fields = ("r", "r_x", "r_y", "r_z") if variant == "ancf" else ("r", "r_z")
    bdofs = np.concatenate([space.dofs(f, c, 1, facets) for f in fields for c in range(3)])
    A = np.diag([L1, L2, _lambda3()])
    exact = space.q.x.array.copy()
    space.set_affine(A)
    exact[:] = space.q.x.array
    space.set_affine(np.eye(3))
    # to round-off: the default atol (1e-13 of the bulk-scaled force) leaves ~1e-12 in the
    # director length, which the 'enhanced' thickness strain makes only mu-stiff
    opts = newton.NewtonOptions(rtol=1e-16, atol=1e-14 * max(MU, LAM) * 0.01)
    solver = newton.NewtonSolver(m, bdofs, opts)
    solver.set_bc_values(exact[solver.bc_local])
    # start from the exact state plus a perturbation (a large jump of the boundary alone
    # would fold the quadratic Lagrange cells next to it)
    rng = np.random.default_rng(0)
    space.q.x.array[:] = exact + rng.uniform(-2e-3, 2e-3, exact.shape)
    ok, its, reason = solver.solve()
    assert ok, f"Newton failed (reason {reason})"
    err = np.abs(space.q.x.array - exact).max()
    assert err < 1e-12, f"patch test error {err:.2e} on the {mesh_kind} {cell_type} mesh"
    # and the in-plane stretch is reproduced at an arbitrary interior point
    r = space.evaluate(np.array([[0.37, 0.61]]))
    assert np.allclose(r[0], [L1 * 0.37, L2 * 0.61, 0.0], atol=1e-12)


def test_rigid_rotation_has_zero_residual():
    pm = meshes.rectangle(0, 0, 1, 1, 3, 3, distortion=0.2, seed=1)
    msh = dolfinx_mesh.to_dolfinx(pm, MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, "ancf")
    m = forms.PlateModel(space, 0.01, forms.Material(MU, LAM, "logJ", eps=4e-11),
                         quadrature_degree=5)
    m.voltage.value = 0.0
    c, s = np.cos(0.7), np.sin(0.7)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(0.4), -np.sin(0.4)], [0, np.sin(0.4), np.cos(0.4)]])
    space.set_affine(Rx @ Rz, c=(0.1, -0.2, 0.3))
    solver = newton.NewtonSolver(m, np.zeros(0, np.int32))
    assert solver.residual_norm() < 1e-9 * MU * 0.01
