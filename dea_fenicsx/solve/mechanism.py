"""The RSSR mechanism with the DE plate as its coupler: constraints inside the Newton system.

The rigid-link kinematics are ``base.rssr``.

Coupling to the ANCF plate (the coupler is the DE plate)
--------------------------------------------------------
*Unknowns.* The plate coordinates :math:`q` (ANCF: ``[r, r_x, r_y, r_z]`` per node) and the
rocker angle :math:`\\theta_3` (rotational inertia :math:`J_3` about :math:`a_2`).  The crank
angle is prescribed (:meth:`RSSR.crank_angle`), so :math:`A(t)` is a known point.

*Joints, exact, by elimination.* The spherical joints prescribe plate DOFs at the joint
vertices ``X_A``, ``X_B`` (the short-edge mid-points)::

    r(q, X_A) = A(theta1(t)),      r(q, X_B) = B(theta3),

imposed on every Newton iterate, so the joint residuals are at round-off (reported, and
tested < 1e-10 m).  No rotation is transferred: that is the spherical joint.

*Idle spin.* With both joints on the plate's centre line, a rigid rotation of the plate
about AB costs no energy: the static (ESL) stiffness is singular.  One scalar condition on
the width direction at the centre vertex ``X_P`` (on AB) removes it::

    r_y(q, X_P) . e_Z = 0,

i.e. the plate's transverse material line through P stays horizontal.  It is linear in q
(``r_y`` is a nodal coordinate), its reaction is a pure moment about AB (no force: P is on
the spin axis, so it does not bias the Z-displacement of P), and its derivative along
the spin mode is :math:`(u \\times r_y)\\cdot e_Z \\ne 0` as long as AB is not vertical
(true in the default mechanism, :math:`|u_z| < 0.42`).  Tested: without it the smallest
eigenvalue of the plate tangent is 1e-7 of the one with it.

*Rocker equation and the bordered Newton system* (:class:`_Border`).  The virtual work of
the plate on the rocker, :math:`\\delta\\theta_3 B'(\\theta_3)\\cdot G_B` with :math:`G` the
plate residual at the B rows (statics: the reaction; dynamics: including inertia), gives::

    R_f  = G_f = 0                                              (free plate rows)
    R_th = B'(th_a) . G_B + J3 thdd_a - M_x = 0                 (rocker)

and each Newton step solves the exact linearization, bordered by one row and column::

    [ K_ff  c1 ] [dq ]     [ R_f  ]
    [ ca^T  k  ] [dth] = - [ R_th ]

with one MUMPS factorization of :math:`K_{ff}` and two back-substitutions.  It is
non-singular iff :math:`K_{ff}` is (the joint and spin conditions remove every rigid plate
motion; the remaining modes are elastic) and the Schur complement
:math:`s = k - c_a\\cdot K_{ff}^{-1}c_1 \\ne 0`; :math:`s > 0` and MUMPS's inertia report
stability.  :class:`MechanismStatic` (the ESL static problems, ``run_stage`` voltage
ramps), :class:`MechanismDynamic` (generalized-alpha in the Arnold-Bruls form for plate and
rocker angle; the driver work is the trapezoidal sum of the crank's force on the plate
over the crank tip's increments) and the adjoint
(:meth:`_Border.adjoint_solve`, the transposed bordered system) all use it.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from dea_fenicsx.base.rssr import (
    Joints,
    coupler_placement,
    plate_placement,
    rigid_positions,
)
from dea_fenicsx.physics.forms import point_dofs, vertex_at
from dea_fenicsx.solve import dynamics, linsolve, newton
from dea_fenicsx.solve.reuse import forcing

LOG = logging.getLogger(__name__)  # progress at INFO (the CLI shows it, rank 0)

#: The time step's predictor of :class:`MechanismDynamic`: "rigid" carries the last state
#: rigidly with the linkage; "corotated" adds the last step's change of the plate's shape,
#: turned with the coupler (:meth:`MechanismDynamic._add_elastic_extrapolation`).
PREDICTOR = "rigid"

#: Whether a mechanism's dynamic analysis starts from the previous analysis of the same
#: setup (an optimization's last design, kept by ``dynamics.kept``): the initial
#: equilibrium sought from the last one (:func:`warm_equilibrium`) and the time steps
#: predicted from the last trajectory (:meth:`MechanismDynamic._previous_design_predictor`).
FROM_PREVIOUS = {"initial": True, "steps": True}


def _move_blocks(blocks: np.ndarray, R: np.ndarray, c: np.ndarray | None = None) -> None:
    """In place, per node of an ANCF state ``blocks`` (n, 12) = [r, r_x, r_y, r_z]: the
    rigid motion :math:`r \\to Rr + c`, :math:`r_{,i} \\to R\\,r_{,i}` (``c`` None: the
    rotation alone)."""
    for k in range(4):
        blocks[:, 3 * k:3 * k + 3] = blocks[:, 3 * k:3 * k + 3] @ R.T
    if c is not None:
        blocks[:, 0:3] += c


class _Border:
    """The bordered Newton system of the plate and the rocker angle (see the module
    docstring).  Mixed into :class:`MechanismStatic` and :class:`MechanismDynamic`.

    Per Newton iteration, with the plate DOFs of the joints and the spin condition imposed
    as Dirichlet values (:math:`r_A = A(\\theta_1(t))`, :math:`r_B = B(\\theta_3)`,
    :math:`r_{y,z}(P) = 0`) and :math:`G` the plate residual before the Dirichlet rows::

        R_f  = G_f                                   (free plate rows)
        R_th = B'(th_a) . G_B + rocker(th) - M_x     (rocker moment balance)

    (:math:`\\theta_a` the balance-point angle: :math:`\\theta` in statics,
    :math:`(1-\\alpha_f)\\theta_{n+1} + \\alpha_f\\theta_n` in generalized-alpha), and the
    exact linearization::

        [ K_ff   c1 ] [dq ]     [ R_f  ]      c1 = (K e1)_f,      e1 = B'(th) at the B rows
        [ ca^T   k  ] [dth] = - [ R_th ],     ca = (K^T ea)_f,    ea = B'(th_a)
                                              k  = ea.K e1 + (dth_a/dth) B''(th_a).G_B + rocker'

    solved with one MUMPS factorization of :math:`K_{ff}` and two back-substitutions
    (:math:`y_1 = K^{-1}R_f`, :math:`y_2 = K^{-1}c_1`;
    :math:`d\\theta = (c_a\\cdot y_1 - R_\\theta)/(k - c_a\\cdot y_2)`,
    :math:`dq = -y_1 - y_2\\, d\\theta`).  The Schur complement :math:`s = k - c_a\\cdot y_2`
    and MUMPS's inertia of :math:`K_{ff}` give the inertia of the whole system.
    """

    def supports_reuse(self) -> bool:
        """As the plate solver's: the bordered solves then apply :math:`K_{ff}^{-1}` by
        GMRES preconditioned by the kept factorization, and the border vectors
        :math:`c_1, c_a, k` come from matrix-free tangent actions."""
        return super().supports_reuse()

    @staticmethod
    def _joint_dof_sets(space, joints: Joints):
        """(A rows, B rows, spin row): local Q indices of r at X_A and X_B (one array per
        component) and of r_y.z at X_P; ValueError if a point is not a vertex."""

        for p in (joints.point_A, joints.point_B, joints.point_P):
            if not vertex_at(space.mesh, p):
                raise ValueError(f"the coupler mesh needs a vertex at {tuple(p)}")
        return ([point_dofs(space, joints.point_A, "r", c) for c in range(3)],
                [point_dofs(space, joints.point_B, "r", c) for c in range(3)],
                point_dofs(space, joints.point_P, "r_y", 2))

    @staticmethod
    def _dirichlet_dofs(sets, bc_dofs) -> np.ndarray:
        """The 7 joint and spin DOFs and any further Dirichlet DOFs, as one int32 array."""
        dofs_A, dofs_B, dofs_spin = sets
        return np.concatenate([*dofs_A, *dofs_B, dofs_spin,
                               np.asarray(bc_dofs, dtype=np.int32)]).astype(np.int32)

    @staticmethod
    def joint_dofs(space, joints: Joints) -> np.ndarray:
        """The 7 plate DOFs the joints and the spin condition prescribe (local indices)."""
        return _Border._dirichlet_dofs(_Border._joint_dof_sets(space, joints), ())

    def _init_border(self, joints: Joints, sets):
        self.joints, self.mech = joints, joints.rssr
        self.dofs_A, self.dofs_B, self.dofs_spin = sets
        self.theta3 = 0.0
        self.time = 0.0
        self.extra_moment = 0.0  # an ESL moment on the rocker [N m]
        self.schur = float("nan")
        self.border_iterations = 0
        self._vecs = [self.R.duplicate() for _ in range(7)]
        self._border_data = None
        self._y2 = None  # the last K_ff^-1 c1 (a kept factorization's initial guess)
        self._lam_theta = 0.0  # the rocker component of the last adjoint
        self._merit_scale = 0.0  # the magnitude of the merit's parts (MERIT_FLOOR)
        self._factor_norm = math.inf  # residual norm where the last factorization was made

    # -- joint kinematics -------------------------------------------------------------------
    def _n_owned(self):
        return len(self.x.array)

    def _set_joints(self, x, t: float, theta3: float) -> None:
        """Impose r_A = A(theta1(t)), r_B = B(theta3), r_y.z(P) = 0 on x and the BC targets."""
        A = self.mech.crank_tip(self.mech.crank_angle(t))
        B = self.mech.rocker_tip(theta3)
        n, arr = self._n_owned(), x.array
        where = {int(d): i for i, d in enumerate(self.bc_local)}
        for c in range(3):
            for dofs, tip in ((self.dofs_A[c], A), (self.dofs_B[c], B)):
                for d in dofs:
                    if d < n:
                        arr[d] = tip[c]
                        self.bc_values[where[int(d)]] = tip[c]
        for d in self.dofs_spin:
            if d < n:
                arr[d] = 0.0
                self.bc_values[where[int(d)]] = 0.0

    def _b_vector(self, out, vec3) -> None:
        """out = vec3 at the owned B rows, 0 elsewhere."""
        out.set(0.0)
        n, arr = self._n_owned(), out.array
        for c in range(3):
            for d in self.dofs_B[c]:
                if d < n:
                    arr[d] = vec3[c]

    def _dB(self, th):
        return self.mech.l3 * self.mech.rocker_tangent(th)

    def _ddB(self, th):
        return -(self.mech.rocker_tip(th) - np.array(self.mech.B0))  # d2B/dth3^2

    def _move_rigidly(self, x, t_old, th_old, t_new, th_new) -> None:
        """Apply to the plate state x the rigid motion that takes the joint line from
        (A(t_old), B(th_old)) to (A(t_new), B(th_new)), keeping the width direction
        horizontal: :math:`r \\to Rr + c`, gradients :math:`\\to R\\,r_{,i}` (strain-free)."""
        R, c = self._rigid_motion(t_old, th_old, t_new, th_new)
        _move_blocks(x.array.reshape(-1, 12), R, c)

    def _rigid_motion(self, t_old, th_old, t_new, th_new):
        """(R, c): the rigid motion :math:`r \\to Rr + c` of :meth:`_move_rigidly`."""
        m = self.mech
        A0, B0 = m.crank_tip(m.crank_angle(t_old)), m.rocker_tip(th_old)
        A1, B1 = m.crank_tip(m.crank_angle(t_new)), m.rocker_tip(th_new)
        R = coupler_placement(A1, B1, m.l2)[0] @ coupler_placement(A0, B0, m.l2)[0].T
        return R, A1 - R @ A0

    # hooks: the rocker's own terms (statics: none; dynamics: inertia)
    def _theta_alpha(self, th):
        return th, 1.0

    def _merit(self, th) -> float | None:
        """Merit of the line search at the current state: None = the residual norm."""
        return None

    def _rocker_terms(self, th):
        return 0.0, 0.0

    def _joint_sum(self, vec, dofs) -> np.ndarray:
        """(sum over processes of) the entries of ``vec`` at a joint's 3 rows."""
        from mpi4py import MPI

        n, arr = self._n_owned(), vec.array
        F = np.array([sum(arr[d] for d in dofs[c] if d < n) for c in range(3)])
        return self.model.space.mesh.comm.allreduce(F, op=MPI.SUM)

    def joint_forces(self):
        """Forces the crank and the rocker exert on the plate at A and B [N] (the plate
        residual at the joint rows: reactions at a converged state), each (3,), summed over
        processes."""
        G = self._vecs[0]
        self._static_residual(self.x, G)
        self._add_residual_terms(self.x, G)
        return np.array([self._joint_sum(G, self.dofs_A), self._joint_sum(G, self.dofs_B)])

    def joint_residuals(self) -> tuple[float, float]:
        """|r(X_A) - A(theta1(t))| and |r(X_B) - B(theta3)| [m] of the current state."""
        r = self.model.space.evaluate(np.array([self.joints.point_A, self.joints.point_B]))
        A = self.mech.crank_tip(self.mech.crank_angle(self.time))
        return (float(np.linalg.norm(r[0] - A)),
                float(np.linalg.norm(r[1] - self.mech.rocker_tip(self.theta3))))

    def spin_residual(self) -> float:
        """|r_y.z| at P (zero when the spin condition holds)."""
        from mpi4py import MPI

        n = self._n_owned()
        local = max([abs(self.model.space.q.x.array[d]) for d in self.dofs_spin if d < n],
                    default=0.0)
        return float(self.model.space.mesh.comm.allreduce(local, op=MPI.MAX))

    # -- the bordered Newton ------------------------------------------------------------------
    def _border_residual(self, x, th):
        """(F, R_th, norm): F the free-row residual (a work vector), R_th the rocker row."""
        G, F, ea = self._vecs[0], self._vecs[1], self._vecs[2]
        self._static_residual(x, G)
        self._add_residual_terms(x, G)
        th_a, _ = self._theta_alpha(th)
        self._b_vector(ea, self._dB(th_a))
        r_rocker, _ = self._rocker_terms(th)
        R_th = G.dot(ea) + r_rocker - self.extra_moment
        G.copy(F)
        F.array[self.bc_local] = 0.0
        norm = math.sqrt(F.dot(F) + (R_th / self.mech.l3) ** 2)
        return F, R_th, norm

    def _border_tangent(self, x, th):
        """Assemble and factorize K_ff; returns (c1, ca, k) (work vectors, free rows)."""
        t0 = time.perf_counter()
        self._sync(x)
        self._assemble_tangent_form()
        t1 = time.perf_counter()
        K = self.K
        self.model.space.restrict_matrix(self.Kb, K)
        self._add_tangent_terms(K)
        c1, ca, k = self._border_vectors(th, K.mult, K.multTranspose)
        K.zeroRowsColumns(self.bc_global, diag=self.bc_scale)
        self.timings["tangent"] += t1 - t0
        self.timings["transfer"] += time.perf_counter() - t1
        ksp = self.snes.getKSP()
        ksp.setOperators(K, K)
        return c1, ca, k

    def _border_tangent_mf(self, x, th):
        """:meth:`_border_tangent` without assembling or factorizing anything: :math:`c_1 =
        (K e_1)_f`, :math:`c_a = (K e_a)_f` (the tangent is symmetric) and :math:`k` from
        two matrix-free tangent actions at the current state."""
        self._sync(x)

        def action(v, y):
            self.apply_tangent(v, y, constrained=False)

        return self._border_vectors(th, action, action)

    def _border_vectors(self, th, mult, mult_transpose):
        """The border (c1, ca, k) of the bordered system at rocker angle ``th``:
        :math:`c_1 = (K e_1)_f`, :math:`c_a = (K^T e_a)_f` and :math:`k` (see the class
        docstring), with ``mult(v, y)`` / ``mult_transpose(v, y)`` the unconstrained
        tangent's products (work vectors; G from the last residual call)."""
        G, _, ea, e1, c1, ca = self._vecs[:6]
        th_a, dth_a = self._theta_alpha(th)
        self._b_vector(e1, self._dB(th))
        self._b_vector(ea, self._dB(th_a))
        mult(e1, c1)
        mult_transpose(ea, ca)
        _, k_rocker = self._rocker_terms(th)
        self._b_vector(self._vecs[6], self._ddB(th_a))
        k = ea.dot(c1) + dth_a * G.dot(self._vecs[6]) + k_rocker  # G: from the residual call
        c1.array[self.bc_local] = 0.0
        ca.array[self.bc_local] = 0.0
        return c1, ca, k

    def _apply_inverse(self, b, out, rtol: float) -> None:
        """``out = K_ff^{-1} b``: GMRES with the kept factorization, or the last one."""
        if self.reuse is not None:
            self.reuse.linear_solve(b, out, rtol)
        else:
            self.snes.getKSP().solve(b, out)

    def _border_solve(self, t: float, max_it: int | None = None,
                      min_it: int = 0) -> tuple[bool, int]:
        """Newton on (q, theta3) at time t from the current (x, theta3), at least
        ``min_it`` iterations; with a kept factorization the corrections are inexact
        (Eisenstat-Walker tolerances, as :meth:`reuse.FactorReuse.solve`)."""
        max_it = max_it or self.options.max_it
        ksp = self.snes.getKSP()
        if self.reusing:
            self.enable_reuse()
        eta = self.reuse.options.eta_first if self.reuse is not None else 0.0
        self.time = t
        y1, y2 = self.x.duplicate(), self.x.duplicate()
        x_old = self.x.duplicate()
        th = th_start = self.theta3
        x_start = self.x.copy()
        self._set_joints(self.x, t, th)
        F, R_th, norm = self._border_residual(self.x, th)
        norm0, ok, its = norm, False, 0
        t_start = time.perf_counter()
        try:
            for its in range(max_it + 1):
                if self.options.monitor is not None:
                    self.options.monitor(its, norm)
                if not math.isfinite(norm):
                    break
                if norm <= max(self._atol, self.options.rtol * norm0) and its >= min_it:
                    ok = True
                    break
                if its == max_it:
                    break
                if self.reuse is None:
                    c1, ca, k = self._border_tangent(self.x, th)
                    self._factor_norm = norm
                    ksp.solve(F, y1)
                    ksp.solve(c1, y2)
                else:
                    atol = max(self._atol, self.options.rtol * norm0)
                    eta = forcing(eta, norm, atol, self.reuse.options)
                    c1, ca, k = self._border_tangent_mf(self.x, th)
                    try:
                        self.reuse.linear_solve(F, y1, eta)
                        # y2 = K^-1 c1 enters the step times d theta, not relative to the
                        # residual: solved tightly, from the last one (it changes little)
                        self.reuse.adjoint(c1, y2, self.reuse.options.eta_min,
                                           guess=self._y2 if its else None)
                    except RuntimeError:
                        break
                    if self._y2 is None:
                        self._y2 = y2.duplicate()
                    y2.copy(self._y2)
                self.schur = k - ca.dot(y2)
                self._border_data = (c1.copy(), ca.copy(), k)
                dth = (ca.dot(y1) - R_th) / self.schur
                self.x.copy(x_old)
                th_old, norm_old, best = th, norm, None

                def trial(step, dth=dth, th_old=th_old):
                    """State x_old - step (y1 + dth y2), theta_old + step dth; its residual."""
                    x_old.copy(self.x)
                    self.x.axpy(-step, y1)
                    self.x.axpy(-step * dth, y2)
                    th_new = th_old + step * dth
                    self._set_joints(self.x, t, th_new)
                    return (th_new, *self._border_residual(self.x, th_new))

                # slope of the merit along the Newton step (energy: R . (dq, dth) < 0 when
                # the bordered system is positive definite)
                slope = -F.dot(y1) - dth * F.dot(y2) + R_th * dth
                merit_old = self._merit(th) if slope < 0 else None
                if merit_old is not None and -slope < MERIT_FLOOR * self._merit_scale:
                    merit_old = None  # the potential's decrease is below its round-off
                # backtracking: the full Newton step unless it fails to decrease the merit
                # (the total potential in statics, |R| otherwise); then 1/2, 1/4, ... and at
                # worst the trial with the smallest |R|
                for k_ls in range(6):
                    step = 0.5**k_ls
                    th, F, R_th, norm = trial(step)
                    if not math.isfinite(norm):
                        continue
                    if merit_old is not None and math.isfinite(merit_old):
                        good = self._merit(th) <= merit_old + 1e-4 * step * slope
                    else:
                        good = norm <= (1 - 1e-4 * step) * norm_old
                    if good:
                        best = None
                        break
                    if best is None or norm < best[1]:
                        best = (step, norm)
                if best is not None and best[0] != step:  # redo the best trial
                    th, F, R_th, norm = trial(best[0])
                if self.reuse is not None and math.isfinite(norm) and norm_old > 0:
                    eta = min(self.reuse.options.eta_first, 0.9 * (norm / norm_old) ** 2)
        finally:
            for v in (y1, y2, x_old):
                v.destroy()
        self.iterations += its
        self.border_iterations = its
        self.timings["newton"] += time.perf_counter() - t_start
        ok = ok and bool(np.isfinite(self.x.array_r).all()) and math.isfinite(th)
        if ok:
            self.theta3 = th
        else:  # a failed solve leaves the state where it started
            x_start.copy(self.x)
            self._set_joints(self.x, t, th_start)
        x_start.destroy()
        self._sync(self.x)
        return ok, its

    def mechanism_residual(self, t: float):
        """``(F, M, norm)`` at the current state at time t (joints imposed first): F the
        free-row plate residual (a work vector), :math:`M = B'(\\theta_a)\\cdot G_B`
        (+ rocker terms) the rocker-row residual before the ESL moment, and the norm."""
        self.time = t
        self._set_joints(self.x, t, self.theta3)
        F, R_th, norm = self._border_residual(self.x, self.theta3)
        return F, R_th + self.extra_moment, norm

    def dual_weighted_residual(self, lam: np.ndarray) -> float:
        """:math:`|\\lambda_q^T R_f + \\lambda_\\theta R_\\theta|` of the bordered system at
        the current state (``lam``: :meth:`adjoint_solve`'s plate vector, whose rocker
        component was kept): the objective's first-order error due to the residual."""
        from mpi4py import MPI

        F, R_th, _ = self._border_residual(self.x, self.theta3)
        n = len(F.array)
        lam_f = np.array(lam[:n], dtype=float)
        lam_f[self.bc_local] = 0.0
        local = float(np.dot(lam_f, F.array))
        comm = self.model.space.mesh.comm
        return abs(comm.allreduce(local, op=MPI.SUM) + self._lam_theta * R_th)

    def negative_eigenvalues(self) -> int:
        """Negative eigenvalues of the last bordered system: MUMPS inertia of K_ff plus one
        if the Schur complement is negative (statics: the system is symmetric)."""
        n = super().negative_eigenvalues()
        return n if n < 0 else n + int(self.schur < 0)

    def adjoint_solve(self, rhs: np.ndarray, refactor: bool = False, rhs_theta: float = 0.0,
                      guess=None):
        """Adjoint of the bordered system, :math:`S^T (\\lambda_q, \\lambda_\\theta) =
        (\\partial J/\\partial q, \\partial J/\\partial\\theta_3)`, with the last factorization.

        Returns the plate vector :math:`Q'\\lambda` (local Q array): :math:`\\lambda_q` on
        the free rows, :math:`B'(\\theta_3)\\lambda_\\theta` on the B rows, 0 on the A and
        spin rows -- the direction in which the residual's design derivative is taken.
        """
        if self.reuse is not None:  # the border at this state, matrix-free
            self._border_residual(self.x, self.theta3)
            c1, ca, k = self._border_tangent_mf(self.x, self.theta3)
            self._border_data = (c1.copy(), ca.copy(), k)
        elif refactor or self._border_data is None or \
                self._factor_norm > ADJOINT_STALENESS * self._atol:
            _, _, self._factor_norm = self._border_residual(self.x, self.theta3)
            c1, ca, k = self._border_tangent(self.x, self.theta3)
            self._border_data = (c1.copy(), ca.copy(), k)
        c1, ca, k = self._border_data
        b, y1, y2 = self.x.duplicate(), self.x.duplicate(), self.x.duplicate()
        b.array[:] = rhs[: len(b.array)]
        b.array[self.bc_local] = 0.0
        # S^T = [[K, ca], [c1^T, k]] (K_ff symmetric)
        rtol = self.reuse.options.adjoint_rtol if self.reuse is not None else 0.0
        self._apply_inverse(b, y1, rtol)
        self._apply_inverse(ca, y2, rtol)
        self.schur = k - c1.dot(y2)
        lam_th = (rhs_theta - c1.dot(y1)) / self.schur
        self._lam_theta = float(lam_th)
        y1.axpy(-lam_th, y2)
        self._b_vector(y2, self._dB(self.theta3))
        y1.axpy(lam_th, y2)
        out = y1.array.copy()
        for v in (b, y1, y2):
            v.destroy()
        return out


class MechanismStatic(_Border, newton.NewtonSolver):
    """Static equilibrium of the RSSR with the plate coupler at a time t (crank angle
    :math:`\\theta_1(t)` frozen): unknowns the plate coordinates and the rocker angle,
    joints exact (bordered Newton, :class:`_Border`), the rocker massless unless an ESL
    moment ``extra_moment`` acts on it.  The ESL static problems of the mechanism.

    ``solve()`` has the contract of :meth:`newton.NewtonSolver.solve` (so
    :func:`newton.run_stage` ramps the voltage on it); a failed solve restores the state.
    """

    #: Whether ``solver.newton = 'reuse'`` solves these bordered problems by Newton-Krylov
    #: with a kept factorization (True) or factorizes at every Newton iteration (False, the
    #: default).  Measured on one ESL outer cycle of ``rssr_optimize.toml`` (36 x 18, one
    #: process, ``demos/bench_esl.py``): kept, 1,312 Newton iterations with 36,269 Krylov
    #: iterations (28 per Newton iteration: each needs two Krylov solves, the border's to
    #: 1e-10) and 210 factorizations; factorizing, 683 Newton iterations and 693
    #: factorizations, 0.26x the wall time side by side (80 s against 306 s for the
    #: cycle).  The soft coupler's Newton paths are long (line search, 5-20
    #: iterations from a design's warm start) and its tangent changes along them faster
    #: than a kept factorization can serve.
    kept_factorization = False

    def __init__(self, model, joints: Joints, options=None, bc_dofs=()):
        sets = _Border._joint_dof_sets(model.space, joints)
        newton.NewtonSolver.__init__(self, model, _Border._dirichlet_dofs(sets, bc_dofs),
                                      options, prefix="dea_mech_static_")
        self._init_border(joints, sets)
        self._t_done = None  # time of the last converged solve
        self.initial_negatives = None  # set by initial_state (its acceptance test)

    def supports_reuse(self) -> bool:
        """Only with :attr:`kept_factorization` (then as :meth:`_Border.supports_reuse`)."""
        return self.kept_factorization and _Border.supports_reuse(self)

    def converged_inertia(self) -> int:
        """Negative eigenvalues of the bordered system at the *current* state (the
        acceptance test of :func:`newton.run_stage`): :math:`K_{ff}` assembled and
        factorized here (MUMPS inertia) plus one if the Schur complement of the rocker
        angle is negative.  The factorization and the border are kept for
        :meth:`adjoint_solve`."""
        _, _, self._factor_norm = self._border_residual(self.x, self.theta3)  # (G: for k)
        y2 = self.x.duplicate()
        if self.reusing:  # exact: the kept factorization made anew at this state
            self.enable_reuse().refactor()
            c1, ca, k = self._border_tangent_mf(self.x, self.theta3)
            self.reuse.ksp.getPC().apply(c1, y2)
        else:
            c1, ca, k = self._border_tangent(self.x, self.theta3)
            self.snes.getKSP().solve(c1, y2)  # factorizes K_ff
        self.schur = k - ca.dot(y2)
        y2.destroy()
        self._border_data = (c1.copy(), ca.copy(), k)
        return self.negative_eigenvalues()

    def stability_state(self):
        """The rocker angle and the time of the last converged solve (a rejected step
        restores them with the plate state)."""
        return (self.theta3, self._t_done, self.time)

    def restore_stability_state(self, saved) -> None:
        self.theta3, self._t_done, self.time = saved
        self._set_joints(self.x, self.time, self.theta3)

    def _merit(self, th) -> float:
        """The total potential of the static problem, :math:`\\Pi(q) - f_x\\cdot q -
        M_x\\theta_3` (its gradient is the bordered residual): the line search's merit."""
        parts = self.model.energies()
        work = [self.extra_moment * th]
        if self.extra_force is not None:
            work.append(self.extra_force.dot(self.x))
        self._merit_scale = sum(abs(parts[k]) for k in ("elastic", "electric", "external")) \
            + sum(abs(w) for w in work)
        return parts["total"] - sum(work)

    def solve(self) -> tuple[bool, int, int]:
        """Equilibrium at ``self.time`` from the current state.  If the time changed since
        the last converged solve, the state is first moved rigidly with the mechanism
        (joints to their new positions, rocker angle advanced like the rigid linkage's):
        a strain-preserving predictor, so a large crank step cannot invert elements."""
        if self._t_done is not None and self.time != self._t_done:
            self._rigid_predictor(self._t_done, self.time)
        ok, its = self._border_solve(self.time)
        if ok:
            self._t_done = self.time
        return ok, its, (2 if ok else -1)

    def polish(self) -> bool:
        """One more full Newton iteration at the converged state (the quadratic step takes
        a residual at the tolerance to the round-off floor): for states that are
        differenced (:func:`initial_state`), whose stopping error the difference would
        amplify.  False (the state unchanged) if it fails."""
        with self.factorizing():
            return self._border_solve(self.time, min_it=1)[0]

    def factorization_slot(self, key) -> None:
        """Make ``key``'s tangent matrix and MUMPS factorization the solver's, keeping the
        current ones (with their border :math:`c_1, c_a, k`) under the current key: one
        slot per ESL load case, so that a case's next solve (the next design) finds the
        factorization of its own last one (:meth:`stale_steps`).  A new slot starts with
        a matrix of its own and no factorization.  Each slot holds a matrix and
        a factorization of the plate's size (measured: about 32 MB each at 36 x 18)."""
        from petsc4py import PETSc

        slots = self.__dict__.setdefault("_slots", {})
        current = self.__dict__.get("_slot")
        if key == current:
            return
        slots[current] = (self.K, self.snes.getKSP(), self._border_data, self._factor_norm)
        if key in slots:
            self.K, ksp, self._border_data, self._factor_norm = slots.pop(key)
        else:
            # (a product T^T K_b T of its own: PETSc reuses a product's symbolic part only
            # in the matrix it made, so a duplicate could not take the next products)
            self.K = self.model.space.restrict_matrix(self.Kb)
            self.K.zeroRowsColumns(self.bc_global, diag=self.bc_scale)
            ksp = PETSc.KSP().create(self.K.getComm())
            ksp.setType("preonly")
            linsolve.direct_solver(ksp, self.K, self.bc_global, self.K.getComm().size,
                                   self.options.linear)
            self._border_data, self._factor_norm = None, math.inf
        self.snes.setKSP(ksp)
        self._slot = key

    def stale_steps(self, max_steps: int = 3, ratio: float = 0.25) -> int:
        """Modified Newton steps at ``self.time`` with the last factorization and its border
        (made at an earlier state: in an ESL loop, this case's last solve at the previous
        design), before a full Newton solve: each step costs two back-substitutions and a
        residual instead of an assembly and a factorization, and is kept only if it cuts
        the residual norm by ``ratio`` (so it never leaves the state worse).  Returns the
        steps kept (0 without a factorization)."""
        if self._border_data is None or self.reuse is not None:
            return 0
        c1, ca, k = self._border_data
        ksp = self.snes.getKSP()
        y1, y2, x_old = self.x.duplicate(), self.x.duplicate(), self.x.duplicate()
        t, kept = self.time, 0
        try:
            ksp.solve(c1, y2)
            schur = k - ca.dot(y2)
            th = self.theta3
            self._set_joints(self.x, t, th)
            F, R_th, norm = self._border_residual(self.x, th)
            for _ in range(max_steps):
                if not (math.isfinite(norm) and math.isfinite(schur) and schur != 0.0):
                    break
                ksp.solve(F, y1)
                dth = (ca.dot(y1) - R_th) / schur
                self.x.copy(x_old)
                self.x.axpy(-1.0, y1)
                self.x.axpy(-dth, y2)
                self._set_joints(self.x, t, th + dth)
                F, R_th, new = self._border_residual(self.x, th + dth)
                if not new <= ratio * norm:
                    x_old.copy(self.x)
                    self._set_joints(self.x, t, th)
                    break
                th, norm, kept = th + dth, new, kept + 1
            self.theta3 = th
        finally:
            for v in (y1, y2, x_old):
                v.destroy()
        self._sync(self.x)
        return kept

    def set_time(self, t: float) -> None:
        """Solve at time ``t`` next, from the state as it is (no rigid predictor)."""
        self.time = self._t_done = t

    def _rigid_predictor(self, t_old: float, t_new: float) -> None:
        m = self.mech
        try:
            dth = np.unwrap([m.rocker_angle(m.crank_angle(t_old)),
                             m.rocker_angle(m.crank_angle(t_new))])
            th_new = self.theta3 + dth[1] - dth[0]
        except ValueError:  # the rigid linkage cannot assemble there: keep the angle
            th_new = self.theta3
        self._move_rigidly(self.x, t_old, self.theta3, t_new, th_new)
        self.theta3 = th_new
        self._sync(self.x)

    def place(self, t: float, theta3: float | None = None) -> None:
        """Rigid placement of the flat coupler between A(theta1(t)) and B(theta3)
        (``theta3`` None: the rigid linkage's rocker angle at t)."""
        if theta3 is None:
            theta3 = self.mech.rocker_angle(self.mech.crank_angle(t))
        Rm, c = plate_placement(self.joints, t, theta3)
        self.model.space.set_affine(Rm, c)
        self.x.array[:] = self.model.space.q.x.array[: len(self.x.array)]
        self.time, self.theta3, self._t_done = t, theta3, None
        self._set_joints(self.x, t, theta3)
        self._sync(self.x)


class MechanismDynamic(_Border, dynamics.GeneralizedAlphaSolver):
    """Generalized-alpha for the RSSR with the plate coupler: the plate's equations
    (:class:`dynamics.GeneralizedAlphaSolver`) bordered by the rocker's
    :math:`J_3\\ddot\\theta_3 + B'(\\theta_3)\\cdot G_B = 0`, both in the Arnold-Bruls form
    (balance at :math:`t_{n+1}`; no forces at interpolated positions, which under the
    coupler's large rotations would be spuriously strained), :math:`\\theta_3` integrated by
    the same rules (state ``th_n, w_n, b_n, thdd_n``: angle, rate, Newmark acceleration
    variable, true acceleration) and the crank tip prescribed at :math:`t_{n+1}`.  The
    joints hold exactly at every step.  Start with :meth:`set_initial` and
    :meth:`set_initial_rocker`.
    """

    def supports_reuse(self) -> bool:
        """No kept factorization across time steps: the coupler rotates with the linkage,
        and its tangent in the global frame with it (measured: a factorization kept over
        steps made the start-up 4x slower than one per Newton iteration)."""
        return False

    def __init__(self, model, joints: Joints, params, program, rayleigh=(0.0, 0.0),
                 options=None, bc_dofs=(), kelvin_voigt: float = 0.0):
        sets = _Border._joint_dof_sets(model.space, joints)
        dynamics.GeneralizedAlphaSolver.__init__(
            self, model, _Border._dirichlet_dofs(sets, bc_dofs), params, program, rayleigh,
            options, kelvin_voigt=kelvin_voigt, scheme="arnold_bruls")
        self._init_border(joints, sets)
        self.th_n = self.w_n = self.b_n = self.thdd_n = 0.0
        self.driver_work = 0.0  # accumulated work of the crank drive [J]
        self._F_A = None  # crank force at t_n (trapezoidal driver work)
        self._last = None  # (q, t, theta3, h) at the start of the last accepted step
        self.previous = None  # (times, states, rocker angles) of the previous design's
        # analysis (the predictor of _previous_design_predictor), or None

    def set_initial_rocker(self, theta3: float, rate: float, acceleration: float) -> None:
        """Initial rocker angle, rate and acceleration at t_n (after :meth:`set_initial`)."""
        self.th_n, self.w_n, self.b_n = theta3, rate, acceleration
        self.thdd_n, self.theta3, self.time = acceleration, theta3, self.t_n
        self._F_A = None
        self._last = None  # (q, t, theta3, h) of the step before (the predictor's)

    # Arnold-Bruls: the balance at t_{n+1}, so the virtual displacement is B'(theta_{n+1})
    def _theta_acc(self, th):
        """Newmark acceleration variable b_{n+1}(theta_{n+1})."""
        p, h = self.p, self.h
        return (th - self.th_n - h * self.w_n) / (p.beta * h * h) - (0.5 / p.beta - 1) * self.b_n

    def _theta_true_acc(self, b):
        p = self.p
        return ((1 - p.alpha_m) * b + p.alpha_m * self.b_n - p.alpha_f * self.thdd_n) \
            / (1 - p.alpha_f)

    def _rocker_terms(self, th):
        p, J3 = self.p, self.joints.rocker_inertia
        return (J3 * self._theta_true_acc(self._theta_acc(th)),
                J3 * (1 - p.alpha_m) / ((1 - p.alpha_f) * p.beta * self.h ** 2))

    _rescuing = False  # inside a rescue's sub-steps (which do not rescue themselves)

    def _rescue(self, h: float, its: int) -> tuple[bool, int]:
        """A step of size ``h`` whose Newton failed from the rigid predictor, solved again
        from a better one: the end state of two half steps (integrated, not recorded on the
        tape, then undone).  The step taken is still the full step (the same discrete
        equations, the same step list): whether Newton converges from the rigid predictor
        is a property of its path, which round-off can flip (measured: the coarse RSSR
        set-A's step 0.14 -> 0.16 s converged on one machine and failed after 50 iterations
        on another, and the cut moved the ESL objective by 1.3 %), not of the step.
        ``(False, its)`` if the half steps or the full step fail: the caller then cuts
        (:func:`dynamics.integrate`).  ``its``: the iterations so far, returned plus the
        rescue's."""
        if self._rescuing:
            return False, its
        snap = self.snapshot()
        tape, self.tape = self.tape, None
        self._rescuing, pred = True, None
        try:
            for _ in range(2):
                ok, its_half = self.step(0.5 * h)
                its += its_half
                if not ok:
                    break
            else:
                pred = (self.q_n.array.copy(), self.th_n)
        finally:
            self._rescuing = False
            self.restore(snap)
            self.tape = tape
        if pred is None:
            return False, its
        LOG.debug(f"  step at t = {self.t_n:.6g} s: Newton from the half steps' state")
        self.h = h
        self.model.voltage.value = self.program(self.t_n + h)
        self.x.array[:] = pred[0]
        self.theta3 = pred[1]
        ok, its_full = self._border_solve(self.t_n + h)
        return ok, its + its_full

    def step(self, h: float) -> tuple[bool, int]:
        p = self.p
        self.h = h
        if self._F_A is None:
            self._F_A = self.crank_force()
        self.model.voltage.value = self.program(self.t_n + h)
        # predictor: the last state carried rigidly with the mechanism (strain-preserving;
        # the rocker angle by the constant-acceleration rule)
        self.q_n.copy(self.x)
        self.theta3 = self.th_n + h * self.w_n + 0.5 * h * h * self.b_n
        self._move_rigidly(self.x, self.t_n, self.th_n, self.t_n + h, self.theta3)
        if PREDICTOR == "corotated" and self._last is not None:
            self._add_elastic_extrapolation(self.x, h)
        self._previous_design_predictor(h)
        ok, its = self._border_solve(self.t_n + h)
        if not ok:  # the same step again, from a sub-stepped predictor (the map unchanged)
            ok, its = self._rescue(h, its)
        if ok and self.reuse is not None:
            self.reuse.end_problem()
        if ok:
            # work of the driver over the step: the mean of the crank's forces on the plate
            # at t_n and t_{n+1} (the joint rows of the converged residuals) on the crank
            # tip's increment, plus the crank's own kinetic energy change -- the discrete
            # counterpart of int tau dtheta1 that the trapezoidal rule balances
            m, J1 = self.mech, self.joints.crank_inertia
            F_A = self._joint_sum(self._vecs[0], self.dofs_A)
            dA = m.crank_tip(m.crank_angle(self.t_n + h)) - m.crank_tip(m.crank_angle(self.t_n))
            self.driver_work += float(0.5 * (self._F_A + F_A) @ dA) + 0.5 * J1 * (
                m.crank_rate(self.t_n + h) ** 2 - m.crank_rate(self.t_n) ** 2)
            self._F_A = F_A
            if self.tape is not None:  # the step, with the rocker's state (dynamic_adjoint)
                self.tape.record_step(self)
            self._last = (self.q_n.array.copy(), self.t_n, self.th_n, h)
            self._advance()
            b = self._theta_acc(self.theta3)
            self.w_n += h * ((1 - p.gamma) * self.b_n + p.gamma * b)
            self.thdd_n = self._theta_true_acc(b)
            self.th_n, self.b_n = self.theta3, b
            self.t_n += h
        self.time = self.t_n
        self.theta3 = self.th_n
        self.set_state_to(self.q_n)
        return ok, its

    def _previous_design_predictor(self, h: float) -> None:
        """Replace the predictor of the step to :math:`t_{n+1} = t_n + h` (in ``self.x``,
        ``self.theta3``) by the state of the same instant in the previous design's
        analysis (:attr:`previous`: ``(times, states, rocker angles)``), corrected by
        this analysis's deviation from it at :math:`t_n` turned with the coupler:
        :math:`\\tilde q_{n+1} + R(q_n - \\tilde q_n)`,
        :math:`\\tilde\\theta_{n+1} + \\theta_n - \\tilde\\theta_n` -- if the previous analysis
        has both instants and this predictor's bordered residual is the smaller (an
        optimization's designs change little between its analyses; the time step's
        equations, and so its converged state, are the same)."""
        if self.previous is None or not FROM_PREVIOUS["steps"]:
            return
        times, states, angles = self.previous
        tol = 1e-9 * h
        i = next((k for k, t in enumerate(times) if abs(t - self.t_n) <= tol), None)
        if i is None or i + 1 >= len(times) or abs(times[i + 1] - (self.t_n + h)) > tol:
            return
        t1 = self.t_n + h
        _, _, norm_rigid = self._border_residual(self._joints_at(self.x, t1, self.theta3),
                                                 self.theta3)
        d = (self.q_n.array - states[i]).reshape(-1, 12).copy()
        theta = angles[i + 1] + self.th_n - angles[i]
        _move_blocks(d, self._rigid_motion(self.t_n, self.th_n, t1, theta)[0])
        cand = self.x.copy()
        cand.array[:] = states[i + 1] + d.reshape(-1)
        _, _, norm = self._border_residual(self._joints_at(cand, t1, theta), theta)
        if norm < norm_rigid:
            cand.copy(self.x)
            self.theta3 = theta
        cand.destroy()

    def _joints_at(self, x, t: float, theta3: float):
        """``x`` with the joints imposed at (t, theta3)."""
        self._set_joints(x, t, theta3)
        return x

    def _add_elastic_extrapolation(self, x, h: float) -> None:
        """The co-rotated predictor's second part: ``x`` (the state at t_n carried rigidly
        to t_n + h) plus the last step's change of the plate's shape relative to the
        rigid motion, :math:`e = q_n - (R_{n-1}q_{n-1} + c_{n-1})`, turned with the coupler,
        :math:`x \\mathrel{+}= (h/h_{n-1})\\,R_n e` -- a linear extrapolation of the
        deformation in the coupler's frame (the rigid motion itself is exact)."""
        q_prev, t_prev, th_prev, h_prev = self._last
        d = q_prev.copy()
        _move_blocks(d.reshape(-1, 12), *self._rigid_motion(t_prev, th_prev, self.t_n,
                                                            self.th_n))
        e = (self.q_n.array - d).reshape(-1, 12)
        R1, _ = self._rigid_motion(self.t_n, self.th_n, self.t_n + h, self.theta3)
        _move_blocks(e, R1)
        x.array.reshape(-1, 12)[:] += (h / h_prev) * e

    def snapshot(self):
        return super().snapshot() + ((self.th_n, self.w_n, self.b_n, self.thdd_n,
                                      self.driver_work, self._F_A, self._last),)

    def restore(self, snap) -> None:
        super().restore(snap[:-1])
        (self.th_n, self.w_n, self.b_n, self.thdd_n, self.driver_work, self._F_A,
         self._last) = snap[-1]
        self.theta3, self.time = self.th_n, self.t_n

    def record(self) -> dict:
        """Per output instant: rocker angle and rate, joint and spin residuals, driver torque."""
        rA, rB = self.joint_residuals()
        return {"theta3": self.th_n, "theta3_rate": self.w_n, "joint_residual_A": rA,
                "joint_residual_B": rB, "spin_residual": self.spin_residual(),
                "crank_torque": self.crank_torque(), "crank_force": self.crank_force().tolist(),
                "crank_tip": self.mech.crank_tip(self.mech.crank_angle(self.t_n)).tolist(),
                "crank_rate": float(self.mech.crank_rate(self.t_n)),
                "driver_work": self.driver_work}

    def kinetic_energy(self) -> float:
        """Plate :math:`\\frac12 v^T M v` + rocker :math:`\\frac12 J_3\\dot\\theta_3^2` +
        crank :math:`\\frac12 J_1\\dot\\theta_1^2`."""
        w1 = self.mech.crank_rate(self.t_n)
        return (super().kinetic_energy() + 0.5 * self.joints.rocker_inertia * self.w_n ** 2
                + 0.5 * self.joints.crank_inertia * w1 ** 2)

    def crank_force(self) -> np.ndarray:
        """:math:`F_A = (f_{int}(q_n) - f_{ext} + M a_n + C v_n)_A` [N]: the force the crank
        exerts on the plate at t_n (summed over processes)."""
        G, tmp = self._vecs[4], self._vecs[5]
        self._static_residual(self.q_n, G)  # the state is q_n (no alpha interpolation)
        self.M.mult(self.acceleration, tmp)
        G.axpy(1.0, tmp)
        if self.C is not None:
            self.C.mult(self.v_n, tmp)
            G.axpy(1.0, tmp)
        F = self._joint_sum(G, self.dofs_A)
        self.set_state_to(self.q_n)
        return F

    def crank_torque(self) -> float:
        """Driver torque at t_n [N m]: :math:`\\tau = J_1\\ddot\\theta_1 + A'(\\theta_1)\\cdot F_A`
        (:meth:`crank_force`)."""
        F = self.crank_force()
        m = self.mech
        dA = m.crank_tip_derivative(m.crank_angle(self.t_n))
        eps = 1e-6
        acc1 = (m.crank_rate(self.t_n + eps) - m.crank_rate(self.t_n - eps)) / (2 * eps)
        return float(self.joints.crank_inertia * acc1 + dA @ F)


# ---- scene-level drivers -----------------------------------------------------------------
def static_solver(setup, options=None) -> MechanismStatic:
    """The mechanism's static solver for a built scene, the plate placed rigidly at
    ``dynamics.t_start`` with the rigid linkage's rocker angle."""
    solver = MechanismStatic(setup.model, setup.joints, options or setup.newton_options,
                             bc_dofs=setup.bc_dofs)
    solver.place(setup.plan.integrator.t_start)
    return solver


#: The static line search compares total potentials only while the Newton step's predicted
#: decrease :math:`|R\cdot\Delta|` is at least ``MERIT_FLOOR`` times the magnitude of the
#: potential's parts (:meth:`MechanismStatic._merit`); below, the residual norm decides.
#: The assembled potential's round-off was measured at 4e-15 of it (the coarse RSSR's
#: voltage stages, :math:`|\Pi|` = 7.7e-4 J: converged states differing by 3e-18 J); at
#: :math:`|R|` = 4e-8 N the converged full step (:math:`|R|` = 1e-11 N) was rejected as
#: "increasing" the potential by 3e-18 J and the search took quarter steps, four times
#: over: a Newton path, and its stopping point, decided by round-off.  1e-10 leaves a
#: factor 400 above that round-off at the smallest trial step (1/32).
MERIT_FLOOR = 1e-10

#: :meth:`_Border.adjoint_solve` uses the last factorization (of a Newton solve: made one
#: iterate before the converged state) only if it was made where the residual norm was
#: at most this many times the solver's tolerance; otherwise it factorizes at the state.
#: The adjoint with a tangent made elsewhere is that tangent's: measured on the coarse
#: RSSR ESL loop (tests/test_esl_reuse.py), the last iterates' factorizations, made at
#: residuals up to 1e-5 N, moved the design after three iterations by 3e-4 (relative)
#: against exact adjoints; with this bound the loops with and without stale steps agree.
ADJOINT_STALENESS = 1e3

#: The time step [s] of the central differences that start a mechanism's dynamics
#: (:func:`initial_state`); the dynamic adjoint differentiates the same discrete map.
#: Truncation (:math:`\propto\delta^2`) against the static solves' stopping error (the
#: residual's round-off floor, ~1e-11 N on the coarse RSSR, :math:`\propto 1/\delta^2` in
#: :math:`a_0`): measured on the coarse RSSR (12 x 6, atol 3e-11 N), :math:`a_0` at 1e-3 s
#: differs from its :math:`\delta \to 0` limit by 1.4e-5 (relative), and the two-step
#: objective's noise over 17 nearby designs is 2.7e-14 m rms at 1e-3 s against 2.3e-12 m
#: at 1e-4 s (8.95e-5 m objective: 3e-10 against 2.6e-8 of it); the 1e-4 s noise made
#: central differences of the objective disagree with the exact adjoint by up to 3.5e-4.
INITIAL_DELTA = 1e-3


def initial_state(static: MechanismStatic, program, t0: float, stages,
                  delta: float | None = None, warm=None):
    """The start of a mechanism's dynamic analysis: the static equilibrium at t0 (the
    scene's stages on the rigidly placed coupler, the voltage stage ending at Phi(t0)),
    and the velocity and acceleration of the quasi-static motion through it by central
    differences of two more static solves at t0 -+ delta:
    :math:`v_0 = (q_+ - q_-)/2\\delta`, :math:`a_0 = (q_+ - 2q_0 + q_-)/\\delta^2` (the same for
    :math:`\\theta_3`).  Starting on the quasi-static path keeps the start-up transient
    small.  Returns ``(q0, v0, a0, (th0, w0, b0))`` as local arrays / floats; the negative
    eigenvalues of the tangent at the equilibrium (its acceptance test) are left in
    ``static.initial_negatives``.

    ``warm = (q, theta3, negatives)``: the equilibrium at t0 of an earlier design (the
    last analysis of an optimization).  The equilibrium is then first sought from it in
    one step at Phi(t0) (:func:`warm_equilibrium`), the stages only if that fails: the
    same equilibrium (to the Newton tolerance) without the voltage ramp.
    """
    delta = INITIAL_DELTA if delta is None else delta
    with static.factorizing():  # differenced below: the full Newton's stopping points
        negatives = warm_equilibrium(static, program, t0, warm) if warm is not None else None
        if negatives is None:
            if warm is not None:
                static.place(t0)
            negatives = dynamics.initial_stages(static, stages, program, t0)
        static.polish()
        static.initial_negatives = negatives
        return _initial_motion(static, program, t0, delta)


def warm_equilibrium(static: MechanismStatic, program, t0: float, warm) -> int | None:
    """The static equilibrium at t0 and Phi(t0) from ``warm = (q, theta3, negatives)``
    (an equilibrium of an earlier design there) by one Newton solve, accepted as the
    stages' would be (``newton.run_stage``'s test: det F > 0 at every material point and
    the tangent's inertia that of the earlier equilibrium; the start itself is no
    equilibrium of this design, so its inertia is no reference).  Returns the negative
    eigenvalues, or None (the state is then undefined) if Newton fails or the test does."""
    q, theta3, negatives = warm
    static.x.array[:] = q
    static.theta3, static.time, static._t_done = theta3, t0, t0
    static.model.voltage.value = program(t0)
    ok, _, _ = static.solve()
    if ok:
        _, negative, failure = newton._acceptance(static, negatives)
        if failure is None:
            return negative
        LOG.debug(f"  initial state from the last design's: {failure}; the stages")
    else:
        LOG.debug("  initial state: Newton failed from the last design's; the stages")
    return None


def _initial_motion(static: MechanismStatic, program, t0: float, delta: float):
    """(q0, v0, a0, (th0, w0, b0)) from the equilibrium at t0 that ``static`` holds."""
    model = static.model
    q0, th0 = static.x.array.copy(), static.theta3
    sols = []
    for t in (t0 - delta, t0 + delta):
        static.x.array[:] = q0
        static.theta3, static._t_done, static.time = th0, t0, t
        model.voltage.value = program(t)
        ok = static.solve()[0] and static.polish()
        if not ok:
            raise RuntimeError(f"quasi-static solve at t = {t} s failed (initial velocity)")
        sols.append((static.x.array.copy(), static.theta3))
    static.x.array[:] = q0
    static.theta3, static.time, static._t_done = th0, t0, t0
    model.voltage.value = program(t0)
    static._sync(static.x)
    (qm, thm), (qp, thp) = sols
    v0, a0 = (qp - qm) / (2 * delta), (qp - 2 * q0 + qm) / delta**2
    return q0, v0, a0, (th0, (thp - thm) / (2 * delta), (thp - 2 * th0 + thm) / delta**2)


def analyse(setup, keep_states: bool = True, tape=None):
    """Dynamic analysis of a mechanism scene from t_start to t_end (see
    :func:`dynamics.analyse` for a plate).  Probe displacements are measured from where the points
    would be on the rigid linkage at the same instant (:func:`rigid_positions`); the
    trajectory's ``extra`` holds the rocker angle and rate, the joint and spin residuals,
    the driver torque and the accumulated driver work at every output instant.

    Returns (solver, trajectory, q0).
    """
    dyn = setup.plan.integrator
    program = dynamics.program_from_scene(setup.plan)
    t0 = dyn.t_start
    static = static_solver(setup)
    kept = dynamics.kept(setup)  # the last analysis's initial state and steps, or None
    keep = {} if kept is None else kept
    q0, v0, a0, (th0, w0, b0) = initial_state(static, program, t0, setup.stages,
                                              warm=keep.get("mechanism_initial")
                                              if FROM_PREVIOUS["initial"] else None)
    if static.initial_negatives is not None:
        keep["mechanism_initial"] = (q0.copy(), th0, static.initial_negatives)
    params, rayleigh, kv = dynamics.integrator_settings(dyn)
    solver = MechanismDynamic(setup.model, setup.joints, params, program, rayleigh,
                              setup.newton_options, bc_dofs=setup.bc_dofs, kelvin_voigt=kv)
    solver.set_bc_values(static.bc_values)
    solver.t_n = t0
    solver.set_initial(q0, v0, a0)
    solver.set_initial_rocker(th0, w0, b0)
    solver.tape = tape  # a dynamic_adjoint.Tape recording the steps, or None
    names = list(setup.probes)
    zero = {name: np.zeros(3) for name in names}
    solver.previous = keep.get("mechanism_steps")
    traj = dynamics.integrate(solver, dyn.t_end, dyn.dt, setup.probes, zero,
                              keep_states, dyn.max_cuts)
    if keep_states and kept is not None:
        keep["mechanism_steps"] = (list(traj.t), [q.copy() for q in traj.q],
                                   list(traj.extra["theta3"]))
    if names:
        pts = np.array([setup.probes[name] for name in names])
        for k, t in enumerate(traj.t):
            base = rigid_positions(setup.joints, pts, t)
            for i, name in enumerate(names):
                traj.probes[name][k] = (np.asarray(traj.probes[name][k]) - base[i]).tolist()
    worst = max(max(traj.extra["joint_residual_A"]), max(traj.extra["joint_residual_B"]))
    LOG.info(f"joint residuals <= {worst:.2e} m at every output instant")
    return solver, traj, q0
