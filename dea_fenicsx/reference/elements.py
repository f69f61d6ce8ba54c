r"""Element level of the reference solver: the ACM (Mikkola-Shabana) shape functions,
the kinematic operators of one element and the hand-derived material response.

NumPy only, no problem or mesh state (the model is described in
:mod:`dea_fenicsx.reference.solver`, which re-exports these functions).
"""
from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------------
# Shape functions
# ---------------------------------------------------------------------------
_CORNERS = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
# exponents (p, s) of the monomials xi^p eta^s spanning the ACM space
_ACM_EXPONENTS = np.array([(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2),
                           (3, 0), (2, 1), (1, 2), (0, 3), (3, 1), (1, 3)])


def _monomials(xi, eta, dxi=0, deta=0):
    """Monomials xi^p eta^s (or their d^dxi/dxi d^deta/deta derivative), (..., 12)."""
    xi = np.asarray(xi, dtype=float)[..., None]
    eta = np.asarray(eta, dtype=float)[..., None]
    p = _ACM_EXPONENTS[:, 0]
    s = _ACM_EXPONENTS[:, 1]

    def factor(x, n, k):
        c = np.ones_like(n, dtype=float)
        for j in range(k):
            c = c * (n - j)
        e = np.maximum(n - k, 0)
        return c * np.where(n - k >= 0, x ** e, 0.0)

    return factor(xi, p, dxi) * factor(eta, s, deta)


def _acm_coefficients() -> np.ndarray:
    """Monomial coefficients of the 12 ACM functions, shape (12 monomials, 12 functions).

    Built from the DOF (Vandermonde) matrix V[dof, monomial] with dofs ordered
    per corner k = 0..3 as (value, d/dxi, d/deta); the basis is V^{-1}, so that
    each function has exactly one unit DOF (Kronecker property).
    """
    V = np.empty((12, 12))
    for k, (x, y) in enumerate(_CORNERS):
        V[3 * k + 0] = _monomials(x, y)
        V[3 * k + 1] = _monomials(x, y, dxi=1)
        V[3 * k + 2] = _monomials(x, y, deta=1)
    return np.linalg.inv(V)


_ACM_COEFF = _acm_coefficients()


def shape_functions(xi, eta):
    """ACM (in-plane Mikkola-Shabana) shape functions on the unit parametric square.

    Returns ``(N, dN_dxi, dN_deta)``, each of shape ``xi.shape + (12,)``.  The
    function index is ``3*k + j`` for corner k (CCW: (0,0), (1,0), (1,1),
    (0,1)) and DOF j = 0: value, 1: d/dxi, 2: d/deta.
    """
    C = _ACM_COEFF
    N = _monomials(xi, eta) @ C
    Nx = _monomials(xi, eta, dxi=1) @ C
    Ne = _monomials(xi, eta, deta=1) @ C
    return N, Nx, Ne


def bilinear_shape_functions(xi, eta):
    """Bilinear functions on the unit square: ``(N, dN_dxi, dN_deta)``, (..., 4)."""
    xi = np.asarray(xi, dtype=float)
    eta = np.asarray(eta, dtype=float)
    N = np.stack([(1 - xi) * (1 - eta), xi * (1 - eta), xi * eta, (1 - xi) * eta], -1)
    Nx = np.stack([-(1 - eta), (1 - eta), eta, -eta], -1)
    Ne = np.stack([-(1 - xi), -xi, xi, 1 - xi], -1)
    return N, Nx, Ne


def _gauss_01(n):
    x, w = np.polynomial.legendre.leggauss(int(n))
    return 0.5 * (x + 1.0), 0.5 * w


def smoothed_heaviside(phi, width, floor=0.0):
    """H_s(phi): floor for phi < -width, 1 for phi > width, cubic blend between."""
    phi = np.asarray(phi, dtype=float)
    t = phi / width
    mid = 0.75 * (1.0 - floor) * (t - t ** 3 / 3.0) + 0.5 * (1.0 + floor)
    return np.where(phi < -width, floor, np.where(phi > width, 1.0, mid))


def element_kinematics(xe, xi, eta, z):
    """Kinematic operators of one element at in-plane points (xi, eta) (G,) and z (Z,).

    Parameters
    ----------
    xe : (4, 2) vertex coordinates of the cell.
    xi, eta : (G,) parametric points.  z : (Z,) thickness coordinates.

    Returns
    -------
    B : (G, Z, 16, 3) with F_{iJ} = sum_A e_{Ai} B_{AJ} (A = 4*vertex + field).
    S0 : (G, 16) mid-plane interpolation, r0 = sum_A S0_A e_A.
    detJ : (G,) determinant of the bilinear geometry Jacobian.
    N4 : (G, 4) bilinear functions (for the level set).
    """
    xe = np.asarray(xe, dtype=float)
    xi = np.atleast_1d(np.asarray(xi, dtype=float))
    eta = np.atleast_1d(np.asarray(eta, dtype=float))
    z = np.atleast_1d(np.asarray(z, dtype=float))
    G = xi.size
    # geometry Jacobians: J[g, i, alpha] = dx_i/dxi_alpha
    N4, N4x, N4e = bilinear_shape_functions(xi, eta)
    dN4 = np.stack([N4x, N4e], -1)                        # (G, 4, 2)
    Jg = np.einsum("ai,gaj->gij", xe, dN4)                # (G, 2, 2)
    detJ = np.linalg.det(Jg)
    Jinv = np.linalg.inv(Jg)                              # Jinv[g, alpha, beta]
    # corner Jacobians
    _, c4x, c4e = bilinear_shape_functions(_CORNERS[:, 0], _CORNERS[:, 1])
    Jk = np.einsum("ai,kaj->kij", xe, np.stack([c4x, c4e], -1))   # (4, 2, 2)
    # transformation from the 16 nodal vectors to the 12 parametric ACM DOFs
    T = np.zeros((12, 16))
    for k in range(4):
        T[3 * k + 0, 4 * k + 0] = 1.0
        # dr/dxi_j at corner k = r_x J_k[0, j] + r_y J_k[1, j]
        for j in range(2):
            T[3 * k + 1 + j, 4 * k + 1] = Jk[k, 0, j]
            T[3 * k + 1 + j, 4 * k + 2] = Jk[k, 1, j]
    Nh, Nhx, Nhe = shape_functions(xi, eta)               # (G, 12)
    S0 = Nh @ T                                           # (G, 16)
    dS0 = np.stack([Nhx @ T, Nhe @ T], -1)                # (G, 16, 2) parametric
    dS0_dx = np.einsum("gAa,gab->gAb", dS0, Jinv)         # physical
    D = np.zeros((G, 16))
    D[:, 3::4] = N4
    dD = np.zeros((G, 16, 2))
    dD[:, 3::4, :] = dN4
    dD_dx = np.einsum("gAa,gab->gAb", dD, Jinv)
    B = np.empty((G, z.size, 16, 3))
    B[..., :2] = dS0_dx[:, None] + z[None, :, None, None] * dD_dx[:, None]
    B[..., 2] = D[:, None, :]
    return B, S0, detJ, N4


# ---------------------------------------------------------------------------
# Material law
# ---------------------------------------------------------------------------
def material_response(F, *, law, mu, lam=0.0, kappa=0.0, eps=0.0,
                      efield=(0.0, 0.0, 0.0), indicator=1.0, order=2):
    r"""Energy density Psi(F), first Piola stress P = dPsi/dF and tangent A = d^2Psi/dFdF.

    F has shape (..., 3, 3); returns psi (...,), P (..., 3, 3) and (for
    order=2) A (..., 3, 3, 3, 3) with A[..., i, J, k, L] = d^2 Psi/dF_iJ dF_kL.

    Notation: G = F^{-T} (G_iJ = (F^{-1})_Ji), J = det F, I1 = tr C = F:F,
    C^{-1} = F^{-1} F^{-T}.  Basic derivatives used throughout:
        dJ/dF_kL   = J G_kL
        dI1/dF_kL  = 2 F_kL
        dG_iJ/dF_kL = -G_iL G_kJ
        d ln J / dF = G

    "logJ":  W = mu/2 (I1 - 3) - mu ln J + lam/2 (ln J)^2
        P = mu F + (lam ln J - mu) G
        A = mu d_ik d_JL + lam G_iJ G_kL - (lam ln J - mu) G_iL G_kJ

    "penalty": W = mu/2 (a I1 - 3) + kappa/2 (J - 1)^2,  a = J^{-2/3}
        (da/dF = -2/3 a G)
        P = mu a (F - I1/3 G) + kappa (J^2 - J) G
        A = mu a [ d_ik d_JL - 2/3 (F_iJ G_kL + G_iJ F_kL)
                   + 2/9 I1 G_iJ G_kL + I1/3 G_iL G_kJ ]
            + kappa (2 J^2 - J) G_iJ G_kL - kappa (J^2 - J) G_iL G_kJ

    Electric enthalpy: Psi_e = c J |e|^2, c = -h eps/2, e = G E (true field,
    E the nominal field), so that |e|^2 = E.C^{-1}E.  With m = F^{-1} e
    (m_J = G_aJ e_a), de_a/dF_kL = -e_k G_aL, dm_J/dF_kL = -G_kJ m_L - e_k Cinv_JL,
    d|e|^2/dF_kL = -2 e_k m_L:
        P_e = c J ( |e|^2 G - 2 e (x) m )
        A_e = c J [ |e|^2 (G_iJ G_kL - G_iL G_kJ)
                    - 2 (e_i m_J G_kL + G_iJ e_k m_L)
                    + 2 (e_k m_J G_iL + e_i m_L G_kJ)
                    + 2 e_i e_k Cinv_JL ]
    (both symmetric under (iJ) <-> (kL)).  Non-positive J gives NaN.
    """
    F = np.asarray(F, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        Jd = np.linalg.det(F)
        Finv = np.linalg.inv(F)
        G = np.swapaxes(Finv, -1, -2)
        I1 = np.einsum("...iJ,...iJ->...", F, F)
        eye = np.eye(3)
        dd = np.einsum("ik,JL->iJkL", eye, eye)
        GG = np.einsum("...iJ,...kL->...iJkL", G, G)       # G_iJ G_kL
        GGx = np.einsum("...iL,...kJ->...iJkL", G, G)      # G_iL G_kJ
        bad = ~(Jd > 0)
        Jp = np.where(bad, np.nan, Jd)
        if law == "logJ":
            lnJ = np.log(Jp)
            psi = 0.5 * mu * (I1 - 3.0) - mu * lnJ + 0.5 * lam * lnJ ** 2
            b = lam * lnJ - mu
            P = mu * F + b[..., None, None] * G
            if order >= 2:
                A = mu * dd + lam * GG - b[..., None, None, None, None] * GGx
        elif law == "penalty":
            a = Jp ** (-2.0 / 3.0)
            psi = 0.5 * mu * (a * I1 - 3.0) + 0.5 * kappa * (Jp - 1.0) ** 2
            P = (mu * a)[..., None, None] * (F - (I1 / 3.0)[..., None, None] * G) \
                + (kappa * (Jp ** 2 - Jp))[..., None, None] * G
            if order >= 2:
                FG = np.einsum("...iJ,...kL->...iJkL", F, G)
                GF = np.einsum("...iJ,...kL->...iJkL", G, F)
                def x4(s):
                    return s[..., None, None, None, None]

                A = x4(mu * a) * (dd - (2.0 / 3.0) * (FG + GF)
                                  + x4(2.0 / 9.0 * I1) * GG + x4(I1 / 3.0) * GGx) \
                    + x4(kappa * (2 * Jp ** 2 - Jp)) * GG - x4(kappa * (Jp ** 2 - Jp)) * GGx
        else:
            raise ValueError(f"unknown law {law!r}")

        E = np.asarray(efield, dtype=float)
        c = -0.5 * eps * np.asarray(indicator, dtype=float) * np.ones_like(Jd)
        if eps != 0.0 and np.any(E != 0.0) and np.any(c != 0.0):
            e = np.einsum("...aB,B->...a", G, E)
            m = np.einsum("...Ja,...a->...J", Finv, e)
            s = np.einsum("...a,...a->...", e, e)
            cJ = c * Jp
            psi = psi + cJ * s
            P = P + cJ[..., None, None] * (s[..., None, None] * G
                                           - 2.0 * np.einsum("...i,...J->...iJ", e, m))
            if order >= 2:
                Cinv = np.einsum("...Ja,...La->...JL", Finv, Finv)
                em = np.einsum("...i,...J->...iJ", e, m)
                t = (s[..., None, None, None, None] * (GG - GGx)
                     - 2.0 * (np.einsum("...iJ,...kL->...iJkL", em, G)
                              + np.einsum("...iJ,...kL->...iJkL", G, em))
                     + 2.0 * (np.einsum("...kJ,...iL->...iJkL", em, G)
                              + np.einsum("...iL,...kJ->...iJkL", em, G))
                     + 2.0 * np.einsum("...i,...k,...JL->...iJkL", e, e, Cinv))
                A = A + cJ[..., None, None, None, None] * t
    if order >= 2:
        return psi, P, A
    return psi, P


# ---------------------------------------------------------------------------
# Enhanced (linear) transverse normal strain
# ---------------------------------------------------------------------------
THICKNESS_TOL = 1e-13
"""Local Newton of :func:`condense_thickness_parameter` stops once the strain increment
:math:`\\max_z |\\delta\\beta + z\\,\\delta\\alpha|` is below this (it converges quadratically,
so the stationarity left is ~ its square); the response is then evaluated at the last
iterate."""


def condense_thickness_parameter(F0, z, W, response, mean=False, stab=0.0, linear=True,
                                 max_iter=50):
    r"""The enhanced thickness-strain parameters at each in-plane point, by a local Newton
    iteration to full convergence, and the material response there.

    F(z; p) = F0(z) diag(1, 1, t) (the director column scaled) with t = 1 + z alpha
    (``mean`` False: p = (alpha,)) or t = 1 + beta + z alpha (``mean`` True: p = (alpha,
    beta), the energy plus the stabilization stab beta^2 / 2 per unit volume; ``linear``
    False: p = (beta,), t = 1 + beta, for a single point z = 0 where alpha does nothing).  With
    c_alpha = z, c_beta = 1 (dt/dp_j) and d = F0 e_3 the director, p makes
    E(p) = sum_z W_z [Psi(F(z; p)) + stab beta^2 / 2] stationary:
        E_j  = sum_z W_z c_j P_{i2} d_i        (+ stab beta sum_z W_z for j = beta)
        E_jl = sum_z W_z c_j c_l d_i A_{i2k2} d_k   (+ stab sum_z W_z for j = l = beta)
    (dF_{iJ}/dp_j = c_j d_i delta_{J2}, t is linear in p).

    Parameters: F0 (..., Z, 3, 3); z (Z,); W (..., Z) weights; ``response(F)`` returns
    (psi, P, A) of :func:`material_response` (order 2).

    Returns (p (..., n), t (..., Z), psi, P, A, E_pp (..., n, n)) at the converged p
    (n = 1 or 2; psi without the stabilization); NaN everywhere if the iteration does not
    converge in ``max_iter`` steps or meets a non-finite state (which the callers treat as
    an inadmissible state).
    """
    z = np.asarray(z, dtype=float)
    d = F0[..., :, 2]
    c = np.stack(([z] if linear else []) + ([np.ones_like(z)] if mean else []))  # dt/dp_j
    n, jb = len(c), len(c) - 1                                # jb: the index of beta
    p = np.zeros(F0.shape[:-3] + (n,))
    Wsum = W.sum(axis=-1)
    done = False
    for _ in range(max_iter + 1):
        t = 1.0 + np.einsum("...j,jz->...z", p, c)
        F = F0.copy()
        F[..., :, 2] *= t[..., None]
        psi, P, A = response(F)
        dAd = np.einsum("...zi,...zik,...zk->...z", d, A[..., :, 2, :, 2], d)
        Epp = np.einsum("...z,jz,lz,...z->...jl", W, c, c, dAd)
        if mean:
            Epp[..., jb, jb] += stab * Wsum
        if done:
            return p, t, psi, P, A, Epp
        Ep = np.einsum("...z,jz,...zi,...zi->...j", W, c, P[..., :, 2], d)
        if mean:
            Ep[..., jb] += stab * p[..., jb] * Wsum
        with np.errstate(all="ignore"):
            step = np.linalg.solve(Epp, Ep[..., None])[..., 0] if n == 2 else Ep / Epp[..., 0]
        p = p - step
        if not np.all(np.isfinite(step)):
            break
        dt = np.abs(np.einsum("...j,jz->...z", step, c))
        done = bool(np.max(dt, initial=0.0) <= THICKNESS_TOL)
    nan = np.full_like(p, np.nan)
    return nan, np.full(t.shape, np.nan), np.full(psi.shape, np.nan), \
        np.full(P.shape, np.nan), np.full(A.shape, np.nan), np.full(Epp.shape, np.nan)
