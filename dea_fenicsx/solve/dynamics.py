"""Dynamics: mass matrix, Rayleigh damping, voltage programmes and generalized-alpha.

Semi-discrete equations (ANCF: a constant mass matrix, no velocity-dependent inertia)

.. math::  M\\ddot q + C\\dot q + f_{int}(q; \\Phi(t)) = f_{ext}(t), \\qquad
   M = T^T\\Big[\\int_A \\rho \\sum_g w_g (\\delta r_0 + z_g \\delta d)\\cdot
   (r_0 + z_g d)\\, dA\\Big] T,

from the same kinematics (two Gauss points in z integrate it exactly), with Rayleigh
damping :math:`C = a_M M + a_K K_0` (:math:`K_0` the tangent of the initial state) or
Kelvin-Voigt damping on the Green strain rate (:class:`_KelvinVoigt`).

Generalized-alpha (Chung & Hulbert 1993) with spectral radius :math:`\\rho_\\infty`:
:math:`\\alpha_m = (2\\rho_\\infty - 1)/(\\rho_\\infty + 1)`,
:math:`\\alpha_f = \\rho_\\infty/(\\rho_\\infty + 1)`,
:math:`\\gamma = 1/2 - \\alpha_m + \\alpha_f`,
:math:`\\beta = (1 - \\alpha_m + \\alpha_f)^2/4`; the balance is imposed at
:math:`t_{n+1-\\alpha_f}`:

.. math::  M a_{n+1-\\alpha_m} + C v_{n+1-\\alpha_f} + f_{int}(q_{n+1-\\alpha_f};
   \\Phi(t_{n+1-\\alpha_f})) = f_{ext}(t_{n+1-\\alpha_f}),

:math:`x_{n+1-\\alpha} = (1-\\alpha)x_{n+1} + \\alpha x_n`, with the Newmark updates
:math:`q_{n+1} = q_n + h v_n + h^2[(1/2-\\beta)a_n + \\beta a_{n+1}]`,
:math:`v_{n+1} = v_n + h[(1-\\gamma)a_n + \\gamma a_{n+1}]`.  The unknown is
:math:`q_{n+1}`; Newton's tangent is :math:`(1-\\alpha_f)K + (1-\\alpha_m)/(\\beta h^2) M +
(1-\\alpha_f)\\gamma/(\\beta h) C`.  :math:`\\rho_\\infty = 1` is the energy-conserving
trapezoidal rule (for linear problems); :math:`\\alpha_m = \\alpha_f = 0` gives Newmark.

``scheme = "arnold_bruls"`` (Arnold & Bruls 2007, the form for flexible multibody
systems) imposes the balance at :math:`t_{n+1}` with the true acceleration
:math:`\\ddot q_{n+1}`, :math:`M\\ddot q_{n+1} + C v_{n+1} + f_{int}(q_{n+1}) = f_{ext}(t_{n+1})`,
and carries the alpha weights in the Newmark acceleration variable only:
:math:`(1-\\alpha_m) a_{n+1} + \\alpha_m a_n = (1-\\alpha_f)\\ddot q_{n+1} + \\alpha_f\\ddot q_n`.
It never evaluates forces at a linear interpolation of two positions, which under large
rigid rotations (a mechanism's coupler) is a spuriously strained state; tangent
:math:`K + (1-\\alpha_m)/((1-\\alpha_f)\\beta h^2) M + \\gamma/(\\beta h) C`.  With
:math:`\\alpha_f = 0` (:math:`\\rho_\\infty = 0`) both schemes are the same.
A step whose Newton solve fails is retried with half the step (sub-steps), a bounded
number of times.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import ufl

from dea_fenicsx.base import interrupt
from dea_fenicsx.base.plan import IntegratorSpec, as_plan
from dea_fenicsx.physics import jit, kinematics
from dea_fenicsx.solve import newton

LOG = logging.getLogger(__name__)  # progress at INFO (the CLI shows it, rank 0)

#: Keep a plate setup's solvers of the dynamic analysis across its analyses
#: (:func:`analyse`; e.g. the outer cycles of the ESL loop): nothing (forms, matrices,
#: mass matrix, SNES, the kept factorization's objects) is built again, and a
#: design-independent initial state (no voltage in any static stage) is solved once.
#: False builds everything anew for every analysis (as before; ``demos/bench_esl.py``).
#: (A mechanism's analysis, :func:`mechanism.analyse`, builds its solvers anew, but
#: keeps here the last analysis's initial equilibrium and trajectory to start from:
#: ``mechanism.FROM_PREVIOUS``.)
KEEP_ACROSS_ANALYSES = True


def kept(setup) -> dict:
    """The objects kept for ``setup``'s analyses (held by its model, so they live as long
    as it does), or None with :data:`KEEP_ACROSS_ANALYSES` off."""
    if not KEEP_ACROSS_ANALYSES:
        return None
    return setup.model.__dict__.setdefault("_dynamics_kept", {})


@dataclass(frozen=True)
class VoltageProgram:
    """:math:`\\Phi(t)` [V]: 'constant' (amplitude), 'ramp' (0 to amplitude over ramp_time,
    then constant), 'sine' (offset + amplitude sin(2 pi f t)), 'table' (linear
    interpolation of (times, values), constant outside)."""

    kind: str = "constant"
    amplitude: float = 0.0
    frequency: float = 1.0
    offset: float = 0.0
    ramp_time: float = 1.0
    times: tuple = ()
    values: tuple = ()

    def __call__(self, t: float) -> float:
        if self.kind == "constant":
            return self.amplitude
        if self.kind == "ramp":
            return self.amplitude * min(max(t / self.ramp_time, 0.0), 1.0)
        if self.kind == "sine":
            return self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency * t)
        if self.kind == "table":
            return float(np.interp(t, self.times, self.values))
        raise ValueError(f"unknown voltage programme '{self.kind}'")


@dataclass(frozen=True)
class AlphaParameters:
    """Generalized-alpha coefficients from the spectral radius (or Newmark's)."""

    alpha_m: float
    alpha_f: float
    gamma: float
    beta: float

    @classmethod
    def from_rho(cls, rho_inf: float) -> AlphaParameters:
        am = (2 * rho_inf - 1) / (rho_inf + 1)
        af = rho_inf / (rho_inf + 1)
        return cls(am, af, 0.5 - am + af, 0.25 * (1 - am + af) ** 2)

    @classmethod
    def newmark(cls, gamma: float = 0.5, beta: float = 0.25) -> AlphaParameters:
        return cls(0.0, 0.0, gamma, beta)


def mass_matrix(model):
    """The constant mass matrix on Q, :math:`T^T M_b T` (PETSc)."""
    import dolfinx.fem.petsc as fp

    space = model.space
    u, v = ufl.TrialFunction(space.W), ufl.TestFunction(space.W)
    u0, ud = ufl.as_vector([u[i] for i in range(3)]), ufl.as_vector([u[3 + i] for i in range(3)])
    v0, vd = ufl.as_vector([v[i] for i in range(3)]), ufl.as_vector([v[3 + i] for i in range(3)])
    rho = model.material.rho
    dx = ufl.Measure("dx", domain=space.mesh,
                     metadata={"quadrature_degree": model.quadrature_degree + 2})
    m = sum(wz * rho * ufl.dot(u0 + z * ud, v0 + z * vd)
            for z, wz in kinematics.thickness_rule(model.H, 2)) * dx
    Mb = fp.assemble_matrix(jit.form(m))
    Mb.assemble()
    return space.restrict_matrix(Mb) if space.T is not None else Mb


class GeneralizedAlphaSolver(newton.NewtonSolver):
    """Newton on :math:`q_{n+1}` for one generalized-alpha step (see the module docstring).

    The SNES unknown is a vector of its own; the model's state ``space.q`` holds the
    alpha-state :math:`q_{n+1-\\alpha_f}` during the assembly.
    """

    def __init__(self, model, bc_dofs, params: AlphaParameters, program: VoltageProgram,
                 rayleigh=(0.0, 0.0), options=None, kelvin_voigt: float = 0.0,
                 scheme: str = "chung_hulbert"):
        if scheme not in ("chung_hulbert", "arnold_bruls"):
            raise ValueError(f"unknown generalized-alpha scheme '{scheme}'")
        super().__init__(model, bc_dofs, options, prefix="dea_dynamic_")
        self.scheme = scheme
        self._ab = scheme == "arnold_bruls"
        self.kv = _KelvinVoigt(model, kelvin_voigt) if kelvin_voigt > 0 else None
        self.p, self.program = params, program
        self.M = mass_matrix(model)
        self.q_state = self.x  # the model's state vector (alpha-state during assembly)
        self.x = self.q_state.copy()  # the SNES unknown q_{n+1}
        self.q_n = self.q_state.copy()
        self.v_n = self.q_state.duplicate()
        self.a_n = self.q_state.duplicate()
        self.v_n.set(0.0)
        self.a_n.set(0.0)
        self.qdd_n = self.q_state.duplicate()  # true acceleration (Arnold-Bruls state)
        self.qdd_n.set(0.0)
        self.h = 1.0
        self.t_n = 0.0
        self.tape = None  # a dynamic_adjoint.Tape recording the accepted steps, or None
        # work vectors of the residual (a hot path: no allocation per call)
        self._work, self._acc, self._tmp, self._vel = (self.q_state.duplicate()
                                                      for _ in range(4))
        a_m, a_k = rayleigh
        self.C = None
        if a_m or a_k:
            self._assemble_tangent_form()
            K0 = model.space.restrict_matrix(self.Kb).copy()
            K0.scale(a_k)
            K0.axpy(a_m, self.M, structure=K0.Structure.SUBSET_NONZERO_PATTERN)
            self.C = K0

    # kinematics of the step
    def _accel(self, x, out) -> None:
        """:math:`a_{n+1}(x) = (x - q_n - h v_n)/(\\beta h^2) - (1/(2\\beta) - 1) a_n`."""
        p, h = self.p, self.h
        x.copy(out)
        out.axpy(-1.0, self.q_n)
        out.axpy(-h, self.v_n)
        out.scale(1.0 / (p.beta * h * h))
        out.axpy(-(0.5 / p.beta - 1.0), self.a_n)

    def _velocity(self, a_new, out) -> None:
        """:math:`v_{n+1} = v_n + h[(1-\\gamma) a_n + \\gamma a_{n+1}]`."""
        self.v_n.copy(out)
        out.axpy(self.h * (1 - self.p.gamma), self.a_n)
        out.axpy(self.h * self.p.gamma, a_new)

    def _sync(self, x) -> None:
        af = 0.0 if self._ab else self.p.alpha_f
        x.copy(self.q_state)
        self.q_state.scale(1 - af)
        self.q_state.axpy(af, self.q_n)
        self.model.space.q.x.scatter_forward()
        self.model.space.prolong()

    def _true_accel(self, a_new, out) -> None:
        """Arnold-Bruls: :math:`\\ddot q_{n+1} = ((1-\\alpha_m) a_{n+1} + \\alpha_m a_n -
        \\alpha_f\\ddot q_n)/(1-\\alpha_f)`."""
        p = self.p
        a_new.copy(out)
        out.scale((1 - p.alpha_m) / (1 - p.alpha_f))
        out.axpy(p.alpha_m / (1 - p.alpha_f), self.a_n)
        out.axpy(-p.alpha_f / (1 - p.alpha_f), self.qdd_n)

    def _add_residual_terms(self, x, F) -> None:
        """F += M a_{n+1-alpha_m} (+ C v_{n+1-alpha_f}, + the Kelvin-Voigt force); for
        Arnold-Bruls F += M qdd_{n+1} + C v_{n+1} (+ Kelvin-Voigt at v_{n+1})."""
        p = self.p
        a, acc, tmp, v = self._work, self._acc, self._tmp, self._vel
        self._accel(x, a)
        af = 0.0 if self._ab else p.alpha_f
        if self.kv is not None or self.C is not None:
            self._velocity(a, v)  # v_{n+1}, then the alpha-state velocity
            v.scale(1 - af)
            v.axpy(af, self.v_n)
        if self.kv is not None:
            self.kv.residual(v, F)
        if self._ab:
            self._true_accel(a, acc)
        else:
            a.copy(acc)
            acc.scale(1 - p.alpha_m)
            acc.axpy(p.alpha_m, self.a_n)
        self.M.mult(acc, tmp)
        F.axpy(1.0, tmp)
        if self.C is not None:
            self.C.mult(v, tmp)
            F.axpy(1.0, tmp)

    def _add_tangent_terms(self, J) -> None:
        c_k, c_m, c_c = self._tangent_coefficients()
        if c_k != 1.0:
            J.scale(c_k)
        J.axpy(c_m, self.M, structure=J.Structure.SUBSET_NONZERO_PATTERN)
        if self.C is not None:
            J.axpy(c_c, self.C, structure=J.Structure.SUBSET_NONZERO_PATTERN)
        if self.kv is not None:
            self.kv.add_tangent(J, c_k, c_c)

    def _tangent_coefficients(self) -> tuple[float, float, float]:
        """(c_k, c_m, c_c): :math:`J = c_k K + c_m M + c_c C` of one step."""
        p, h = self.p, self.h
        if self._ab:  # d/dq_{n+1} of M qdd_{n+1} + C v_{n+1} + f(q_{n+1})
            c_k, c_m = 1.0, (1 - p.alpha_m) / ((1 - p.alpha_f) * p.beta * h * h)
        else:
            c_k, c_m = 1 - p.alpha_f, (1 - p.alpha_m) / (p.beta * h * h)
        return c_k, c_m, c_k * p.gamma / (p.beta * h)

    def supports_reuse(self) -> bool:
        """Kelvin-Voigt damping has no matrix-free action: such a solver factorizes."""
        return self.kv is None

    def _add_action_terms(self, v, y) -> None:
        """``y = c_k K v + c_m M v + c_c C v`` (Kelvin-Voigt damping has no matrix-free
        action: such a solver does not reuse factorizations)."""
        if self.kv is not None:
            raise NotImplementedError("no matrix-free tangent with Kelvin-Voigt damping")
        c_k, c_m, c_c = self._tangent_coefficients()
        if c_k != 1.0:
            y.scale(c_k)
        tmp = self._tmp
        self.M.mult(v, tmp)
        y.axpy(c_m, tmp)
        if self.C is not None:
            self.C.mult(v, tmp)
            y.axpy(c_c, tmp)

    # one step
    def step(self, h: float) -> tuple[bool, int]:
        """Advance from :math:`t_n` by ``h``; on success the state moves to :math:`t_{n+1}`."""
        p = self.p
        self.h = h
        t_alpha = self.t_n + (1 if self._ab else 1 - p.alpha_f) * h
        self.model.voltage.value = self.program(t_alpha)
        # predictor: constant acceleration
        self.q_n.copy(self.x)
        self.x.axpy(h, self.v_n)
        self.x.axpy(0.5 * h * h, self.a_n)
        self.x.array[self.bc_local] = self.bc_values
        if self.reusing:  # the step tangent changes slowly: keep its factorization
            ok, its = self.enable_reuse().solve(self._atol, rtol=self.options.rtol,
                                                max_it=self.options.max_it)
            if ok:
                self.reuse.end_problem()
        else:
            self.snes.solve(None, self.x)
            its = self.snes.getIterationNumber()
            self.iterations += its
            ok = self.snes.getConvergedReason() > 0 and bool(np.isfinite(self.x.array_r).all())
        if ok:
            if self.tape is not None:  # the step (t_n, h, q_n, v_n, a_n -> q_{n+1})
                self.tape.record_step(self)
            self._advance()
            self.t_n += h
        self.set_state_to(self.q_n)
        return ok, its

    def _advance(self) -> None:
        """Move the step state to the converged q_{n+1} (self.x): v, a (and qdd)."""
        a_new, v_new = self.x.duplicate(), self.x.duplicate()
        self._accel(self.x, a_new)
        self._velocity(a_new, v_new)
        if self._ab:
            qdd = self.x.duplicate()
            self._true_accel(a_new, qdd)
            qdd.copy(self.qdd_n)
            qdd.destroy()
        self.x.copy(self.q_n)
        v_new.copy(self.v_n)
        a_new.copy(self.a_n)
        a_new.destroy()
        v_new.destroy()

    @property
    def acceleration(self):
        """The acceleration at t_n: the true one for Arnold-Bruls, else the Newmark
        acceleration variable a_n."""
        return self.qdd_n if self._ab else self.a_n

    def set_initial(self, q, v, a) -> None:
        """Initial state at t_n (local arrays): position, velocity and acceleration (both
        Newmark's variable and the true acceleration start from ``a``)."""
        n = len(self.q_n.array)
        for vec, val in ((self.q_n, q), (self.v_n, v), (self.a_n, a), (self.qdd_n, a)):
            vec.array[:] = np.asarray(val)[:n]
        self.set_state_to(self.q_n)

    def snapshot(self) -> tuple:
        """Copies of the step state (q_n, v_n, a_n, qdd_n, t_n) for :meth:`restore`."""
        return (self.q_n.copy(), self.v_n.copy(), self.a_n.copy(), self.qdd_n.copy(), self.t_n)

    def restore(self, snap) -> None:
        """Return to a :meth:`snapshot` (the vectors of the snapshot are released)."""
        for src, dst in zip(snap[:4], (self.q_n, self.v_n, self.a_n, self.qdd_n), strict=True):
            src.copy(dst)
            src.destroy()
        self.t_n = snap[4]
        if self.tape is not None:  # a rejected step leaves the tape
            self.tape.rewind(self.t_n)
        self.set_state_to(self.q_n)

    def record(self) -> dict:
        """Extra scalars recorded at every output instant (none for a plain plate)."""
        return {}

    def set_state_to(self, q) -> None:
        """Put ``q`` into the model's state (for probes and energies)."""
        q.copy(self.q_state)
        self.model.space.q.x.scatter_forward()
        self.model.space.prolong()

    def kinetic_energy(self) -> float:
        """:math:`\\frac12 v_n^T M v_n`."""
        Mv = self.v_n.duplicate()
        self.M.mult(self.v_n, Mv)
        e = 0.5 * Mv.dot(self.v_n)
        Mv.destroy()
        return float(e)


class _KelvinVoigt:
    """Kelvin-Voigt damping on the Green strain rate (Chrono's single-term damping analogue).

    Viscous second Piola-Kirchhoff stress :math:`S_v = 2\\alpha_d\\mu\\dot E`,
    :math:`\\dot E = \\mathrm{sym}(F^T\\dot F)`, with :math:`\\dot F` built from the velocity
    fields like :math:`F` from the positions; the force
    :math:`\\int\\sum_g w_g S_v : \\mathrm{sym}(F^T\\delta F)\\,dA` and its derivatives with
    respect to the state and the velocity come from UFL.  Shear-type only: a volumetric
    viscosity with the nearly incompressible bulk modulus would freeze the film.
    """

    def __init__(self, model, alpha_d: float):
        import dolfinx.fem as fem
        import dolfinx.fem.petsc as fp

        space = model.space
        self.space = space
        self.vel = fem.Function(space.W)
        w, W = space.w, space.W
        r0, d = space.fields
        split = lambda f: (ufl.as_vector([f[i] for i in range(3)]),  # noqa: E731
                           ufl.as_vector([f[3 + i] for i in range(3)]))
        v0, vd = split(self.vel)
        t0, td = split(ufl.TestFunction(W))
        dx = ufl.Measure("dx", domain=space.mesh,
                         metadata={"quadrature_degree": model.quadrature_degree})
        form = 0
        for z, wz in kinematics.thickness_rule(model.H, model.thickness_points):
            F = kinematics.deformation_gradient(r0, d, z)
            Edot = ufl.sym(F.T * kinematics.deformation_gradient(v0, vd, z))
            dE = ufl.sym(F.T * kinematics.deformation_gradient(t0, td, z))
            form += wz * 2 * alpha_d * model.material.mu * ufl.inner(Edot, dE)
        r = form * dx
        du = ufl.TrialFunction(W)
        self.r_form = jit.form(r)
        self.kw_form = jit.form(ufl.derivative(r, w, du))
        self.kv_form = jit.form(ufl.derivative(r, self.vel, du))
        self.rb = fp.create_vector(W)
        self.Kw = fp.create_matrix(self.kw_form)
        self.Kv = fp.create_matrix(self.kv_form)
        self.Qw = self.Qv = None
        self._out = None

    def _set_velocity(self, v_q) -> None:
        if self.space.T is None:
            v_q.copy(self.vel.x.petsc_vec)
        else:
            self.space.T.mult(v_q, self.vel.x.petsc_vec)
        self.vel.x.scatter_forward()

    def residual(self, v_alpha, F) -> None:
        """F += T^T r_v(q_alpha, v_alpha)."""
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        self._set_velocity(v_alpha)
        with self.rb.localForm() as loc:
            loc.set(0.0)
        fp.assemble_vector(self.rb, self.r_form)
        self.rb.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self._out is None:
            self._out = F.duplicate()
        self.space.restrict_vector(self.rb, self._out)
        F.axpy(1.0, self._out)

    def add_tangent(self, J, c_state: float, c_velocity: float) -> None:
        """J += c_state dr_v/dq + c_velocity dr_v/dv (the velocity of the last residual)."""
        import dolfinx.fem.petsc as fp

        for K, form in ((self.Kw, self.kw_form), (self.Kv, self.kv_form)):
            K.zeroEntries()
            fp.assemble_matrix(K, form)
            K.assemble()
        self.Qw = self.space.restrict_matrix(self.Kw, self.Qw)
        self.Qv = self.space.restrict_matrix(self.Kv, self.Qv)
        J.axpy(c_state, self.Qw, structure=J.Structure.SUBSET_NONZERO_PATTERN)
        J.axpy(c_velocity, self.Qv, structure=J.Structure.SUBSET_NONZERO_PATTERN)


class DynamicsStopped(RuntimeError):
    """A time integration that stopped early: ``trajectory`` holds the output instants up
    to the last converged one, ``status`` the stop status (``stepping.STATUS_*``)."""

    def __init__(self, message: str, trajectory=None, status: str = "diverged"):
        super().__init__(message)
        self.trajectory, self.status = trajectory, status


@dataclass
class Trajectory:
    """Time history at the output instants (full states kept for the ESL)."""

    t: list = field(default_factory=list)
    voltage: list = field(default_factory=list)
    probes: dict = field(default_factory=dict)  # name -> list of [ux, uy, uz]
    velocity: dict = field(default_factory=dict)  # name -> list of [vx, vy, vz]
    kinetic: list = field(default_factory=list)
    potential: list = field(default_factory=list)
    q: list = field(default_factory=list)
    v: list = field(default_factory=list)
    a: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)  # name -> list (solver.record())
    min_J: list = field(default_factory=list)  # smallest det F over the material points
    newton_iterations: int = 0
    cuts: int = 0
    rejected: int = 0  # converged steps rejected for det F <= 0
    seconds: float = 0.0
    # negative eigenvalues of the static tangent at the initial state (the acceptance
    # test of the initial stages), None if no stage ran
    initial_negatives: int | None = None


def integrate(solver: GeneralizedAlphaSolver, t_end: float, dt: float, probes=None,
              baseline=None, keep_states: bool = True, max_cuts: int = 6) -> Trajectory:
    """Integrate from ``solver.t_n`` to ``t_end`` with output every ``dt``.

    Each output interval is crossed with one step or, if Newton fails, with sub-steps of
    half the size (at most ``max_cuts`` halvings); if even those fail, RuntimeError.
    A converged step is accepted only if :math:`\\det F > 0` at every material point of
    :math:`q_{n+1}` (:meth:`model.PlateModel.min_jacobian`); otherwise it is rejected and
    cut like a failed one.  (The inertia of the effective dynamic tangent, mass-dominated,
    is no stability measure: it is not tested.)
    ``probes``: name -> reference point (x, y); displacements from ``baseline`` (name ->
    position).  Progress is logged at INFO.
    """
    space = solver.model.space
    names = list(probes or {})
    pts = np.array([probes[n] for n in names]) if names else np.zeros((0, 2))
    traj = Trajectory(probes={n: [] for n in names}, velocity={n: [] for n in names})
    t0 = time.perf_counter()

    def record():
        traj.t.append(solver.t_n)
        traj.voltage.append(solver.program(solver.t_n))
        if names:
            r = space.evaluate(pts)
            solver.set_state_to(solver.v_n)
            v = space.evaluate(pts)
            solver.set_state_to(solver.q_n)
            for i, n in enumerate(names):
                traj.probes[n].append((r[i] - baseline[n]).tolist())
                traj.velocity[n].append(v[i].tolist())
        solver.model.voltage.value = solver.program(solver.t_n)
        traj.kinetic.append(solver.kinetic_energy())
        traj.potential.append(solver.model.energies()["total"])
        traj.min_J.append(solver.model.min_jacobian())
        for key, val in solver.record().items():
            traj.extra.setdefault(key, []).append(val)
        if getattr(solver, "tape", None) is not None:
            solver.tape.mark_output()
        if keep_states:
            traj.q.append(solver.q_n.array.copy())
            traj.v.append(solver.v_n.array.copy())
            traj.a.append(solver.acceleration.array.copy())

    record()
    n_out = int(round((t_end - solver.t_n) / dt))
    for _ in range(n_out):
        target = solver.t_n + dt
        h, cuts = dt, 0
        while solver.t_n < target - 1e-12 * dt:
            interrupt.check()  # SIGINT/SIGTERM: stop here, outside PETSc
            h = min(h, target - solver.t_n)
            snap = solver.snapshot()
            ok, its = solver.step(h)
            traj.newton_iterations += its
            why = "Newton did not converge"
            if ok:  # acceptance: no inverted material at q_{n+1} (the model's state now)
                min_J = solver.model.min_jacobian()
                if not min_J > 0:
                    ok, why = False, (f"the converged state has det F <= 0 at a material "
                                      f"point (min det F = {min_J:.3e}: inverted material)")
                    traj.rejected += 1
            if not ok:
                solver.restore(snap)
                cuts += 1
                traj.cuts += 1
                h /= 2
                LOG.info(f"  step at t = {solver.t_n:.6g} s failed ({why}); h = {h:.3g} s")
                if cuts > max_cuts:
                    traj.seconds = time.perf_counter() - t0
                    raise DynamicsStopped(f"time step failed at t = {solver.t_n:.6g} s even "
                                          f"with h = {h:.3g} s: {why}", traj)
            else:
                for vec in snap[:4]:
                    vec.destroy()
        solver.t_n = target
        record()
        LOG.info(f"t = {solver.t_n:.5g} s  voltage = {traj.voltage[-1]:.5g} V  "
            f"Newton its so far {traj.newton_iterations}")
    traj.seconds = time.perf_counter() - t0
    return traj


def program_from_scene(scene) -> VoltageProgram:
    """The voltage programme of the [voltage] section of a plan (or of a scene)."""
    v = as_plan(scene).voltage
    return VoltageProgram(v.program, v.value, v.frequency, v.offset, v.ramp_time,
                          tuple(v.table_time), tuple(v.table_value))


def initial_stages(solver, stages, program: VoltageProgram, t0: float) -> int | None:
    """Run a scene's static stages on ``solver`` to the state a dynamic analysis starts
    from at t0: the voltage stage ends at Phi(t0) (and is skipped if that is 0).
    Returns the negative eigenvalues of the tangent at the final state (the last stage's
    acceptance test), or None if no stage ran.

    Raises:
        RuntimeError: if a stage does not converge.
    """
    negatives = None
    for st in _initial_stage_list(stages, program, t0):
        res = newton.run_stage(solver, st, log=LOG.info)
        if res.status != newton.STATUS_OK:
            raise RuntimeError(f"initial static stage '{st.name}' failed: {res.message}")
        negatives = res.negative_eigenvalues
    return negatives


def _initial_stage_list(stages, program: VoltageProgram, t0: float) -> list:
    """The stages :func:`initial_stages` runs (the voltage stage ending at Phi(t0),
    dropped if that is 0)."""
    import dataclasses

    out = []
    for st in stages:
        if st.name == "voltage":
            if program(t0) == 0.0:
                continue
            st = dataclasses.replace(st, voltage=(0.0, program(t0)))
        out.append(st)
    return out


def design_independent(stages) -> bool:
    """Whether static ``stages`` end in a state independent of the electrode: no
    voltage in any of them (the electrode enters the energy only times the voltage)."""
    return all(st.voltage == (0.0, 0.0) for st in stages)


def integrator_settings(spec):
    """(AlphaParameters, Rayleigh (a_M, a_K), Kelvin-Voigt alpha_d) of a plan's
    :class:`base.plan.IntegratorSpec` (or of a plan, or a scene)."""
    if not isinstance(spec, IntegratorSpec):
        spec = as_plan(spec).integrator
    params = (AlphaParameters.newmark() if spec.scheme == "newmark"
              else AlphaParameters.from_rho(spec.rho_inf))
    return params, spec.rayleigh, spec.kelvin_voigt


def analyse(setup, keep_states: bool = True, tape=None):
    """Dynamic analysis of a built plate scene: the static stages before the voltage
    (prestretch, loads; then the voltage Phi(t_start) if it is not zero), then
    generalized-alpha from t_start to t_end.  (A scene with a [mechanism]:
    :func:`mechanism.analyse`; either through :func:`problem.analyse_dynamics`.)

    Returns (solver, trajectory, static_state) with probe displacements measured from the
    state at t_start.  ``tape``: a :class:`dynamic_adjoint.Tape` that records the steps.
    """
    plan = setup.plan
    dyn = plan.integrator
    program = program_from_scene(plan)
    t_start = dyn.t_start
    keep = kept(setup)
    if keep is None:
        keep = {}  # (nothing kept beyond this analysis)
    static = keep.get("static")
    if static is None:
        static = newton.NewtonSolver(setup.model, setup.bc_dofs, setup.newton_options)
    stages = _initial_stage_list(setup.stages, program, t_start)
    if "initial" in keep:  # (design-independent: solved by an earlier analysis)
        q_init, bc_init, negatives = keep["initial"]
        static.x.array[:] = q_init
        static.set_bc_values(bc_init)
        static._sync(static.x)
    else:
        negatives = initial_stages(static, setup.stages, program, t_start)
        if design_independent(stages):
            keep["initial"] = (static.x.array.copy(), static.bc_values.copy(), negatives)
    q0 = static.x.array.copy()
    params, rayleigh, kv = integrator_settings(dyn)
    solver = keep.get("dynamic")
    if solver is None:
        solver = GeneralizedAlphaSolver(setup.model, setup.bc_dofs, params, program, rayleigh,
                                        setup.newton_options, kelvin_voigt=kv)
    keep["static"] = static
    if rayleigh[1] == 0.0:  # (the damping a_K K_0 is design-dependent: built anew)
        keep["dynamic"] = solver
    if solver.reuse is not None:
        # the first step factorizes, as a new solver's does: the analysis repeats a fresh
        # one's solves (so a resumed ESL loop, whose solvers are new, gives the same answers)
        solver.reuse.invalidate()
    solver.set_bc_values(static.bc_values)
    solver.set_initial(q0, np.zeros_like(q0), np.zeros_like(q0))
    solver.t_n = t_start
    solver.tape = tape
    names = list(setup.probes)
    base = dict(zip(names, setup.space.evaluate(np.array([setup.probes[n] for n in names])),
                    strict=True)) if names else {}
    traj = integrate(solver, dyn.t_end, dyn.dt, setup.probes, base, keep_states, dyn.max_cuts)
    traj.initial_negatives = negatives
    return solver, traj, q0
