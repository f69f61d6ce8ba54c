"""The DE plate model: one energy, and its residual and tangent by ``ufl.derivative``.

.. math::  \\Pi(q) = \\int_A \\sum_g w_g \\left[ W_m(F(z_g)) + H_s(\\varphi)\\,
   \\Omega_e(F(z_g); \\Phi) \\right] dA \\; - \\; s \\int_{\\Gamma_t} t \\cdot r_0\\, ds
   \\; - \\; s\\, f \\cdot q,

with the thickness rule :math:`(z_g, w_g)` (``kinematics.thickness_rule``), the
neo-Hookean energy and electrostatic enthalpy (``material``), the electrode indicator
(:func:`heaviside` of the level set), edge tractions :math:`t` [N/m] and nodal forces
:math:`f` [N] scaled by
the load factor :math:`s` (dead loads; their potential is measured from the reference
state, :math:`u_0 = r_0 - X`).  :math:`R_b = \\partial \\Pi/\\partial w` and
:math:`K_b = \\partial R_b/\\partial w` are UFL derivatives, compiled once (FFCx caches
them on disk, so a second run of the same model compiles nothing).  Every integral has
an explicit quadrature degree.
"""

from __future__ import annotations

import functools
import importlib
import sys
import weakref
from dataclasses import dataclass, field

import numpy as np
import ufl

from dea_fenicsx.physics import jit, kinematics, loads, material

#: Whether the enhanced plate (``thickness_strain = 'enhanced'``, two or more thickness
#: points) on the in-plane subspace assembles residuals and tangent actions with alpha
#: held at 0 and beta alone condensed (:meth:`PlateModel.residual_forms`).
IN_PLANE_BETA_ONLY = True

# the modules whose classes dispatch by functools.singledispatchmethod (UFL's DAG
# traversers: every derivative and form compilation; FFCx's code formatter)
_DISPATCHING_MODULES = ("ufl.corealg.dag_traverser", "ufl.algorithms.apply_derivatives",
                        "ufl.algorithms.apply_coefficient_split",
                        "ffcx.codegeneration.C.formatter")


def release_dispatch_caches(prefixes=("ufl.", "ffcx.")) -> int:
    """Turn off the instance cache of every ``functools.singledispatchmethod`` of the
    loaded UFL and FFCx classes; returns how many were on.

    CPython 3.13.0 (this project's interpreter) caches the bound method of each instance
    in a ``WeakKeyDictionary`` on the descriptor, and the cached closure holds the
    instance strongly, so no instance is ever freed (CPython issue gh-127750, fixed in a
    later 3.13 release; an interpreter without that dictionary is left alone).  Each UFL
    traverser of ``ufl.derivative`` and ``fem.form`` keeps its caches of expressions, so
    every mesh, function space, ``fem.Function`` (and its PETSc vector) and
    ``fem.Constant`` a form was built on stayed alive for good: a scene's build kept its
    mesh's duplicated MPI communicator and PETSc's inner ones (10 per build), and the
    objects held by them (a model's kept solvers with their MUMPS instances), until
    MPICH's 2,046 communicators ran out and a factorization aborted the process.  With the
    cache off (``_method_cache = None``, the descriptor's own no-cache path) the method is
    bound at each call, as in the other Python versions."""
    count = 0
    for name, module in list(sys.modules.items()):
        if module is None or not name.startswith(prefixes):
            continue
        for cls in list(vars(module).values()):
            if not (isinstance(cls, type) and cls.__module__ == name):
                continue
            for attr in vars(cls).values():
                if (isinstance(attr, functools.singledispatchmethod)
                        and isinstance(getattr(attr, "_method_cache", None),
                                       weakref.WeakKeyDictionary)):
                    attr._method_cache = None
                    count += 1
    return count


for _name in _DISPATCHING_MODULES:
    importlib.import_module(_name)
release_dispatch_caches()


def _thickness_det_F(r0, d, alpha, beta):
    """``det_F(z)``: :math:`J = t J_0` at the thickness stretch :math:`t = 1 + \\beta +
    z\\alpha` (UFL); an inverted point (:math:`J_0 \\le 0`, the condensed parameters NaN
    there) reports :math:`J_0`."""
    def det_F(z):
        J0 = kinematics.thickness_invariants(r0, d, z)[2]
        return ufl.conditional(ufl.gt(J0, 0), (1 + beta + z * alpha) * J0, J0)
    return det_F


def heaviside(phi, width, floor=0.0):
    """UFL smoothed Heaviside :math:`H_s(\\varphi)` of half-width ``width`` and floor ``floor``."""
    s = phi / width
    poly = 3 * (1 - floor) / 4 * (s - s**3 / 3) + (1 + floor) / 2
    return ufl.conditional(ufl.gt(phi, width), 1.0,
                           ufl.conditional(ufl.lt(phi, -width), floor, poly))


@dataclass(frozen=True)
class Material:
    """Material constants in SI units.

    mu [Pa], bulk [Pa] (Lame lambda for 'logJ', penalty kappa for 'penalty'),
    eps = eps_r eps_0 [F/m], rho [kg/m^3].
    """

    mu: float
    bulk: float
    law: str = "logJ"
    eps: float = 0.0
    rho: float = 0.0


@dataclass
class PlateModel:
    """Forms and loads of a DE plate on a :class:`kinematics.PlateSpace`.

    Attributes created in ``__post_init__``: ``voltage`` and ``load_factor``
    (``fem.Constant``, change them between solves), ``phi`` (degree-1 Lagrange level
    set, ``None`` = electrode everywhere), the compiled forms ``residual_form``,
    ``tangent_form`` (and, compiled on first use, ``energy_forms`` -- dict: elastic,
    electric, external -- and ``electrode_area_form``), and the nodal force vector
    ``point_force`` on Q (scaled by the load factor).
    """

    space: kinematics.PlateSpace
    H: float
    material: Material
    quadrature_degree: int = 5
    thickness_points: int = 2
    electrode: str = "full"  # "full" | "levelset" | "cells" (sharp: set_cell_indicator)
    heaviside_width: float = 1.0
    heaviside_floor: float = 0.0
    edge_loads: list = field(default_factory=list)  # [(facet indices, traction (3,) N/m)]
    point_loads: list = field(default_factory=list)  # [(point (x, y), force (3,) N)]
    # conservative moments [(kind 'point'|'edge', vertex (x, y) | facets, M (3,))] and
    # follower pressures [p Pa]: physics.loads
    moment_loads: list = field(default_factory=list)
    pressure_loads: list = field(default_factory=list)
    thickness_strain: str = "enhanced"  # "enhanced" | "linear" | "constant" (docs/model.md)

    def __post_init__(self):
        import dolfinx.fem as fem
        import dolfinx.mesh as dmesh

        if self.H <= 0:
            raise ValueError(f"plate thickness must be positive, got H = {self.H}")
        if self.thickness_strain not in kinematics.THICKNESS_STRAINS:
            raise ValueError(f"unknown thickness strain '{self.thickness_strain}' (expected one "
                             f"of {kinematics.THICKNESS_STRAINS})")
        # one thickness point (z = 0) cannot see the enhancement: 'linear' = 'constant' there
        self._enhanced = (self.space.variant != "membrane" and (
            self.thickness_strain == "enhanced"
            or (self.thickness_strain == "linear" and self.thickness_points > 1)))
        self.thickness_parameter = None  # UFL alpha of the enhanced plate
        self.mean_thickness_parameter = None  # UFL beta of thickness_strain 'enhanced'
        msh = self.space.mesh
        self.voltage = fem.Constant(msh, 0.0)
        self.load_factor = fem.Constant(msh, 0.0)
        mat = self.material
        self._mu = fem.Constant(msh, mat.mu)
        self._bulk = fem.Constant(msh, mat.bulk)
        self._eps = fem.Constant(msh, mat.eps)
        self.V_phi = fem.functionspace(msh, ("Lagrange", 1))
        self.phi = fem.Function(self.V_phi, name="phi") if self.electrode == "levelset" else None
        h_e = (1.0 if self.phi is None else
               heaviside(self.phi, self.heaviside_width, self.heaviside_floor))
        if self.electrode == "cells":  # a sharp electrode: DG0, 1 until set_cell_indicator
            h_e = self.cell_indicator = fem.Function(fem.functionspace(msh, ("DG", 0)))
            self.cell_indicator.x.array[:] = 1.0
        self.indicator = h_e

        r0, d = self.space.fields
        e_nom = self.voltage / self.H
        if self.space.variant == "membrane":
            W_el, W_es = self._membrane_energy(r0, h_e, e_nom)
        elif self._enhanced:
            W_el, W_es = self._enhanced_energy(r0, d, h_e, e_nom)
        else:
            W_el, W_es = self._constant_energy(r0, d, e_nom)
            self._detF = lambda z: ufl.det(kinematics.deformation_gradient(r0, d, z))
        md = {"quadrature_degree": self.quadrature_degree}
        dx = ufl.Measure("dx", domain=msh, metadata=md)

        tdim = msh.topology.dim
        tags, tractions = [], []
        for i, (facets, t) in enumerate(self.edge_loads, start=1):
            tags.append((np.asarray(facets, dtype=np.int32), i))
            tractions.append(np.asarray(t, dtype=float))
        follower = (loads.FollowerLoads(self.space, self.load_factor, self.moment_loads,
                                        self.pressure_loads, md, tags_in_use=tags)
                    if self.moment_loads or self.pressure_loads else None)
        ntr = len(tags)
        tags += follower.facet_tags if follower is not None else []
        ext = 0
        X = ufl.SpatialCoordinate(msh)
        u0 = r0 - ufl.as_vector([X[0], X[1], 0.0])  # mid-plane displacement
        if tags:
            idx = np.concatenate([f for f, _ in tags])
            val = np.concatenate([np.full(len(f), i, dtype=np.int32) for f, i in tags])
            order = np.argsort(idx)
            mt = dmesh.meshtags(msh, tdim - 1, idx[order], val[order])
            ds = ufl.Measure("ds", domain=msh, subdomain_data=mt, metadata=md)
            for (_, i), t in zip(tags[:ntr], tractions, strict=True):
                ext += ufl.dot(fem.Constant(msh, t), u0) * ds(i)
            ext = self.load_factor * ext
        self.follower = follower  # physics.loads.FollowerLoads or None
        if follower is not None:
            ext = ext + follower.work(ds if tags else None, dx)
        self._ext_ufl = ext

        Pi = (W_el + h_e * W_es) * dx - ext
        v = ufl.TestFunction(self.space.W)
        du = ufl.TrialFunction(self.space.W)
        R = ufl.derivative(Pi, self.space.w, v)
        K = ufl.derivative(R, self.space.w, du)
        if self._enhanced:  # alpha held in R and K, condensed, then substituted
            K = K - self._condensation(dx, v, du)
            Pi, R, K, W_es = (self._release(f) for f in (Pi, R, K, W_es))
        self._Pi_ufl, self._R_ufl, self._W_es_ufl = Pi, R, W_es
        self.residual_form = jit.form(R)
        self.tangent_form = jit.form(K)
        self._energy_ufl = {"elastic": W_el * dx, "electric": h_e * W_es * dx}
        if tags or follower is not None:
            self._energy_ufl["external"] = -ext
        if self._enhanced:
            self._energy_ufl = {k: self._release(f) for k, f in self._energy_ufl.items()}
        self._area_ufl = h_e * dx
        self._energy_forms = self._electrode_area_form = None  # compiled on first use
        self.point_force = self._point_force_vector()
        self._min_J_expr = None  # compiled on the first call of min_jacobian
        q_ref = self.point_force.duplicate()
        q_ref.array[:] = self.space.affine_values(np.eye(3))[: len(q_ref.array)]
        self._f_dot_q_ref = self.point_force.dot(q_ref)
        q_ref.destroy()

    def _membrane_energy(self, r0, h_e, e_nom):
        """Elastic and electrostatic energy densities per reference area of the membrane,
        :math:`H\\,W_m(F)` and :math:`H\\,\\Omega_e(F)` with :math:`F = [a_1, a_2,
        \\lambda_3 n]` and the thickness stretch condensed by plane stress
        (:func:`material.plane_stress_stretch` of the electrode's total density
        :math:`W_m + h_e \\Omega_e`); sets ``thickness_stretch`` (UFL :math:`\\lambda_3`),
        ``normal_stress`` (UFL :math:`\\lambda_3 \\partial\\Omega/\\partial\\lambda_3` [Pa]
        left by the condensation: 0 up to its error) and the det F check of
        :meth:`min_jacobian`."""
        law = self.material.law
        a1, a2, _, j = kinematics.membrane_frame(r0)
        tr_a = ufl.dot(a1, a1) + ufl.dot(a2, a2)

        def omega(l3):  # C = a (+) l3^2 (n is normal to a1, a2): I1 = tr a + l3^2, J = l3 j
            J = l3 * j
            return (material.neo_hookean_invariants(tr_a + l3 * l3, J, self._mu, self._bulk, law)
                    + h_e * material.electrostatic_enthalpy_invariants(j * j, J, self._eps,
                                                                        e_nom))

        l3 = material.plane_stress_stretch(omega, j, law)
        lv = ufl.variable(l3)
        self.thickness_stretch = l3
        self.normal_stress = l3 * ufl.diff(omega(lv), lv) if law != "incompressible" else 0.0
        # det F = lam3 j > 0 by construction; lam3 (a1 x a2).e_z turns negative when the
        # film folds over (an inverted element of a film over its reference plane)
        self._detF = lambda _z: l3 * ufl.cross(a1, a2)[2]
        J = l3 * j
        return (self.H * material.neo_hookean_invariants(tr_a + l3 * l3, J, self._mu, self._bulk,
                                                         law),
                self.H * material.electrostatic_enthalpy_invariants(j * j, J, self._eps, e_nom))

    def _constant_energy(self, r0, d, e_nom):
        """Elastic and electrostatic densities per reference area of the constant thickness
        strain, :math:`\\sum_g w_g W_m(F(z_g))` and :math:`\\sum_g w_g \\Omega_e(F(z_g))`
        (``kinematics.deformation_gradient``, no condensation)."""
        W_el = W_es = 0
        for z, wz in kinematics.thickness_rule(self.H, self.thickness_points):
            F = kinematics.deformation_gradient(r0, d, z)
            W_el += wz * material.neo_hookean(F, self._mu, self._bulk, self.material.law)
            W_es += wz * material.electrostatic_enthalpy(F, self._eps, e_nom)
        return W_el, W_es

    def _enhanced_energy(self, r0, d, h_e, e_nom):
        """Elastic and electrostatic densities per reference area of the plate with the
        linear thickness strain, :math:`\\sum_g w_g W_m(F(z_g; A))` and :math:`\\sum_g w_g
        \\Omega_e(F(z_g; A))` (``kinematics.enhanced_deformation_gradient``), written in the
        scalars of ``kinematics.thickness_invariants`` (:math:`I_1 = a + t^2 |d|^2`,
        :math:`J = t J_0`, :math:`t = 1 + z_g A`), at a *held* thickness parameter
        :math:`A` (a placeholder coefficient, independent of :math:`w`).

        The forms are differentiated at the held :math:`A` (:meth:`_condensation` adds the
        static condensation to the tangent) and :math:`A` is then replaced
        (:meth:`_release`) by the condensed :math:`\\alpha(w)` of
        :func:`material.condensed_thickness_parameter` of the electrode's total density
        :math:`E(\\alpha)`.  At the root :math:`E_\\alpha = 0` this is the exact residual
        :math:`E_w` and tangent :math:`E_{ww} - E_{w\\alpha} E_{\\alpha\\alpha}^{-1}
        E_{\\alpha w}` of the condensed energy :math:`E(w, \\alpha(w))` (docs/model.md,
        plate), without differentiating the unrolled iterations (which FFCx turns into
        megabytes of C).  Sets ``thickness_parameter`` (UFL :math:`\\alpha`),
        ``thickness_residual`` (UFL :math:`E_\\alpha(\\alpha)` [N], 0 up to the
        condensation's error) and the det F of :meth:`min_jacobian`.

        ``thickness_strain = 'enhanced'``: the same with two held parameters :math:`(A, B)`,
        :math:`t = 1 + B + z_g A`, the stabilization :math:`H\\mu B^2/2` added to the elastic
        density, :math:`(\\alpha, \\beta)(w)` of :func:`material.condensed_thickness_parameters`
        (:math:`\\beta` alone with one thickness point) and the 2 x 2 condensation
        :math:`E_{wp} E_{pp}^{-1} E_{pw}`; sets also ``mean_thickness_parameter`` and
        ``mean_thickness_residual`` (:math:`\\beta`, :math:`E_\\beta`; docs/model.md, the mean
        thickness stretch)."""
        import dolfinx.fem as fem

        rule = kinematics.thickness_rule(self.H, self.thickness_points)
        mean = self.thickness_strain == "enhanced"  # the constant-in-z parameter beta too
        parts, total = self._thickness_densities(r0, d, h_e, e_nom)
        dg0 = fem.functionspace(self.space.mesh, ("DG", 0))
        linear = len(rule) > 1  # with one point (z = 0) alpha does nothing: beta alone
        if mean and linear:
            alpha, beta = material.condensed_thickness_parameters(total)
        elif mean:
            alpha, beta = 0.0, material.condensed_thickness_parameter(
                lambda b: total(0.0, b), material.MEAN_THICKNESS_ITERATIONS)
        else:
            alpha, beta = material.condensed_thickness_parameter(total), 0.0
        held_a = fem.Function(dg0) if linear else 0.0
        held_b = fem.Function(dg0) if mean else 0.0
        pairs = [(h, v) for h, v in ((held_a, alpha), (held_b, beta)) if h != 0.0]
        av, bv = (ufl.variable(ufl.as_ufl(v)) for v in (alpha, beta))
        self.thickness_parameter = alpha if linear else None
        self.mean_thickness_parameter = beta if mean else None
        self.thickness_residual = ufl.diff(total(av, bv), av) if linear else None
        self.mean_thickness_residual = ufl.diff(total(av, bv), bv) if mean else None

        self._detF = _thickness_det_F(r0, d, alpha, beta)
        self._held = ([h for h, _ in pairs], [v for _, v in pairs], total(held_a, held_b))
        return parts(held_a, held_b)

    def _thickness_densities(self, r0, d, h_e, e_nom):
        """``(parts, total)`` of :meth:`_enhanced_energy`: ``parts(alpha, beta)`` the elastic
        and electrostatic densities :math:`\\sum_g w_g W_m`, :math:`\\sum_g w_g \\Omega_e` at
        the thickness stretch :math:`t = 1 + \\beta + z_g\\alpha` (with the stabilization
        :math:`H\\mu\\beta^2/2` of ``thickness_strain = 'enhanced'``), ``total`` their sum
        weighted by the electrode indicator ``h_e``."""
        law, mu, bulk, eps = self.material.law, self._mu, self._bulk, self._eps
        rule = kinematics.thickness_rule(self.H, self.thickness_points)
        inv = [kinematics.thickness_invariants(r0, d, z) for z, _ in rule]
        mean = self.thickness_strain == "enhanced"

        def parts(alpha, beta=0.0):
            W_el = W_es = 0
            for (z, wz), (a, dd, J0, area2) in zip(rule, inv, strict=True):
                t = 1 + beta + z * alpha
                J = t * J0
                W_el += wz * material.neo_hookean_invariants(a + t * t * dd, J, mu, bulk, law)
                W_es += wz * material.electrostatic_enthalpy_invariants(area2, J, eps, e_nom)
            if mean:
                W_el += self.H * mu / 2 * beta * beta
            return W_el, W_es

        def total(*params):
            W_el, W_es = parts(*params)
            return W_el + h_e * W_es

        return parts, total

    def _condensation(self, dx, v, du):
        """The static-condensation term :math:`E_{wp}[v]^T E_{pp}^{-1} E_{pw}[\\delta w]` of
        the tangent at the held parameters :math:`p` (:math:`\\alpha`, or
        :math:`(\\alpha, \\beta)`; a bilinear form)."""
        held, _, E = self._held
        one = ufl.as_ufl(1.0)
        w = self.space.w
        E_p = [ufl.derivative(E, h, one) for h in held]
        if len(held) == 1:
            E_aa = ufl.derivative(E_p[0], held[0], one)
            return ufl.derivative(E_p[0], w, v) * ufl.derivative(E_p[0], w, du) / E_aa * dx
        M = [[ufl.derivative(E_p[i], held[j], one) for j in range(2)] for i in range(2)]
        det = M[0][0] * M[1][1] - M[0][1] * M[1][0]
        Minv = [[M[1][1] / det, -M[0][1] / det], [-M[1][0] / det, M[0][0] / det]]
        gv = [ufl.derivative(e, w, v) for e in E_p]
        gu = [ufl.derivative(e, w, du) for e in E_p]
        return sum(gv[i] * Minv[i][j] * gu[j] for i in range(2) for j in range(2)) * dx

    def _release(self, f):
        """``f`` with the held thickness parameters replaced by the condensed UFL ones."""
        held, values, _ = self._held
        return ufl.replace(f, dict(zip(held, values, strict=True)))

    def residual_forms(self, subspace: str = "full"):
        """(UFL residual :math:`R_b`, its compiled form) that a solver on ``subspace``
        ('full' or 'in_plane', ``kinematics.PlateSpace.subspace``) assembles residuals and
        matrix-free tangent actions with.

        On the in-plane subspace of the linear thickness strain these are the forms of the
        constant-strain energy :math:`\\sum_g w_g [W_m + h_e\\Omega_e](F(z_g))`
        (``kinematics.deformation_gradient``, no condensation): a planar state has
        :math:`g_\\beta = \\partial_\\beta r_0 \\pm z_g\\,\\partial_\\beta d` with the
        :math:`z`-terms out of plane, so every scalar of ``kinematics.thickness_invariants``
        is even in :math:`z`, the symmetric thickness rule gives :math:`E'(0) = 0` and the
        condensed :math:`\\alpha = 0` (``material.condensed_thickness_parameter``); then
        :math:`t = 1`, the two energies, residuals and in-plane tangents agree to round-off,
        and the condensation term :math:`E_{w\\alpha}E_{\\alpha w}/E_{\\alpha\\alpha}`
        vanishes for in-plane directions (an in-plane variation keeps the state planar, so
        :math:`E_\\alpha` stays 0).  The constant-strain kernels skip the unrolled
        condensation (measured 0.60 against 0.90 ms per residual and 1.66 against 2.46 ms
        per tangent action at 20 x 20 ANCF).  For ``thickness_strain = 'enhanced'`` (the
        default) the constant-in-z :math:`\\beta` is not 0 on a planar state (it takes up
        the pointwise plane-stress misfit), but :math:`\\alpha` is, by the same symmetry, and
        its couplings :math:`E_\\alpha`, :math:`E_{\\alpha\\beta}` vanish exactly: the 2 x 2
        Newton of :func:`material.condensed_thickness_parameters` leaves :math:`\\alpha = 0`
        and takes :math:`\\beta` by :math:`E_\\beta/E_{\\beta\\beta}` steps.  So there the
        forms hold :math:`\\alpha = 0` and condense :math:`\\beta` alone by its scalar Newton
        (``IN_PLANE_BETA_ONLY``): the same :math:`\\beta`, residual and in-plane tangent to
        round-off, and the tangent action no longer differentiates the 2 x 2 iteration (at
        40 x 40: 8.4 against 10.7 ms per action, 3.7 against 4.5 ms per residual).  (Tried:
        the scalar Newton from the incompressible start :math:`(1+\\beta)J_0 = 1` in 3 steps,
        the same :math:`\\beta` to 3e-16 and 7.7 ms per action; but beyond a pull-in limit its
        Newton trials reached states whose tangent MUMPS could not factorize, where the
        start from 0 fails cleanly.)  The out-of-plane block,
        where the two differ, keeps the model's ``tangent_form`` (the inertia of
        ``kinematics.PlateSpace.frozen_negative_eigenvalues``).  Elsewhere: the model's
        own ``_R_ufl`` and ``residual_form``.  Compiled on first use.
        ``tests/test_subspace.py`` checks the identity on a planar state."""

        if subspace != "in_plane" or not self._enhanced:
            return self._R_ufl, self.residual_form
        beta_only = self._in_plane_beta_only()
        if beta_only is None and self.thickness_strain != "linear":
            return self._R_ufl, self.residual_form
        cached = getattr(self, "_in_plane_residual", None)
        if cached is None:
            if beta_only is not None:
                R = beta_only["R"]
            else:
                r0, d = self.space.fields
                W_el, W_es = self._constant_energy(r0, d, self.voltage / self.H)
                Pi = (W_el + self.indicator * W_es) * self._dx() - self._ext_ufl
                R = ufl.derivative(Pi, self.space.w, ufl.TestFunction(self.space.W))
            cached = self._in_plane_residual = (R, jit.form(R))
        return cached

    def _dx(self):
        return ufl.Measure("dx", domain=self.space.mesh,
                           metadata={"quadrature_degree": self.quadrature_degree})

    def _in_plane_beta_only(self) -> dict | None:
        """The UFL of the enhanced plate on the in-plane subspace with alpha held at 0 and
        beta condensed alone (:meth:`residual_forms`): ``R``, ``Pi``, ``W_es`` (the
        electrostatic density) and ``beta``, built on first use (nothing compiled); None
        where they do not apply (another thickness strain, one thickness point, or
        ``IN_PLANE_BETA_ONLY`` off)."""
        if not (self._enhanced and self.thickness_strain == "enhanced"
                and self.thickness_points > 1 and IN_PLANE_BETA_ONLY):
            return None
        cached = getattr(self, "_beta_only_ufl", None)
        if cached is None:
            import dolfinx.fem as fem

            r0, d = self.space.fields
            parts, total = self._thickness_densities(r0, d, self.indicator,
                                                     self.voltage / self.H)
            beta = material.condensed_thickness_parameter(
                lambda b: total(0.0, b), material.MEAN_THICKNESS_ITERATIONS)
            held = fem.Function(fem.functionspace(self.space.mesh, ("DG", 0)))
            W_el, W_es = parts(0.0, held)
            Pi = (W_el + self.indicator * W_es) * self._dx() - self._ext_ufl
            R = ufl.derivative(Pi, self.space.w, ufl.TestFunction(self.space.W))
            cached = self._beta_only_ufl = {
                **{k: ufl.replace(f, {held: beta})
                   for k, f in (("R", R), ("Pi", Pi), ("W_es", W_es))},
                "beta": beta, "det_F": _thickness_det_F(r0, d, 0.0, beta)}
        return cached

    def energy_ufl(self, subspace: str = "full"):
        """(UFL :math:`\\Pi`, UFL electrostatic density :math:`\\sum_g w_g\\Omega_e`) of the
        forms of :meth:`residual_forms` on ``subspace``: the beta-only ones of the enhanced
        plate on the in-plane subspace (equal there to round-off, and cheaper to
        differentiate: the design sensitivities), else the model's own."""
        beta_only = self._in_plane_beta_only() if subspace == "in_plane" else None
        if beta_only is None:
            return self._Pi_ufl, self._W_es_ufl
        return beta_only["Pi"], beta_only["W_es"]

    @property
    def energy_forms(self) -> dict:
        """The compiled energy forms (elastic, electric, external if edge loads), compiled on
        first use (a scene that never asks for its energies compiles none)."""

        if self._energy_forms is None:
            self._energy_forms = {k: jit.form(f) for k, f in self._energy_ufl.items()}
        return self._energy_forms

    @property
    def electrode_area_form(self):
        """The compiled form of the electrode area, compiled on first use."""

        if self._electrode_area_form is None:
            self._electrode_area_form = jit.form(self._area_ufl)
        return self._electrode_area_form

    def _point_force_vector(self):
        """Nodal force vector on Q for the point loads (at mesh vertices)."""
        im = self.space.Q.dofmap.index_map
        n_owned = im.size_local * self.space.Q.dofmap.index_map_bs
        vec = self.space.q.x.petsc_vec.duplicate()
        vec.set(0.0)
        arr = vec.getArray()
        for pt, force in self.point_loads:
            for comp in range(3):
                dofs = point_dofs(self.space, pt, "r", comp)
                if len(dofs) and dofs[0] < n_owned:
                    arr[dofs[0]] += force[comp]
        vec.setArray(arr)
        return vec

    def energies(self) -> dict[str, float]:
        """Elastic, electric (enthalpy) and external-work parts of :math:`\\Pi` at the current
        state."""
        import dolfinx.fem as fem

        comm = self.space.mesh.comm
        out = {k: comm.allreduce(fem.assemble_scalar(f)) for k, f in self.energy_forms.items()}
        fq = (self.point_force.dot(self.space.q.x.petsc_vec) - self._f_dot_q_ref) \
            * self.load_factor.value
        out["external"] = out.get("external", 0.0) - float(fq)
        out["total"] = out["elastic"] + out["electric"] + out["external"]
        return out

    def min_jacobian(self) -> float:
        """Smallest :math:`J = \\det F` of the current state over the material points of
        the forms (the in-plane quadrature points of ``quadrature_degree`` times the
        ``thickness_points`` points in z), over all processes.

        A non-finite value counts as :math:`-\\infty`.  One ``fem.Expression`` of
        :math:`\\det F(z)` with :math:`z` a constant (so it is compiled once for every
        thickness), evaluated on the owned cells for each thickness point.
        """
        import basix
        import dolfinx.fem as fem
        from mpi4py import MPI

        msh = self.space.mesh
        subspace = self.space.subspace
        if self._min_J_expr is None or self._min_J_expr[2] != subspace:
            z = fem.Constant(msh, 0.0)
            # on the in-plane subspace the beta-only forms' det F (alpha = 0 there): the
            # same values, cheaper
            beta_only = self._in_plane_beta_only() if subspace == "in_plane" else None
            J = (self._detF if beta_only is None else beta_only["det_F"])(z)
            pts, _ = basix.make_quadrature(msh.basix_cell(), self.quadrature_degree)
            self._min_J_expr = (fem.Expression(J, pts), z, subspace)
        expr, z, _ = self._min_J_expr
        n_cells = msh.topology.index_map(msh.topology.dim).size_local
        cells = np.arange(n_cells, dtype=np.int32)
        local = np.inf
        for zg, _ in kinematics.thickness_rule(self.H, self.thickness_points):
            z.value = zg
            vals = expr.eval(msh, cells) if n_cells else np.zeros(0)
            if vals.size:
                local = min(local, float(vals.min()) if np.isfinite(vals).all() else -np.inf)
        return float(msh.comm.allreduce(local, op=MPI.MIN))

    def electrode_area(self) -> float:
        """:math:`\\int_A H_s(\\varphi)\\, dA` [m^2]."""
        import dolfinx.fem as fem

        return self.space.mesh.comm.allreduce(fem.assemble_scalar(self.electrode_area_form))

    def set_cell_indicator(self, inside) -> None:
        """Sharp electrode (``electrode = "cells"``): the DG0 indicator
        :math:`\\alpha_H + (1 - \\alpha_H)\\chi` with :math:`\\chi \\in \\{0, 1\\}` per cell,
        from a callable ``inside(x, y) -> 0/1`` at the cell midpoints (the DG0
        interpolation points) or an array over the local cells (DOLFINx order)."""
        f = self.cell_indicator
        if callable(inside):
            f.interpolate(lambda x: np.asarray(inside(x[0], x[1]), dtype=float))
        else:
            f.x.array[: len(inside)] = np.asarray(inside, dtype=float)
            f.x.scatter_forward()
        floor = self.heaviside_floor
        f.x.array[:] = floor + (1 - floor) * f.x.array

    def set_level_set(self, values_at_vertices) -> None:
        """Set :math:`\\varphi` from a callable ``f(x, y) -> values`` on the design domain."""
        if self.electrode == "cells":  # sharp: its sign at the cell midpoints
            return self.set_cell_indicator(lambda x, y: values_at_vertices(x, y) > 0)
        if self.phi is None:
            raise ValueError("this model has a full electrode; no level set to set")
        self.phi.interpolate(lambda x: values_at_vertices(x[0], x[1]))


def point_dofs(space: kinematics.PlateSpace, point, field: str, comp: int,
               tol: float | None = None) -> np.ndarray:
    """Local indices in Q of ``field``/``comp`` at the mesh vertex at ``point`` (x, y).

    Empty on processes that do not own/ghost the vertex.  The caller checks (over all
    processes) that the point is a vertex; :func:`vertex_at` does that.
    """
    import dolfinx.mesh as dmesh

    msh = space.mesh
    h = tol if tol is not None else 1e-8 * _mesh_scale(msh)
    verts = dmesh.locate_entities(
        msh, 0, lambda x: np.hypot(x[0] - point[0], x[1] - point[1]) < h)
    return space.dofs(field, comp, 0, verts)


def vertex_at(msh, point) -> bool:
    """True if ``point`` is a vertex of the mesh (to 1e-8 of the mesh size), on any process."""
    import dolfinx.mesh as dmesh

    h = 1e-8 * _mesh_scale(msh)
    verts = dmesh.locate_entities(
        msh, 0, lambda x: np.hypot(x[0] - point[0], x[1] - point[1]) < h)
    return msh.comm.allreduce(len(verts)) > 0


def _mesh_scale(msh) -> float:
    x = msh.geometry.x
    local = np.ptp(x[:, :2], axis=0).max() if len(x) else 0.0
    from mpi4py import MPI
    return msh.comm.allreduce(local, op=MPI.MAX)
