"""Dielectric elastomer free energy, voltage-controlled form, in UFL.

The electrical enthalpy per unit reference volume is

.. math::  \\Omega(F; \\Phi, h_e) = W_m(F) - h_e\\, \\frac{\\varepsilon}{2} J\\,
           \\tilde E \\cdot C^{-1} \\tilde E, \\qquad \\tilde E = (0, 0, \\Phi/H),

with the electrode indicator :math:`h_e \\in [0, 1]` (``electrode.py``).  For the
through-thickness field, :math:`J\\,\\tilde E\\cdot C^{-1}\\tilde E = (\\Phi/H)^2
|a_1 \\times a_2|^2 / J` with :math:`a_\\alpha = F e_\\alpha` (since
:math:`J F^{-T} = \\operatorname{cof} F` and :math:`\\operatorname{cof}F\\, e_3 = a_1\\times a_2`),
which is how it is coded: no inverse, and the familiar "area stretch squared over J".
"""

from __future__ import annotations

import ufl

LAWS = ("logJ", "penalty", "incompressible")

PLANE_STRESS_ITERATIONS = 3
"""Newton iterations of :func:`plane_stress_stretch` (unrolled in UFL).  From the
incompressible start the error of :math:`s = \\ln\\lambda_3` is O(stress / bulk) and is
squared by each iteration (measured in tests/test_membrane.py: the normal stress left is
at round-off for the scenes' bulk ratios)."""


def neo_hookean(F, mu, bulk, law: str = "logJ"):
    """Compressible neo-Hookean strain energy :math:`W_m(F)` per reference volume.

    * ``logJ``: :math:`\\frac{\\mu}{2}(I_1 - 3) - \\mu \\ln J + \\frac{\\lambda}{2} (\\ln J)^2`
      (``bulk`` is the Lame constant :math:`\\lambda`);
    * ``penalty``: :math:`\\frac{\\mu}{2}(J^{-2/3} I_1 - 3) + \\frac{\\kappa}{2}(J - 1)^2`
      (``bulk`` is the penalty modulus :math:`\\kappa`);
    * ``incompressible``: :math:`\\frac{\\mu}{2}(I_1 - 3)`, for an F with
      :math:`\\det F = 1` built in (the membrane's :math:`\\lambda_3 = 1/j`; ``bulk`` unused).
    """
    C = F.T * F
    return neo_hookean_invariants(ufl.tr(C), ufl.det(F), mu, bulk, law)


def neo_hookean_invariants(I1, J, mu, bulk, law: str = "logJ"):
    """:func:`neo_hookean` as a function of :math:`I_1 = \\operatorname{tr} C` and
    :math:`J = \\det F`."""
    if law == "logJ":
        return mu / 2 * (I1 - 3) - mu * ufl.ln(J) + bulk / 2 * ufl.ln(J) ** 2
    if law == "penalty":
        return mu / 2 * (J ** (-2.0 / 3.0) * I1 - 3) + bulk / 2 * (J - 1) ** 2
    if law == "incompressible":  # only with J = 1 built into F (the membrane)
        return mu / 2 * (I1 - 3)
    raise ValueError(f"unknown compressibility law '{law}' (expected one of {LAWS})")


def electrostatic_enthalpy(F, eps, e_nominal):
    """The electrostatic enthalpy density
    :math:`-\\frac{\\varepsilon}{2} J\\,\\tilde E\\cdot C^{-1}\\tilde E`,
    :math:`\\tilde E = e\\, e_3`.

    ``e_nominal`` is :math:`\\Phi/H` [V/m].  Equals :math:`-\\frac{\\varepsilon}{2} e^2
    |F e_1 \\times F e_2|^2 / \\det F`.
    """
    a1 = ufl.as_vector([F[i, 0] for i in range(3)])
    a2 = ufl.as_vector([F[i, 1] for i in range(3)])
    n = ufl.cross(a1, a2)
    return electrostatic_enthalpy_invariants(ufl.dot(n, n), ufl.det(F), eps, e_nominal)


def electrostatic_enthalpy_invariants(area2, J, eps, e_nominal):
    """:func:`electrostatic_enthalpy` as a function of :math:`|F e_1 \\times F e_2|^2` and
    :math:`J`: :math:`-\\frac{\\varepsilon}{2} e^2\\, \\mathrm{area2} / J`."""
    return -eps / 2 * e_nominal**2 * area2 / J


def lame_from_young(E: float, nu: float) -> tuple[float, float]:
    """Shear modulus and Lame constant :math:`(\\mu, \\lambda)` from Young's modulus and Poisson."""
    return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))


def plane_stress_stretch(omega, j, law: str, iterations: int = PLANE_STRESS_ITERATIONS):
    """The thickness stretch :math:`\\lambda_3` of plane stress, as a UFL expression.

    ``omega(lam3)`` is the energy density :math:`\\Omega(a, \\lambda_3)` at the current
    in-plane metric (elastic plus electrostatic enthalpy; written in the invariants
    :math:`I_1 = \\operatorname{tr} a + \\lambda_3^2`, :math:`J = \\lambda_3 j`, so that the
    unrolled iterations are small scalar expressions), ``j`` the area stretch.
    ``incompressible``: :math:`\\lambda_3 = 1/j` (:math:`J = 1`).  Otherwise the root of
    the zero normal-stress condition :math:`g(s) = \\partial\\Omega/\\partial s = \\lambda_3
    \\partial\\Omega/\\partial\\lambda_3 = 0`, :math:`s = \\ln\\lambda_3`, by ``iterations``
    Newton steps :math:`s_{k+1} = s_k - g(s_k)/g'(s_k)` from :math:`s_0 = -\\ln j`, unrolled
    in UFL (:math:`g, g'` by ``ufl.diff``), so the condensed energy
    :math:`\\Omega(a, \\lambda_3(a))` stays one UFL expression whose ``ufl.derivative`` is
    exact.  The derivation and the error: docs/model.md (membrane).
    """
    if law == "incompressible":
        return 1 / j
    s = -ufl.ln(j)
    for _ in range(iterations):
        sv = ufl.variable(s)
        g = ufl.diff(omega(ufl.exp(sv)), sv)
        s = s - g / ufl.diff(g, sv)
    return ufl.exp(s)


THICKNESS_STRAIN_ITERATIONS = 3
"""Newton iterations of :func:`condensed_thickness_parameter` (unrolled in UFL).  The
energy is nearly quadratic in :math:`z\\alpha` (a strain of the order of the bending
strain), so from :math:`\\alpha_0 = 0` the error is squared by each step; measured in
tests/test_locking.py: the stationarity residual left is at round-off."""


def condensed_thickness_parameter(energy, iterations: int = THICKNESS_STRAIN_ITERATIONS):
    """The enhanced thickness-strain parameter :math:`\\alpha` condensed at a point, as a UFL
    expression.

    ``energy(alpha)`` is the thickness-integrated density :math:`E(\\alpha) = \\sum_g w_g
    [W_m + h_e \\Omega_e](F(z_g; \\alpha))` at the current mid-surface state
    (``kinematics.enhanced_deformation_gradient``).  :math:`\\alpha` is the root of
    :math:`E'(\\alpha) = \\sum_g w_g z_g\\, \\partial\\Psi/\\partial t\\,|_{t = 1 + z_g \\alpha}
    = 0` (the first thickness moment of the transverse normal stress vanishes), by
    ``iterations`` Newton steps :math:`\\alpha_{k+1} = \\alpha_k - E'(\\alpha_k)/E''(\\alpha_k)`
    from :math:`\\alpha_0 = 0`, unrolled (:math:`E', E''` by ``ufl.diff``), so that the
    condensed energy :math:`E(\\alpha(q))` is one UFL expression whose ``ufl.derivative`` is
    exact; at the root its residual is :math:`\\partial E/\\partial q` and its tangent the
    static condensation :math:`E_{qq} - E_{q\\alpha} E_{\\alpha\\alpha}^{-1} E_{\\alpha q}`
    (docs/model.md, plate).  A state symmetric in z has :math:`E'(0) = 0`, so
    :math:`\\alpha = 0` exactly.  Needs at least two thickness points (with one,
    :math:`z_g = 0` and :math:`E'' = 0`)."""
    alpha = 0.0
    for _ in range(iterations):
        av = ufl.variable(ufl.as_ufl(alpha))
        g = ufl.diff(energy(av), av)
        alpha = alpha - g / ufl.diff(g, av)
    return alpha


MEAN_THICKNESS_ITERATIONS = 4
"""Newton iterations of :func:`condensed_thickness_parameters` (and of beta alone),
unrolled in UFL.  The constant-in-z parameter beta starts from the pointwise misfit of the
director's thickness stretch (up to a few per cent at high fields) against a stiffness of
the order of the bulk modulus, so it needs one step more than alpha: measured on the
planar DEA at kappa/mu = 1e5, 11.5 kV (4 x 4), the stationarity residual left is
4e-7 mu H after 3 steps and at round-off after 4 (docs/model.md)."""


def condensed_thickness_parameters(energy, iterations: int = MEAN_THICKNESS_ITERATIONS):
    """The two enhanced thickness-strain parameters :math:`(\\alpha, \\beta)` condensed at
    a point, as UFL expressions: ``energy(alpha, beta)`` is the thickness-integrated
    density at the thickness stretch :math:`t(z) = 1 + \\beta + z\\alpha`; Newton steps
    :math:`p_{k+1} = p_k - E_{pp}^{-1} E_p` from :math:`p_0 = 0`, unrolled (the 2 x 2
    Hessian inverted in closed form).  See :func:`condensed_thickness_parameter`."""
    alpha, beta = 0.0, 0.0
    for _ in range(iterations):
        av, bv = ufl.variable(ufl.as_ufl(alpha)), ufl.variable(ufl.as_ufl(beta))
        E = energy(av, bv)
        Ea, Eb = ufl.diff(E, av), ufl.diff(E, bv)
        Eaa, Eab, Ebb = ufl.diff(Ea, av), ufl.diff(Ea, bv), ufl.diff(Eb, bv)
        det = Eaa * Ebb - Eab * Eab
        alpha = alpha - (Ebb * Ea - Eab * Eb) / det
        beta = beta - (Eaa * Eb - Eab * Ea) / det
    return alpha, beta
