"""Rigid-link kinematics of the spatial RSSR four-bar of Case 2 (SI units: m, rad, s).

The RSSR mechanism (revolute-spherical-spherical-revolute) consists of

* a crank ``A0 -> A`` of length :math:`l_1` turning about the ground revolute axis
  :math:`a_1` through :math:`A_0`, driven by a prescribed angle :math:`\\theta_1(t)`;
* a rocker ``B0 -> B`` of length :math:`l_3` turning about the ground axis :math:`a_2`
  through :math:`B_0` (angle :math:`\\theta_3`, the output);
* a coupler ``A -> B`` of length :math:`l_2` joined to crank and rocker by spherical
  joints (in the paper: the dielectric-elastomer plate).

Tip positions (with :math:`f_1 = a_1 \\times e_1`, :math:`f_3 = a_2 \\times e_3`)::

    A(th1) = A0 + l1 (cos th1 e1 + sin th1 f1)
    B(th3) = B0 + l3 (cos th3 e3 + sin th3 f3)

Closure and its closed-form solution
------------------------------------
With :math:`d(\\theta_1) = B_0 - A(\\theta_1)` the closure :math:`|B - A|^2 = l_2^2` reads
:math:`|d|^2 + l_3^2 + 2 l_3 (\\cos\\theta_3\\, d\\cdot e_3 + \\sin\\theta_3\\, d\\cdot f_3)
= l_2^2`, i.e.::

    P cos th3 + Q sin th3 + R = 0,
    P = 2 l3 d.e3,   Q = 2 l3 d.f3,   R = |d|^2 + l3^2 - l2^2.

With :math:`\\rho = \\sqrt{P^2 + Q^2}` and :math:`\\varphi = \\operatorname{atan2}(Q, P)`
this is :math:`\\rho \\cos(\\theta_3 - \\varphi) = -R`, so::

    th3 = atan2(Q, P) + branch * arccos(-R / rho),    branch = +1 or -1,

which exists iff :math:`|R| \\le \\rho` (and :math:`\\rho > 0`).  The two branches are
the two assembly modes; they merge at :math:`|R| = \\rho`, a singular (dead-centre)
position at which the crank cannot drive the mechanism on.  The rigid closure Jacobian
:math:`\\partial_{\\theta_3}|B-A|^2 = Q\\cos\\theta_3 - P\\sin\\theta_3
= \\pm\\rho\\sqrt{1 - (R/\\rho)^2}` vanishes exactly there, so

    margin = 1 - |R| / rho   (in [0, 1])

measures the distance from a singular position; :meth:`RSSR.transmission_sine` gives
the spatial transmission quality :math:`\\sin\\mu = |(B - A)\\cdot t_3| / l_2`
(:math:`t_3` the unit tangent of the rocker-tip circle), which for a planar linkage is
the sine of the classic transmission angle.

Coupling to the ANCF plate
--------------------------
:class:`QuasiStaticRSSR` implements the quasi-static mechanism by *elimination* (the joint
positions prescribed on the plate nodes, the rocker angle from the rocker's moment
equilibrium).  Planned for dynamics, ESL and adjoints, with every constraint inside one
Newton system:
*Unknowns.* Plate coordinates :math:`q` (ANCF: ``[r, r_x, r_y, r_z]`` per node), the
rocker angle :math:`\\theta_3` (one extra scalar with the rocker's rotational inertia
:math:`J_3` about :math:`a_2`), and Lagrange multipliers :math:`\\lambda_A, \\lambda_B
\\in R^3` and :math:`\\lambda_s \\in R`.  The crank angle is *prescribed*
(:meth:`RSSR.crank_angle`), so :math:`A(t)` is a known point.

*Spherical joints (exact).* With the nodes ``nA``, ``nB`` at the mid-points of the short
edges (18 elements across, so node 9 of each short edge exists)::

    g_A = r(q, nA) - A(th1(t))  = 0     (3 rows, linear in q)
    g_B = r(q, nB) - B(th3)     = 0     (3 rows, G column for th3: -dB/dth3 = -l3 t3)

No rotation is transferred, which is exactly the spherical joint.

*Idle spin.* An SS coupler can spin freely about the line AB.  Because both joints are
on the plate centre line, this spin is a rigid rotation of the finite-width plate about
AB with zero elastic energy: the static (ESL) stiffness is singular.  Choice: one scalar
constraint on the width direction at the centre node ``nP`` (also on line AB)::

    g_s = n_ref(t) . r_y(q, nP) = 0,
    u = (B - A)/l2  (rigid kinematics),  w_ref = unit(e_Z x u),  n_ref = u x w_ref,

i.e. the plate's transverse material line through P stays horizontal (w_ref is the
horizontal direction normal to AB; requires u not vertical, true for DEFAULT_RSSR where
|u_z| < 0.42).  It is linear in q (``r_y`` is a nodal coordinate), its reaction is a pure
moment about AB, and it does not move P (P is on the spin axis), so it does not bias
the Z-displacement objective.  Its derivative along the spin mode is
:math:`(u \\times r_y)\\cdot n_{ref} = 1 \\ne 0` at :math:`r_y = w_{ref}`, so it removes
exactly that mode.

*Newton system.* Per Newton step (statics; in dynamics K -> K_eff of the integrator, and
the th3 row gets :math:`J_3 \\ddot\\theta_3`)::

    [ K    G^T ] [dx]   [ -(f_int - f_ext) - G^T lam ]
    [ G    0   ] [dl] = [ -g                         ],     x = (q, th3), lam = (lam_A, lam_B, lam_s),

with G = dg/dx (7 rows).  The saddle-point matrix is non-singular iff G has full row
rank and K is positive definite on ker G.  Full rank: the 7 rows act on distinct nodal
coordinates.  ker G: the two point constraints remove all rigid plate motions except
the spin about AB, g_s removes the spin, and with th1 prescribed the rigid mechanism is
locked (th3 is fixed by the closure) as long as the closure Jacobian
:math:`\\pm\\rho\\sqrt{1-(R/\\rho)^2} \\ne 0`, i.e. ``margin > 0`` -- which is why the default
geometry is checked to stay away from singular positions.  The remaining modes of
ker G are elastic, on which the (pre-stretch-stable) plate tangent is positive definite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

_TOL = 1e-9  # tolerance for unit length / orthogonality checks (dimensionless)


def _vec3(name: str, value) -> tuple[float, float, float]:
    """Return ``value`` as a tuple of three finite floats, or raise ValueError."""
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


class RockerHistory(NamedTuple):
    """Rigid kinematics sampled at ``times`` (all arrays of the same length).

    Attributes:
        times: Times t [s].
        theta1: Crank angles θ1(t) [rad].
        theta3: Rocker angles θ3(t) [rad], continuous (unwrapped) along one branch.
        margin: Singularity margin 1 − |R|/sqrt(P² + Q²) at each time [-].
    """

    times: np.ndarray
    theta1: np.ndarray
    theta3: np.ndarray
    margin: np.ndarray


@dataclass(frozen=True)
class RSSR:
    """Spatial RSSR four-bar with rigid links (the coupler's rigid-body skeleton).

    Vectors are stored as tuples (hashable, immutable); the array-valued properties
    ``A0_``, ``a1_``, ... return NumPy copies.

    Attributes:
        A0: Crank ground pivot [m].
        a1: Unit crank revolute axis.
        e1: Unit crank reference direction, normal to ``a1`` (θ1 = 0 points along it).
        l1: Crank length |A − A0| [m], > 0.
        B0: Rocker ground pivot [m].
        a2: Unit rocker revolute axis.
        e3: Unit rocker reference direction, normal to ``a2`` (θ3 = 0 points along it).
        l3: Rocker length |B − B0| [m], > 0.
        l2: Coupler length |B − A| between the spherical joints [m], > 0.
        theta10: Crank angle at t = 0 [rad].
        omega: Steady crank speed ω [rad/s].
        ramp_time: Smooth-start duration T_r [s] (0: constant speed from t = 0).
        branch: Default assembly mode, +1 or −1.
    """

    A0: tuple
    a1: tuple
    e1: tuple
    l1: float
    B0: tuple
    a2: tuple
    e3: tuple
    l3: float
    l2: float
    theta10: float = 0.0
    omega: float = 2.0 * math.pi
    ramp_time: float = 0.0
    branch: int = 1

    def __post_init__(self):
        for name in ("A0", "a1", "e1", "B0", "a2", "e3"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        for name in ("l1", "l2", "l3"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"link length {name} must be a positive finite number [m], got {val!r}")
            object.__setattr__(self, name, float(val))
        for axis, ref in (("a1", "e1"), ("a2", "e3")):
            a, e = np.array(getattr(self, axis)), np.array(getattr(self, ref))
            for name, v in ((axis, a), (ref, e)):
                if abs(np.linalg.norm(v) - 1.0) > _TOL:
                    raise ValueError(f"{name} must be a unit vector, |{name}| = {np.linalg.norm(v)!r}")
            if abs(a @ e) > _TOL:
                raise ValueError(f"{ref} must be normal to {axis}, {axis}.{ref} = {a @ e!r}")
        for name in ("theta10", "omega", "ramp_time"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val)):
                raise ValueError(f"{name} must be a finite number, got {val!r}")
            object.__setattr__(self, name, float(val))
        if self.ramp_time < 0:
            raise ValueError(f"ramp_time must be >= 0 [s], got {self.ramp_time!r}")
        _check_branch(self.branch)

    # ---- frames ---------------------------------------------------------------------
    @property
    def f1(self) -> np.ndarray:
        """Second crank-plane direction f1 = a1 × e1 (unit)."""
        return np.cross(self.a1, self.e1)

    @property
    def f3(self) -> np.ndarray:
        """Second rocker-plane direction f3 = a2 × e3 (unit)."""
        return np.cross(self.a2, self.e3)

    # ---- crank law ------------------------------------------------------------------
    def crank_angle(self, t):
        """Prescribed crank angle θ1(t) [rad].

        ASSUMPTION (Table 1 of the paper is lost): constant speed after a C2 smooth start,

            θ1 = θ10 + (ω/2) (t − (T_r/π) sin(π t/T_r))   for 0 <= t < T_r,
            θ1 = θ10 + ω (t − T_r/2)                       for t >= T_r,

        so θ̇1 = (ω/2)(1 − cos(π t/T_r)) rises from 0 to ω with zero angular acceleration
        at both ends of the ramp.  With ``ramp_time = 0`` this is θ1 = θ10 + ω t.
        Negative t is treated like t (constant-speed formula) when T_r = 0.

        Args:
            t: Time(s) [s], scalar or array.

        Returns:
            θ1 with the shape of ``t``.
        """
        t = np.asarray(t, dtype=float)
        w, tr = self.omega, self.ramp_time
        if tr == 0.0:
            th = self.theta10 + w * t
        else:
            ramp = 0.5 * w * (t - tr / math.pi * np.sin(math.pi * t / tr))
            th = self.theta10 + np.where(t < tr, ramp, w * (t - 0.5 * tr))
        return th if th.ndim else float(th)

    def crank_rate(self, t):
        """Crank speed θ̇1(t) [rad/s], the time derivative of :meth:`crank_angle`."""
        t = np.asarray(t, dtype=float)
        w, tr = self.omega, self.ramp_time
        if tr == 0.0:
            r = np.full_like(t, w)
        else:
            r = np.where(t < tr, 0.5 * w * (1.0 - np.cos(math.pi * t / tr)), w)
        return r if r.ndim else float(r)

    # ---- link tips ------------------------------------------------------------------
    def crank_tip(self, theta1) -> np.ndarray:
        """A(θ1) = A0 + l1 (cos θ1 e1 + sin θ1 f1) [m]; shape (..., 3)."""
        th = np.asarray(theta1, dtype=float)[..., None]
        return np.array(self.A0) + self.l1 * (np.cos(th) * np.array(self.e1) + np.sin(th) * self.f1)

    def rocker_tip(self, theta3) -> np.ndarray:
        """B(θ3) = B0 + l3 (cos θ3 e3 + sin θ3 f3) [m]; shape (..., 3)."""
        th = np.asarray(theta3, dtype=float)[..., None]
        return np.array(self.B0) + self.l3 * (np.cos(th) * np.array(self.e3) + np.sin(th) * self.f3)

    def rocker_tangent(self, theta3) -> np.ndarray:
        """Unit tangent t3 = dB/dθ3 / l3 = −sin θ3 e3 + cos θ3 f3; shape (..., 3)."""
        th = np.asarray(theta3, dtype=float)[..., None]
        return -np.sin(th) * np.array(self.e3) + np.cos(th) * self.f3

    # ---- closure --------------------------------------------------------------------
    def closure_coefficients(self, theta1):
        """Coefficients of the closure P cos θ3 + Q sin θ3 + R = 0.

        With d = B0 − A(θ1): P = 2 l3 d·e3, Q = 2 l3 d·f3, R = |d|² + l3² − l2² [m²].

        Returns:
            (P, Q, R), each with the shape of ``theta1``.
        """
        d = np.array(self.B0) - self.crank_tip(theta1)
        P = 2.0 * self.l3 * (d @ np.array(self.e3))
        Q = 2.0 * self.l3 * (d @ self.f3)
        R = np.einsum("...i,...i->...", d, d) + self.l3**2 - self.l2**2
        return P, Q, R

    def closure_residual(self, theta1, theta3):
        """Length residual |B(θ3) − A(θ1)| − l2 [m] (zero on a closed loop)."""
        return np.linalg.norm(self.rocker_tip(theta3) - self.crank_tip(theta1), axis=-1) - self.l2

    def margin(self, theta1):
        """Singularity margin 1 − |R|/sqrt(P² + Q²) at θ1 (negative: cannot assemble).

        Returns −inf where P = Q = 0 (d parallel to a2: the rocker circle is coaxial).
        """
        P, Q, R = self.closure_coefficients(theta1)
        rho = np.hypot(P, Q)
        with np.errstate(divide="ignore", invalid="ignore"):
            m = np.where(rho > 0, 1.0 - np.abs(R) / np.where(rho > 0, rho, 1.0), -np.inf)
        return m if m.ndim else float(m)

    def rocker_angle(self, theta1, branch: int | None = None):
        """Closed-form rocker angle θ3(θ1) [rad], in (−2π, 2π).

        θ3 = atan2(Q, P) + branch · arccos(−R / sqrt(P² + Q²)) (see module docstring).

        Args:
            theta1: Crank angle(s) [rad].
            branch: Assembly mode +1 or −1 (default: ``self.branch``).

        Returns:
            θ3 with the shape of ``theta1``.

        Raises:
            ValueError: If any θ1 is a singular/non-assemblable position, |R| > sqrt(P²+Q²)
                or P = Q = 0.
        """
        branch = self.branch if branch is None else _check_branch(branch)
        P, Q, R = self.closure_coefficients(theta1)
        rho = np.hypot(P, Q)
        scale = self.l3 * (self.l1 + self.l2 + self.l3)  # magnitude of P, Q, R [m²]
        bad = (np.abs(R) > rho) | (rho <= 1e-14 * scale)
        if np.any(bad):
            th_bad = np.atleast_1d(np.broadcast_to(np.asarray(theta1, dtype=float), np.shape(rho)))
            th_bad = th_bad[np.atleast_1d(bad)]
            raise ValueError(
                f"singular/non-assemblable position: |R| > sqrt(P^2+Q^2) (or P = Q = 0) "
                f"at theta1 = {th_bad[:5]} rad")
        th3 = np.arctan2(Q, P) + branch * np.arccos(np.clip(-R / rho, -1.0, 1.0))
        return th3 if np.ndim(th3) else float(th3)

    def rocker_rate(self, theta1, theta3):
        """Velocity ratio dθ3/dθ1 from the implicitly differentiated closure.

        With F = |B − A|² − l2²: dθ3/dθ1 = −F_θ1/F_θ3 = (u·A') / (u·B'), u = B − A,
        A' = dA/dθ1 = l1 (−sin θ1 e1 + cos θ1 f1), B' = dB/dθ3 = l3 t3.
        """
        th1 = np.asarray(theta1, dtype=float)[..., None]
        u = self.rocker_tip(theta3) - self.crank_tip(theta1)
        dA = self.l1 * (-np.sin(th1) * np.array(self.e1) + np.cos(th1) * self.f1)
        dB = self.l3 * self.rocker_tangent(theta3)
        return np.einsum("...i,...i->...", u, dA) / np.einsum("...i,...i->...", u, dB)

    def transmission_sine(self, theta1, theta3):
        """sin μ = |(B − A)·t3| / l2: 1 is ideal transmission, 0 a singular position."""
        u = self.rocker_tip(theta3) - self.crank_tip(theta1)
        return np.abs(np.einsum("...i,...i->...", u, self.rocker_tangent(theta3))) / self.l2

    # ---- time histories -------------------------------------------------------------
    def rocker_history(self, times, branch: int | None = None) -> RockerHistory:
        """θ3(t) along one assembly branch, unwrapped to be continuous in time.

        Along a branch, θ3 = φ + branch·α with φ = atan2(Q, P), α = arccos(−R/ρ) ∈ [0, π];
        α is continuous while the margin stays > 0 and φ only jumps by ±2π (atan2 cut),
        which ``np.unwrap`` removes.  ``times`` should be sorted and finely enough
        sampled that |Δθ3| < π between samples.

        Raises:
            ValueError: If a singular/non-assemblable position occurs at any sample.
        """
        times = np.asarray(times, dtype=float).ravel()
        th1 = np.asarray(self.crank_angle(times), dtype=float).reshape(times.shape)
        th3 = np.unwrap(np.atleast_1d(self.rocker_angle(th1, branch)))
        return RockerHistory(times, th1, th3, np.atleast_1d(self.margin(th1)))

    def transmission_margin(self, times) -> float:
        """min over ``times`` of 1 − |R|/sqrt(P² + Q²) (> 0: no singular position)."""
        times = np.asarray(times, dtype=float)
        return float(np.min(self.margin(self.crank_angle(times))))


def _check_branch(branch) -> int:
    if branch not in (1, -1) or isinstance(branch, bool):
        raise ValueError(f"branch must be +1 or -1, got {branch!r}")
    return int(branch)


# ---- default mechanism (every value is an ASSUMPTION: the paper's Table 1 is lost) ------
_BETA = math.radians(30.0)  # ASSUMPTION: rocker axis tilted 30 deg about the ground line
DEFAULT_RSSR = RSSR(
    A0=(0.0, 0.0, 0.0),  # ASSUMPTION: crank pivot at the origin [m]
    a1=(0.0, 0.0, 1.0),  # ASSUMPTION: crank axis vertical (Z), crank turns in the XY plane
    e1=(1.0, 0.0, 0.0),  # ASSUMPTION: theta1 = 0 points along +X (towards B0)
    l1=0.030,  # placeholder of paper.md §13.2: crank 30 mm
    B0=(0.070, 0.0, 0.0),  # ASSUMPTION: ground link 70 mm along X (Grashof crank-rocker range 42..102 mm)
    a2=(0.0, -math.sin(_BETA), math.cos(_BETA)),  # ASSUMPTION: Z axis tilted 30 deg about X -> spatial
    e3=(1.0, 0.0, 0.0),  # ASSUMPTION: theta3 = 0 points along +X (normal to a2)
    l3=0.060,  # placeholder of paper.md §13.2: rocker 60 mm
    l2=0.072,  # placeholder: 72 mm plate, spherical joints at the short-edge mid-points
    theta10=0.0,  # ASSUMPTION: crank along +X at t = 0 [rad]
    omega=2.0 * math.pi,  # ASSUMPTION: one crank revolution per second [rad/s]
    ramp_time=0.0,  # ASSUMPTION: constant speed (window 0.1..0.3 s spans 72 deg of crank)
    branch=1,  # ASSUMPTION: assembly mode with the rocker tip above the XY plane (B_z > 0)
)
"""Default RSSR: planar-Grashof crank-rocker dimensions with the rocker axis tilted 30°.

Full crank cycle (checked in tests/test_multibody.py): singularity margin
min(1 − |R|/ρ) ≈ 0.30, transmission sine ≥ 0.556 (μ ≥ 33.8°), rocker swing ≈ 62°
(θ3 ≈ 79.5°..141.7°), coupler mid-point height 9.3..15.0 mm and coupler elevation
u_z = 0.26..0.42, i.e. genuinely spatial motion.  The margin stays > 0.25 for
l2 changed by ±5 % (electrically induced in-plane expansion of the plate).
"""

ANALYSIS_TIMES = np.round(np.arange(0.1, 0.3 + 1e-12, 0.02), 12)
"""The paper's analysis window t = 0.1, 0.12, ..., 0.3 s (11 instants, 10 steps)."""


def coupler_placement(A, B, l2: float):
    """Rigid placement (R, c) of a flat coupler plate whose reference mid-line runs along x
    from (-l2/2, 0) to (l2/2, 0): :math:`r = R X + c` maps those points to A and B when
    :math:`|B - A| = l_2`, keeps the plate's width direction horizontal
    (:math:`R e_2 \\perp e_Z`), and c is the midpoint.  Needs a non-vertical AB."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    u = (B - A) / np.linalg.norm(B - A)
    w = np.cross([0.0, 0.0, 1.0], u)
    if np.linalg.norm(w) < 1e-8:
        raise ValueError("the coupler line AB is vertical: the width direction is undefined")
    w /= np.linalg.norm(w)
    return np.column_stack([u, w, np.cross(u, w)]), 0.5 * (A + B)


class QuasiStaticRSSR:
    """The RSSR mechanism with a DE-plate coupler, quasi-static (no inertia).

    Constraints are exact, by elimination: the spherical joint at A prescribes the plate's
    position at its node A to the crank tip :math:`A(\\theta_1)`; at B to the rocker tip
    :math:`B(\\theta_3)`; the idle spin of the plate about AB is removed by the single
    condition :math:`r_y \\cdot e_Z = 0` at the centre node P (the plate's width line at P
    stays horizontal; its reaction is a pure moment about AB, which does not move P).  The
    rocker angle is the extra unknown, fixed by the moment equilibrium of the (massless)
    rocker, :math:`g(\\theta_3) = t_3(\\theta_3)\\cdot F_B = 0` with :math:`F_B` the joint
    reaction on the plate at B and :math:`t_3` the rocker tip's tangent; it is solved by
    the secant method, each evaluation a static plate solve warm-started from the last.

    Args:
        rssr: the rigid links (:class:`RSSR`); its ``l2`` is the plate's A-B length.
        model: a ``model.PlateModel`` on a plate mesh of [-l2/2, l2/2] x [-b/2, b/2] with
            vertices at (+-l2/2, 0) and (0, 0); ANCF variant.
        options: ``solvers.NewtonOptions``.
    """

    def __init__(self, rssr: RSSR, model, options=None):
        from . import solvers
        from .model import point_dofs, vertex_at

        self.rssr, self.model = rssr, model
        space = model.space
        if space.variant != "ancf":
            raise ValueError("the RSSR coupler needs the ANCF plate (the spin condition is on r_y)")
        half = rssr.l2 / 2
        for p in ((-half, 0.0), (half, 0.0), (0.0, 0.0)):
            if not vertex_at(space.mesh, p):
                raise ValueError(f"the coupler mesh needs a vertex at {p}")
        self.dofs_A = np.concatenate([point_dofs(space, (-half, 0.0), "r", c) for c in range(3)])
        self.dofs_B = np.concatenate([point_dofs(space, (half, 0.0), "r", c) for c in range(3)])
        self.dof_spin = point_dofs(space, (0.0, 0.0), "r_y", 2)
        bc = np.concatenate([self.dofs_A, self.dofs_B, self.dof_spin])
        self.solver = solvers.NewtonSolver(model, bc, options, prefix="dea_rssr_")
        self.bc_order = self.solver.bc_local  # sorted owned DOFs
        self.theta3 = None

    def _set_joints(self, theta1: float, theta3: float) -> None:
        values = self.solver.bc_values.copy()
        A, B = self.rssr.crank_tip(theta1), self.rssr.rocker_tip(theta3)
        where = {int(d): i for i, d in enumerate(self.bc_order)}
        for c in range(3):
            for dofs, tip in ((self.dofs_A, A), (self.dofs_B, B)):
                if len(dofs) > c and int(dofs[c]) in where:
                    values[where[int(dofs[c])]] = tip[c]
        for d in self.dof_spin:
            if int(d) in where:
                values[where[int(d)]] = 0.0
        self.solver.set_bc_values(values)

    def moment(self, theta1: float, theta3: float) -> float:
        """:math:`g(\\theta_3) = t_3\\cdot F_B` after a static solve at (theta1, theta3)."""
        self._set_joints(theta1, theta3)
        saved = self.solver.x.array.copy()
        ok, _, reason = self.solver.solve()
        if not ok:  # retry from the rigid placement between the new joint positions
            self.solver.x.array[:] = saved
            self.place(theta1, theta3)
            ok, _, reason = self.solver.solve()
        if not ok:
            raise RuntimeError(f"coupler solve failed at theta1 = {theta1}, theta3 = {theta3} "
                               f"(SNES reason {reason})")
        F = self.solver.internal_force()
        f_B = np.array([F.array[d] for d in self.dofs_B])
        F.destroy()
        return float(self.rssr.rocker_tangent(theta3) @ f_B)

    def place(self, theta1: float, theta3: float) -> None:
        """Put the plate in its rigid placement between the two link tips (a predictor)."""
        A, B = self.rssr.crank_tip(theta1), self.rssr.rocker_tip(theta3)
        R, c = coupler_placement(A, B, self.rssr.l2)
        self.model.space.set_affine(R, c)
        self.solver.x.array[:] = self.model.space.q.x.array[: len(self.solver.x.array)]

    def solve(self, theta1: float, theta3_guess: float, tol: float = 1e-12,
              max_it: int = 30) -> float:
        """Rocker angle of the equilibrium at crank angle ``theta1`` (secant iterations)."""
        if self.theta3 is None:
            self.place(theta1, theta3_guess)
        # first secant step on the tension side: a free thin coupler buckles in compression
        A = self.rssr.crank_tip(theta1)
        B = self.rssr.rocker_tip(theta3_guess)
        grow = np.sign(self.rssr.rocker_tangent(theta3_guess) @ (B - A)) or 1.0
        x0, x1 = theta3_guess, theta3_guess + 1e-5 * grow
        g0, g1 = self.moment(theta1, x0), self.moment(theta1, x1)
        for _ in range(max_it):
            if g1 == g0:
                break
            x2 = x1 - g1 * (x1 - x0) / (g1 - g0)
            for _ in range(8):  # a trial that does not solve (e.g. buckles): step back
                try:
                    g2 = self.moment(theta1, x2)
                    break
                except RuntimeError:
                    x2 = 0.5 * (x1 + x2)
            else:
                raise RuntimeError(f"rocker equilibrium not found at theta1 = {theta1}")
            x0, g0, x1, g1 = x1, g1, x2, g2
            if abs(x1 - x0) < tol:
                break
        else:
            raise RuntimeError(f"rocker equilibrium not found at theta1 = {theta1}")
        self.theta3 = x1
        return x1

    def joint_residuals(self, theta1: float) -> tuple[float, float]:
        """|r(A) - A(theta1)| and |r(B) - B(theta3)| [m] of the current state."""
        half = self.rssr.l2 / 2
        r = self.model.space.evaluate(np.array([[-half, 0.0], [half, 0.0]]))
        return (float(np.linalg.norm(r[0] - self.rssr.crank_tip(theta1))),
                float(np.linalg.norm(r[1] - self.rssr.rocker_tip(self.theta3))))
