"""Adjoint sensitivities of probe objectives with respect to the electrode level set.

At a converged static state :math:`R(q; \\varphi) = 0` and an objective :math:`J(q)`,

.. math::  K \\lambda = \\partial J/\\partial q \\;(\\lambda_i = 0 \\text{ on Dirichlet DOFs}),
   \\qquad \\frac{dJ}{d\\varphi_v} = -\\lambda^T \\frac{\\partial R}{\\partial \\varphi_v}
   = -\\frac{\\partial^2 \\Pi}{\\partial w\\, \\partial \\varphi}[T\\lambda, \\psi_v],

where :math:`K` is the converged tangent (symmetric: the adjoint reuses the Newton
solver's last MUMPS factorization instead of factorizing again) and the mixed second
derivative of the same energy :math:`\\Pi` is taken by UFL.  Only the electrostatic
term depends on :math:`\\varphi`, so

.. math::  \\frac{dJ}{d\\varphi}(x) = -\\delta_s(\\varphi(x))\\, e_\\lambda(x), \\qquad
   e_\\lambda = \\sum_g w_g \\frac{\\partial \\Omega_e(F(z_g))}{\\partial w}[T\\lambda]

(the adjoint electrostatic work density).  :math:`e_\\lambda` is defined on the whole
design domain, which is what the normal velocity uses (natural velocity extension).

Objectives (a load case's objective is one of these; sums over load cases are weighted
sums of their values and gradients):

* ``probe_displacement``: :math:`J = d\\cdot(r(X_p) - r_{base})`, linear in q;
* ``probe_distance``: :math:`J = |r(X_A) - r(X_B)|`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl

from dea_fenicsx.physics import forms, jit, kinematics
from dea_fenicsx.physics.forms import point_dofs


@dataclass(frozen=True)
class Objective:
    """A probe objective.  ``kind``: 'probe_displacement' (``points[0]``, ``direction``) or
    'probe_distance' (``points[0]``, ``points[1]``); points are reference vertices."""

    kind: str
    points: tuple
    direction: tuple = (1.0, 0.0, 0.0)

    def value_and_gradient(self, space: kinematics.PlateSpace, baseline: np.ndarray | None = None):
        """:math:`J` and :math:`\\partial J/\\partial q` (a local array on Q, owned + ghosts).

        ``baseline``: reference positions of the points (subtracted for the displacement
        objective; constant with respect to the design).
        """
        r = space.evaluate(np.array(self.points))
        n_local = len(space.q.x.array)
        g = np.zeros(n_local)
        if self.kind == "probe_displacement":
            d = np.asarray(self.direction, float)
            base = np.zeros(3) if baseline is None else baseline[0]
            value = float(d @ (r[0] - base))
            _add_point(space, g, self.points[0], d)
        elif self.kind == "probe_distance":
            diff = r[0] - r[1]
            value = float(np.linalg.norm(diff))
            n = diff / value
            _add_point(space, g, self.points[0], n)
            _add_point(space, g, self.points[1], -n)
        else:
            raise ValueError(f"unknown objective '{self.kind}'")
        return value, g


def scene_objective(plan, scale: float) -> Objective:
    """The objective of a scene's ``[optimization]`` (``plan``: a :class:`base.plan.Plan`):
    its probes as reference vertices (frame points over ``scale``, the setup's
    :math:`\\lambda_p` or 1), its kind and direction -- the optimizer's objective, also the
    one a re-analysis of its design evaluates (``design.sharp``)."""
    o = plan.optimization
    pts = {p.name: (p.at[0] / scale, p.at[1] / scale) for p in plan.probe}
    if o.objective == "probe_displacement":
        return Objective("probe_displacement", (pts[o.probes[0]],), tuple(o.direction))
    return Objective("probe_distance", (pts[o.probes[0]], pts[o.probes[1]]))


def _add_point(space, g, point, vector):
    for comp in range(3):
        dofs = point_dofs(space, point, "r", comp)
        g[dofs] += vector[comp]


class Sensitivity:
    """Adjoint solve and level-set sensitivities for a :class:`model.PlateModel`.

    The forms (built once) are the mixed derivative
    :math:`\\partial^2\\Pi/\\partial w\\partial\\varphi[\\lambda_b, \\psi]`, the work density
    :math:`\\int e_\\lambda \\psi\\, dA`, the lumped mass :math:`\\int\\psi\\, dA` and the
    volume derivative :math:`\\int \\delta_s(\\varphi) \\psi\\, dA`.
    """

    def __init__(self, model):
        import dolfinx.fem as fem

        if model.phi is None:
            raise ValueError("sensitivities need a level-set electrode")
        self.model = model
        space = model.space
        self.lam = fem.Function(space.Q)
        self.lam_b = fem.Function(space.W) if space.T is not None else self.lam
        psi = ufl.TestFunction(model.V_phi)
        md = {"quadrature_degree": model.quadrature_degree}
        dx = ufl.Measure("dx", domain=space.mesh, metadata=md)
        w = space.w
        # (on the in-plane subspace the enhanced plate's beta-only energy: model.energy_ufl)
        Pi, W_es = model.energy_ufl(space.subspace)
        mixed = ufl.derivative(ufl.derivative(Pi, w, self.lam_b), model.phi, psi)
        self.mixed_form = jit.form(mixed)
        density = ufl.derivative(W_es, w, self.lam_b)
        self.density_form = jit.form(density * psi * dx)
        self.mass_form = jit.form(psi * dx)
        h_s = forms.heaviside(model.phi, model.heaviside_width, model.heaviside_floor)
        self.volume_form = jit.form(ufl.derivative(h_s * dx, model.phi, psi))

    def _vertex_vector(self, form) -> np.ndarray:
        import dolfinx.fem.petsc as fp
        from petsc4py import PETSc

        vec = fp.assemble_vector(form)
        vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        out = vec.array.copy()
        vec.destroy()
        return out

    def adjoint(self, solver, dJdq: np.ndarray, refactor: bool = False,
                guess: np.ndarray | None = None) -> None:
        """Solve the adjoint system with the solver's factorization (``solver.adjoint_solve``:
        :math:`K\\lambda = \\partial J/\\partial q` for a plate, the bordered system of
        plate and rocker angle for a mechanism, :class:`mechanism.MechanismStatic`).

        The last Newton iteration factorized the tangent one update before the converged
        state; at quadratic convergence that differs from the converged tangent by far
        less than the gradient's own accuracy.  ``refactor=True`` assembles and factorizes
        the tangent at the converged state first (one extra factorization).  ``guess``:
        an initial guess for an iterative adjoint solve (a kept factorization).
        """
        space = self.model.space
        n_owned = len(solver.x.array)
        lam = (solver.adjoint_solve(dJdq, refactor) if guess is None
               else solver.adjoint_solve(dJdq, refactor, guess=guess))
        self.lam.x.array[:n_owned] = lam[:n_owned]
        self.lam.x.scatter_forward()
        if space.T is not None:
            space.T.mult(self.lam.x.petsc_vec, self.lam_b.x.petsc_vec)
            self.lam_b.x.scatter_forward()

    def gradient(self) -> np.ndarray:
        """:math:`dJ/d\\varphi_v` at the level-set DOFs (owned part), after :meth:`adjoint`."""
        return -self._vertex_vector(self.mixed_form)

    def work_density(self) -> np.ndarray:
        """:math:`e_\\lambda` at the level-set DOFs (lumped L2 projection; owned part)."""
        return self._vertex_vector(self.density_form) / self._vertex_vector(self.mass_form)

    def volume_gradient(self) -> np.ndarray:
        """:math:`dV/d\\varphi_v = \\int \\delta_s(\\varphi)\\psi_v\\, dA` (owned part)."""
        return self._vertex_vector(self.volume_form)
