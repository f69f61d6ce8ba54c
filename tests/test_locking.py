"""Poisson thickness locking and its cure, the linear (enhanced) thickness strain.

Cantilever strip L = 10, b = 1, H = 0.1, E = 1.2e6 under a small end shear P: beam theory
w = P L^3 / (3 E I), I = b H^3 / 12 (a narrow strip bends with free anticlastic curvature, so
E, not E / (1 - nu^2)).  The root is a Saint-Venant clamp (docs/verification.md, locking):
u_x = 0, r_x = e_1 and d_x = 0 along the edge x = 0, and u_y = w = d_y = 0 at its midpoint
only, so the root section can contract and curve anticlastically as beam theory assumes
(a full clamp, every coordinate held, restrains both in a boundary layer of width ~b and
leaves the converged strip 1.0 % (nu = 0.3) to 1.9 % (nu = 0.499) stiffer than beam theory:
that is the plate, not locking).  E and nu give (mu, lam) for 'logJ' and (mu, kappa = K) for
'penalty' (both laws linearize to isotropic elasticity with these moduli).
"""

import dolfinx.mesh as dmesh
import numpy as np
import pytest
import ufl
from mpi4py import MPI

from dea_fenicsx.base import mesh as meshes
from dea_fenicsx.physics import forms, kinematics
from dea_fenicsx.physics import mesh as dolfinx_mesh
from dea_fenicsx.solve import newton

L, B, H, E = 10.0, 1.0, 0.1, 1.2e6
P = 1e-3  # w / L ~ 3e-5: linear
BEAM = P * L**3 / (3 * E * B * H**3 / 12)


def moduli(nu, law):
    mu = E / (2 * (1 + nu))
    return mu, (E * nu / ((1 + nu) * (1 - 2 * nu)) if law == "logJ" else E / (3 * (1 - 2 * nu)))


def strip_tip(nx, ny, nu, law="logJ", variant="ancf", thickness_strain="enhanced", load=P,
              steps=1):
    """Tip deflection / beam theory of the strip on an nx x ny mesh (ny even)."""
    msh = dolfinx_mesh.to_dolfinx(meshes.rectangle(0, 0, L, B, nx, ny), MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, variant, degree=2)
    ys = np.linspace(0, B, ny + 1)
    share = np.full(ny + 1, 1.0 / ny)
    share[[0, -1]] *= 0.5
    loads = [((L, y), (0.0, 0.0, load * s)) for y, s in zip(ys, share, strict=True)]
    m = forms.PlateModel(space, H, forms.Material(*moduli(nu, law), law=law),
                         quadrature_degree=5 if variant == "ancf" else 4,
                         point_loads=loads, thickness_strain=thickness_strain)
    msh.topology.create_connectivity(1, 2)
    edge = dmesh.locate_entities_boundary(msh, 1, lambda x: np.isclose(x[0], 0.0))
    mid = dmesh.locate_entities_boundary(
        msh, 0, lambda x: np.isclose(x[0], 0.0) & np.isclose(x[1], B / 2))
    held = [space.dofs("r", 0, 1, edge), space.dofs("r_z", 0, 1, edge),
            space.dofs("r", 1, 0, mid), space.dofs("r", 2, 0, mid), space.dofs("r_z", 1, 0, mid)]
    if variant == "ancf":
        held += [space.dofs("r_x", c, 1, edge) for c in range(3)]
    solver = newton.NewtonSolver(m, np.unique(np.concatenate(held)))
    result = newton.run_stage(solver, newton.Stage("load", steps, load_factor=(0.0, 1.0)))
    assert result.status == "converged", result.message
    return space.evaluate(np.array([[L, B / 2]]))[0][2] / (BEAM * load / P)


@pytest.mark.parametrize("law", ["logJ", "penalty"])
@pytest.mark.parametrize("nu", [0.3, 0.45, 0.499])
def test_strip_bends_as_beam_theory(nu, law):
    """Within 1 % of beam theory at 32 x 2 (0.2 % at 128 x 4, docs/verification.md)."""
    ratio = strip_tip(32, 2, nu, law)
    assert abs(ratio - 1) < 1e-2, ratio


def test_constant_thickness_strain_locks():
    """The old kinematics on the same mesh: the bending part of the thickness strain is
    blocked, so the strip bends with E / (1 - nu^2) (0.91 of beam theory at nu = 0.3: the
    locking the enhancement removes), and the two agree at nu = 0 (nothing to block); the
    'enhanced' plate's beta only sees the second-order thickness misfit of the small
    deflection there (w / L ~ 3e-5: 2e-9 relative)."""
    ratio = strip_tip(32, 2, 0.3, thickness_strain="constant")
    assert abs(ratio / (1 - 0.3**2) - 1) < 1e-2, ratio
    a = strip_tip(16, 2, 0.0, thickness_strain="constant")
    b = strip_tip(16, 2, 0.0, thickness_strain="linear")
    c = strip_tip(16, 2, 0.0)
    assert abs(a - b) < 1e-10 and abs(a - 1) < 1e-2 and abs(c - b) < 1e-8


def test_large_deflection_agrees_with_reference_solver():
    """Bending at nu = 0.45 with a large deflection (P L^2 / E I = 1): the UFL plate and the
    hand-derived reference solver (its own local Newton for alpha, condensed element
    tangent), same mesh, clamp and quadrature, agree to 1e-8."""
    from dea_fenicsx.reference import solver as rs

    nx, ny, nu, load = 8, 2, 0.45, 1.0
    ratio = strip_tip(nx, ny, nu, load=load, steps=4)
    pm = meshes.rectangle(0, 0, L, B, nx, ny)
    pts = pm.points
    q0 = rs.reference_state(pts)
    root = np.flatnonzero(np.isclose(pts[:, 0], 0.0))
    mid = [n for n in root if np.isclose(pts[n, 1], B / 2)]
    tip = np.flatnonzero(np.isclose(pts[:, 0], L))
    bc = ([(n, 0, 0, 0.0) for n in root] + [(n, 3, 0, 0.0) for n in root]
          + [(n, 1, c, q0[n, 1, c]) for n in root for c in range(3)]
          + [(n, 0, 1, B / 2) for n in mid] + [(n, 0, 2, 0.0) for n in mid]
          + [(n, 3, 1, 0.0) for n in mid])
    edge = np.isclose(pts[tip, 1], 0.0) | np.isclose(pts[tip, 1], B)
    forces = [(n, (0.0, 0.0, load / ny * (0.5 if e else 1.0)))
              for n, e in zip(tip, edge, strict=True)]
    mu, lam = moduli(nu, "logJ")
    prob = rs.ReferenceProblem(pts, pm.cells, H=H, mu=mu, law="logJ", lam=lam, n_gauss=3,
                               n_gauss_z=2, point_forces=forces, dirichlet=bc)
    res = rs.solve(prob, load_steps=4, tol=1e-12)
    assert res.converged
    w_ref = res.q[[n for n in tip if np.isclose(pts[n, 1], B / 2)][0], 0, 2]
    w = ratio * BEAM * load / P
    assert w > 0.2 * L  # a large deflection
    assert abs(w - w_ref) < 1e-8 * abs(w_ref), (w, w_ref)


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["ancf", "lagrange"])
def test_strip_converged_mesh(variant):
    """Both variants at nu = 0.4995 (the scenes' bulk ratio 1000) on a fine mesh."""
    ratio = strip_tip(64, 4, 0.4995, "logJ", variant)
    assert abs(ratio - 1) < 5e-3, ratio


def _bent_model(law="logJ", thickness_points=2, thickness_strain="enhanced"):
    pm = meshes.rectangle(0, 0, 0.02, 0.01, 3, 2, distortion=0.2, seed=4)
    msh = dolfinx_mesh.to_dolfinx(pm, MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, "ancf")
    mu = 5e4
    m = forms.PlateModel(space, 1e-3, forms.Material(mu, 100 * mu, law, eps=4.16e-11),
                         quadrature_degree=4, thickness_points=thickness_points,
                         thickness_strain=thickness_strain)
    m.voltage.value = 1.5e4
    # a bent state: r = (x, y, k x^2 / 2) with the director turned with the slope
    # (curvature k = 20 / m, bending strain k H / 2 = 1e-2), plus a random perturbation
    k = 20.0
    x = space.Q.tabulate_dof_coordinates()[:, 0]
    n = len(x)
    q = space.q.x.array.reshape(n, 12)
    space.set_affine(np.eye(3))
    q[:, 2] = 0.5 * k * x**2
    q[:, 5] = k * x
    q[:, 9] = -k * x / np.sqrt(1 + (k * x) ** 2)
    q[:, 11] = 1 / np.sqrt(1 + (k * x) ** 2)
    rng = np.random.default_rng(3)
    q += 1e-3 * rng.standard_normal(q.shape) * np.r_[[1e-3] * 3, [1.0] * 9]
    space.q.x.scatter_forward()
    space.prolong()
    return m, space


def _at_points(m, expr):
    import basix
    import dolfinx.fem as fem

    msh = m.space.mesh
    pts, _ = basix.make_quadrature(msh.basix_cell(), m.quadrature_degree)
    cells = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    return fem.Expression(expr, pts).eval(msh, cells)


@pytest.mark.parametrize("strain", ["linear", "enhanced"])
@pytest.mark.parametrize("law", ["logJ", "penalty"])
def test_condensation_converged_and_taylor(law, strain):
    """At a bent state with voltage: the unrolled Newton iterations leave the stationarity
    residuals E_alpha (and E_beta of 'enhanced') at round-off (relative to their values at
    the start of the iteration, p = 0), alpha is far from 0, and the residual and tangent
    pass Taylor checks against the energy (remainders O(h^2) and O(h^3)) and each other
    (O(h^2))."""
    import dolfinx.fem as fem

    m, space = _bent_model(law, thickness_strain=strain)
    held, values, E = m._held
    one = ufl.as_ufl(1.0)
    at_zero = {h: ufl.as_ufl(0.0) for h in held}
    alpha = _at_points(m, m.thickness_parameter)
    assert np.abs(alpha).max() * 0.5e-3 > 1e-3  # z alpha: a bending-size thickness strain
    residuals = [m.thickness_residual, m.mean_thickness_residual][:len(held)]
    for h, res in zip(held, residuals, strict=True):
        first = _at_points(m, ufl.replace(ufl.derivative(E, h, one), at_zero))  # E_p(0)
        res = _at_points(m, res)
        assert np.abs(first).max() > 0 and np.abs(res).max() < 1e-13 * np.abs(first).max(), \
            (res, first)
    if strain == "enhanced":  # beta is a real unknown of the bent, voltage-loaded state
        assert np.abs(_at_points(m, m.mean_thickness_parameter)).max() > 1e-6

    solver = newton.NewtonSolver(m, np.zeros(0, np.int32))
    K = solver.tangent().copy()
    q0 = space.q.x.array.copy()
    rng = np.random.default_rng(5)
    v = K.createVecRight()
    v.array[:] = rng.uniform(-1, 1, v.array.shape) * np.tile(np.r_[[1e-4] * 3, [1e-2] * 9],
                                                              len(v.array) // 12)
    Kv = K.createVecLeft()
    K.mult(v, Kv)
    R0 = solver.residual().array.copy()
    Pi = fem.form(m._Pi_ufl)
    n = len(v.array)

    def energy(h):
        space.q.x.array[:n] = q0[:n] + h * v.array
        space.q.x.scatter_forward()
        space.prolong()
        return fem.assemble_scalar(Pi)

    def residual(h):
        energy(h)
        return solver.residual().array.copy()

    e0, dR, d2 = energy(0.0), R0 @ v.array, Kv.array @ v.array
    hs = (1e-2, 5e-3)
    r1 = [abs(energy(h) - e0 - h * dR) for h in hs]
    assert 3.5 < r1[0] / r1[1] < 4.5, r1  # O(h^2): R is dPi/dq
    r2 = [abs(energy(h) - e0 - h * dR - 0.5 * h * h * d2) for h in hs]
    assert 7.0 < r2[0] / r2[1] < 9.0, r2  # O(h^3): K is d^2 Pi/dq^2
    r3 = [np.linalg.norm(residual(h) - R0 - h * Kv.array) for h in hs]
    assert 3.5 < r3[0] / r3[1] < 4.5, r3  # O(h^2): K is dR/dq
    energy(0.0)
    # the tangent is symmetric (a second derivative)
    KT = K.copy()
    KT.transpose()
    KT.axpy(-1.0, K)
    assert KT.norm() < 1e-10 * K.norm()


def test_planar_state_unchanged():
    """A state symmetric through the thickness (in-plane stretch, with voltage): alpha = 0
    exactly, the residual equals that of the constant strain to round-off, and so does the
    tangent in the in-plane directions; the out-of-plane (bending) block is softer by the
    condensation term, a positive semidefinite matrix (the locking removed).  One thickness
    point: 'linear' is 'constant'."""
    import dolfinx.fem as fem

    pm = meshes.rectangle(0, 0, 0.02, 0.01, 3, 2, distortion=0.2, seed=4)
    out = {}
    for ts in ("linear", "constant"):
        msh = dolfinx_mesh.to_dolfinx(pm, MPI.COMM_WORLD)
        space = kinematics.plate_space(msh, "ancf")
        m = forms.PlateModel(space, 1e-3, forms.Material(5e4, 5e7, "logJ", eps=4.16e-11),
                             quadrature_degree=4, thickness_strain=ts)
        m.voltage.value = 1.5e4
        space.set_affine(np.diag([1.2, 0.9, 0.93]))
        w_affine = space.w.x.array.copy()
        rng = np.random.default_rng(2)
        q = space.q.x.array.reshape(-1, 12)
        q[:, [0, 1, 3, 4, 6, 7, 11]] += 1e-4 * rng.standard_normal((len(q), 7))
        space.q.x.scatter_forward()
        space.prolong()
        if ts == "linear":
            assert np.abs(_at_points(m, m.thickness_parameter)).max() == 0.0
        out[ts] = (fem.assemble_vector(m.residual_form).array.copy(),
                   fem.assemble_matrix(m.tangent_form).to_dense(),
                   space.w.x.array - w_affine)  # an in-plane direction
    (r1, k1, dw), (r0, k0, _) = out["linear"], out["constant"]
    assert np.abs(r1 - r0).max() < 1e-12 * np.abs(r0).max()
    D = k0 - k1
    assert np.linalg.norm(D @ dw) < 1e-12 * np.linalg.norm(k0 @ dw)
    ev = np.linalg.eigvalsh(0.5 * (D + D.T))
    assert ev.min() > -1e-12 * np.abs(k0).max() and ev.max() > 1e-8 * np.abs(k0).max()
    m1 = forms.PlateModel(space, 1e-3, forms.Material(5e4, 5e7, "logJ"), thickness_points=1)
    assert m1.thickness_parameter is None


def test_unknown_thickness_strain():
    msh = dolfinx_mesh.to_dolfinx(meshes.rectangle(0, 0, 1, 1, 1, 1), MPI.COMM_WORLD)
    with pytest.raises(ValueError, match="thickness strain"):
        forms.PlateModel(kinematics.plate_space(msh, "ancf"), 0.1,
                         forms.Material(1.0, 1.0), thickness_strain="quadratic")
