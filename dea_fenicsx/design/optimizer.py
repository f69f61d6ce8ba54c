"""Electrode topology optimization: MQ-RBF level set, adjoint gradients, HJ or MMA update.

One iteration (the top88 shape: solve, sensitivities, update, convergence check)::

    phi_v = E alpha                       level set at the mesh vertices (E: RBF matrix)
    solve R(q; phi) = 0                   warm-started from the last design's state
    J, dJ/dq; K lam = dJ/dq               adjoint with the Newton factorization
    dJ/dphi_v, e_lam, V, dV/dphi_v        the same forms (functionals.Sensitivity)
    update alpha                          'hamilton_jacobi' or 'mma'

``hamilton_jacobi`` (the paper's scheme): the normal velocity
:math:`V_n = -\\hat e_\\lambda - \\ell` with the work density normalised by its maximum,
the Hamilton-Jacobi equation reduced to :math:`\\dot\\alpha = G^{-1} B(\\alpha)`,
:math:`B_i = V_n(x_i)|\\nabla\\varphi(x_i)|`, one forward-Euler step
:math:`\\Delta t = \\tau h_{knots}` (:math:`\\tau` halved whenever a step made the
objective worse), and the volume multiplier :math:`\\ell` by bisection so
that the electrode fraction moves towards its bound by at most ``volume_step`` per
iteration.  ``mma``: the method of moving asymptotes (``mmapy``) on the coefficients
with the chain rule :math:`dJ/d\\alpha = E^T dJ/d\\varphi_v`.

The physical system (a plate, or the coupler of a mechanism) is seen only through its
state map (:mod:`design.statemaps`): forward solve, adjoint and pull-back per load case.

Every iteration is logged and checkpointed (coefficients, history, MMA state and the
converged state), so a killed run resumes where it stopped and gives the same answer.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from dea_fenicsx.base import interrupt, levelset
from dea_fenicsx.base.checkpoint import CheckpointMismatch, differences, fingerprint
from dea_fenicsx.base.scene import SceneError, domain_box
from dea_fenicsx.design import connectivity, functionals, statemaps, volume
from dea_fenicsx.physics.forms import vertex_at

LOG = logging.getLogger(__name__)  # progress at INFO (the CLI shows it, rank 0)


@dataclass
class History:
    """Per-iteration log."""

    objective: list = field(default_factory=list)
    volume_fraction: list = field(default_factory=list)
    step: list = field(default_factory=list)
    multiplier: list = field(default_factory=list)
    newton_iterations: list = field(default_factory=list)
    t_solve: list = field(default_factory=list)
    t_adjoint: list = field(default_factory=list)
    t_update: list = field(default_factory=list)
    state_error: list = field(default_factory=list)  # |lambda^T R|: the objective's error
    # the level set's scale (levelset.front_statistics): max |alpha|, |grad phi| over the
    # zero contour (mean, max), the front's displacement by a re-fit after this iteration
    alpha_max: list = field(default_factory=list)
    front_gradient_mean: list = field(default_factory=list)
    front_gradient_max: list = field(default_factory=list)  # 0 (both): no front
    reinitialize_shift: list = field(default_factory=list)  # m, max; 0 = no re-fit
    reinitialize_shift_mean: list = field(default_factory=list)  # m, mean over the front
    rescale_factor: list = field(default_factory=list)  # phi -> c phi after it; 1 = none


class Optimizer:
    """Electrode optimization of a built static setup (``problem.build``).

    The state, the design and the loads of the load cases are those of the state map
    ``states`` (:func:`statemaps.state_map`); ``settings`` is the plan's [optimization]
    section (``opt``: the same as a read-only mapping).

    Args:
        setup: a built scene with ``analysis = 'optimize'``.

    Progress (one line per iteration) is logged at INFO.
    """

    def __init__(self, setup):
        from mpi4py import MPI

        self.setup = setup
        self.comm = setup.mesh.comm
        plan = setup.plan
        self.settings, ls = plan.optimization, plan.levelset
        self._opt_view = MappingProxyType(plan.as_dict("optimization"))
        model = setup.model
        lam = setup.scale
        box = domain_box({"geometry": plan.as_dict("geometry")}, plan.mesh_path)
        c = ls.shape_parameter
        div = ls.knots
        spacing = min((box[2] - box[0]) / div[0], (box[3] - box[1]) / div[1])
        self.rbf = levelset.RBFLevelSet(box, div, c if c > 0 else spacing)
        self.rbf.comm = self.comm  # (the front statistics share their points)
        V = model.V_phi
        self.n_owned = V.dofmap.index_map.size_local
        self.vertices = V.tabulate_dof_coordinates()[: self.n_owned, :2] * lam  # frame coords
        self.E = self.rbf.basis(self.vertices)
        self._E_local = None  # the RBF matrix at all local level-set DOFs (the update's)
        self._areas = None  # volume.AreaQuadrature of the volume bisection
        all_vertices = self.comm.allgather(self.vertices)
        self.all_vertices = np.concatenate(all_vertices)
        self.area = setup.plate_mesh.area() * lam**2
        if ls.initial == "holes":
            shapes = levelset.hole_array(box, ls.holes, ls.hole_radius)
        else:
            shapes = plan.as_dict("electrode")["shapes"]
        k = self.rbf.knots
        self.alpha = self.rbf.fit(levelset.level_set_from_shapes(shapes, k[:, 0], k[:, 1]))
        self.alpha0 = self.alpha.copy()
        self.objective = self._objective()
        for p in self.objective.points:
            if not vertex_at(setup.mesh, p):
                raise SceneError(
                    f"optimization.probes: the objective point {tuple(np.multiply(p, lam))} "
                    "is not a mesh vertex (choose divisions with a node there, or a gmsh mesh)")
        self.states = statemaps.state_map(setup)
        self.connectivity = connectivity.for_setup(setup)  # terminals, the bound (or None)
        self.history = History()
        self.tau = float(self.settings.step)  # HJ step (knot spacings), halved on a setback
        self.iteration = 0
        self.alpha_evaluated = None  # the last design evaluated by run() (history[-1])
        self.mma_state = None
        self._mpi_sum = MPI.SUM

    # -- helpers ----------------------------------------------------------------------
    @property
    def opt(self):
        """The optimization settings as a read-only mapping (``opt["method"]``)."""
        return self._opt_view

    @property
    def objectives(self) -> list[functionals.Objective]:
        """``[objective]`` (the former list of one objective)."""
        return [self.objective]

    def _objective(self) -> functionals.Objective:
        return functionals.scene_objective(self.setup.plan, self.setup.scale)

    def set_design(self, alpha: np.ndarray) -> None:
        """Level set at the vertices from RBF coefficients."""
        self.states.set_design(self.E @ alpha)

    def volume_fraction(self) -> float:
        return self.states.electrode_area() * self.setup.scale**2 / self.area

    def _gather_vertex(self, local: np.ndarray) -> np.ndarray:
        return np.concatenate(self.comm.allgather(local[: self.n_owned]))

    def _chain(self, dphi: np.ndarray) -> np.ndarray:
        """:math:`E^T g` summed over processes."""
        return self.comm.allreduce(self.E.T @ dphi[: self.n_owned], op=self._mpi_sum)

    # -- load cases and their evaluation ------------------------------------------------
    def set_load_cases(self, cases) -> None:
        """Replace the load cases of the state map by ESL cases (:class:`statemaps.LoadCase`:
        voltage, weight, frozen force, the dynamic state as the warm start)."""
        self.states.set_cases(cases)

    def evaluate(self, alpha: np.ndarray):
        """Weighted objective :math:`J = \\sum_c w_c J_c` over the load cases, its gradient
        :math:`dJ/d\\alpha`, the volume fraction and its gradient, and the weighted work
        density (one state and one adjoint solve per load case)."""
        self.set_design(alpha)
        states, obj = self.states, self.objective
        J, dJdphi, density, its, t_solve, t_adj, err = 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0
        for case in states.cases:
            t0 = time.perf_counter()
            its_c = states.forward_solve(case)
            t1 = time.perf_counter()
            Jc, dJdq = obj.value_and_gradient(states.space, states.baseline(obj.points, case.time))
            states.adjoint_solve(dJdq)
            err += case.weight * states.state_error()
            self._tie_tolerance(case, Jc)
            J += case.weight * Jc
            dJdphi = dJdphi + case.weight * states.pullback()
            density = density + case.weight * states.work_density()
            its += its_c
            t_solve += t1 - t0
            t_adj += time.perf_counter() - t1
        t2 = time.perf_counter()
        vf = self.volume_fraction()
        dV = states.volume_gradient() * self.setup.scale**2 / self.area
        t_adj += time.perf_counter() - t2
        ev = {"J": J, "dJ": self._chain(dJdphi), "V": vf, "dV": self._chain(dV),
              "density": density, "its": its, "t_solve": t_solve, "t_adjoint": t_adj,
              "state_error": err}
        if self.connectivity is not None and self.connectivity.active:
            ev.update(self.connectivity.evaluate())  # g / g_full, its gradient and density
            ev["dT"] = self._chain(ev["temperature_gradient"])
        return ev

    def _tie_tolerance(self, case, Jc: float) -> None:
        """How accurately the case's next state must be solved, from what the objective
        needs: its state solve may stop once the dual-weighted residual
        :math:`|\\lambda^T R|` (with this design's adjoint, a first-order estimate of the
        objective's error) is below :math:`\\epsilon_J J_s`, :math:`\\epsilon_J` =
        ``state_tolerance`` and :math:`J_s` the largest :math:`|J_c|` so far."""
        eps = self.settings.state_tolerance
        self._J_scale = max(getattr(self, "_J_scale", 0.0), abs(Jc))
        case.goal = eps * self._J_scale if eps > 0 and self._J_scale > 0 else None

    # -- updates -----------------------------------------------------------------------
    def _vertex_to_knots(self):
        """The sparse linear map from vertex values to knot values: piecewise-linear
        interpolation on the Delaunay triangulation of the vertices (barycentric
        weights), the nearest vertex for a knot outside it.  Built once (the vertices
        and knots never move)."""
        if getattr(self, "_to_knots", None) is None:
            import scipy.sparse as sps
            from scipy.spatial import Delaunay, cKDTree

            pts, knots = self.all_vertices, self.rbf.knots
            tri = Delaunay(pts)
            simplex = tri.find_simplex(knots)
            rows, cols, vals = [], [], []
            inside = np.flatnonzero(simplex >= 0)
            T = tri.transform[simplex[inside]]
            b = np.einsum("kij,kj->ki", T[:, :2], knots[inside] - T[:, 2])
            bary = np.column_stack([b, 1.0 - b.sum(axis=1)])
            verts = tri.simplices[simplex[inside]]
            rows.append(np.repeat(inside, 3))
            cols.append(verts.ravel())
            vals.append(bary.ravel())
            outside = np.flatnonzero(simplex < 0)
            if len(outside):
                _, nearest = cKDTree(pts).query(knots[outside])
                rows.append(outside)
                cols.append(nearest)
                vals.append(np.ones(len(outside)))
            self._to_knots = sps.csr_matrix(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                shape=(len(knots), len(pts)))
        return self._to_knots

    def _hj_update(self, ev) -> tuple[np.ndarray, float, float]:
        o = self.settings
        sign = 1.0 if o.maximize else -1.0
        e = self._gather_vertex(ev["density"])
        vn_vertex = -sign * e / max(np.abs(e).max(), 1e-300)
        if "temperature" in ev:  # the connectivity bound (design.connectivity)
            vn_vertex = self.connectivity.velocity(vn_vertex, ev, self._gather_vertex)
        vn = self._vertex_to_knots() @ vn_vertex
        a = self.rbf.hamilton_jacobi_rate(self.alpha, vn)
        b = self.rbf.hamilton_jacobi_rate(self.alpha, np.ones_like(vn))
        prev = self.history.objective
        feasible = o.volume_fraction <= 0 or ev["V"] <= o.volume_fraction + o.volume_tolerance
        feasible = feasible and ("temperature" not in ev or self.connectivity.feasible(ev))
        if levelset.refitted(self.history):
            pass  # the change of J includes a re-fit's (levelset.bound_level_set): no verdict
        elif feasible and prev and (ev["J"] - prev[-1]) * sign < -1e-12 * abs(prev[-1]):
            # the last step made a feasible design worse: halve the step (damps the
            # two-design limit cycles a fixed-step HJ update falls into near an optimum)
            self.tau = max(0.5 * self.tau, 1e-3 * o.step)
        elif prev and (ev["J"] - prev[-1]) * sign > 0:
            # a success lets the step grow back towards the scene's (a step halved in a
            # transient must not creep for the rest of the run)
            self.tau = min(o.step_growth * self.tau, o.max_step if o.max_step > 0 else o.step)
        dt = self.tau * self.rbf.spacing
        target = o.volume_fraction
        if target <= 0:
            return self.alpha + dt * a, dt, 0.0
        vf = ev["V"]
        goal = min(max(target, vf - o.volume_step), vf + o.volume_step)

        if self._areas is None:
            V = self.setup.model.V_phi
            self._E_local = self.rbf.basis(V.tabulate_dof_coordinates()[:, :2] * self.setup.scale)
            self._areas = volume.AreaQuadrature(self.setup.model)
        # the level set is linear in ell: phi(ell) = phi_a - ell phi_b at the local DOFs
        phi_a = self._E_local @ (self.alpha + dt * a)
        phi_b = self._E_local @ (dt * b)
        to_fraction = self.setup.scale**2 / self.area

        def fraction(ell):
            return self._areas.area(phi_a - ell * phi_b) * to_fraction

        lo, hi = -2.0, 2.0
        if fraction(0.0) <= goal and vf <= target:
            return self.alpha + dt * a, dt, 0.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if fraction(mid) > goal:
                lo = mid
            else:
                hi = mid
            if hi - lo < 1e-10:
                break
        ell = 0.5 * (lo + hi)
        return self.alpha + dt * (a - ell * b), dt, ell

    def _mma_update(self, ev) -> tuple[np.ndarray, float, float]:
        """One MMA step on the knot values of the level set, :math:`x = G\\alpha/\\Delta`.

        The MQ coefficients themselves are badly scaled (the collocation matrix is
        ill-conditioned), the knot values are not: they are lengths, bounded here to
        :math:`|\\varphi| \\le 3\\Delta` (beyond that the Heaviside is saturated anyway).
        :math:`dJ/dx = \\Delta\\, G^{-T} dJ/d\\alpha`.
        """
        import mmapy

        o = self.settings
        n = len(self.alpha)
        width = self.setup.model.heaviside_width
        bound = 3.0
        x = np.clip(self.rbf.G @ self.alpha / width, -bound, bound)[:, None]

        def to_x(grad_alpha):
            return width * self.rbf.solve_collocation_transpose(grad_alpha)

        if self.mma_state is None:
            self.mma_state = {"xold1": x.copy(), "xold2": x.copy(),
                              "low": -bound * np.ones((n, 1)), "upp": bound * np.ones((n, 1)),
                              # objective scale: unit largest gradient at the start (J itself
                              # may vanish, e.g. at a symmetric initial design)
                              "J0": float(np.abs(to_x(ev["dJ"])).max()) or 1.0}
        st = self.mma_state
        sign = -1.0 if o.maximize else 1.0
        f0 = sign * ev["J"] / st["J0"]
        df0 = (sign * to_x(ev["dJ"]) / st["J0"])[:, None]
        target = o.volume_fraction
        if target > 0:
            fval, dfdx = np.array([[ev["V"] - target]]), to_x(ev["dV"])[None, :]
        else:  # an inactive dummy constraint (mmapy needs m >= 1)
            fval, dfdx = np.array([[-1.0]]), np.zeros((1, n))
        if "temperature" in ev:  # the connectivity bound: a second constraint
            c, dc = self.connectivity.mma_rows(ev, to_x)
            fval, dfdx = np.vstack([fval, [[c]]]), np.vstack([dfdx, dc[None, :]])
        m = len(fval)
        lo, hi = -bound * np.ones((n, 1)), bound * np.ones((n, 1))
        xmma, *_, low, upp = mmapy.mmasub(
            m, n, self.iteration + 1, x, lo, hi, st["xold1"], st["xold2"], f0, df0, fval, dfdx,
            st["low"], st["upp"], 1.0, np.zeros((m, 1)), 1000 * np.ones((m, 1)),
            np.ones((m, 1)), move=o.mma_move)
        st["xold2"], st["xold1"], st["low"], st["upp"] = st["xold1"], x.copy(), low, upp
        return self.rbf.fit(width * xmma[:, 0]), float(np.abs(xmma - x).max()), 0.0

    # -- checkpoint ----------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Write the checkpoint (rank 0 writes the shared data; each rank its state), with
        the fingerprint of the problem (:mod:`checkpoint`) that :meth:`load` checks."""

        data = {"alpha": self.alpha, "iteration": self.iteration, "tau": self.tau,
                "J_scale": getattr(self, "_J_scale", 0.0),
                "history": json.dumps(self.history.__dict__),
                "fingerprint": json.dumps(fingerprint(self.setup, self.comm.size))}
        if getattr(self, "alpha_evaluated", None) is not None:
            data["alpha_evaluated"] = self.alpha_evaluated
        if self.mma_state is not None:
            data.update({f"mma_{k}": np.asarray(v) for k, v in self.mma_state.items()})
        data.update(self.states.state_arrays())
        if self.connectivity is not None:
            data.update(self.connectivity.state_arrays())
        rank = self.comm.rank
        tmp = path.with_name(f"{path.stem}.{rank}.tmp.npz")
        np.savez(tmp, nprocs=self.comm.size, **data)
        tmp.replace(path.with_name(f"{path.stem}.{rank}.npz"))

    def load(self, path: Path) -> bool:
        """Resume from a checkpoint written by :meth:`save`; False if there is none.

        Collective.  Raises :class:`CheckpointMismatch` (on every rank, with
        the same message) if the checkpoint belongs to another problem -- another mesh,
        scene or number of processes -- or is incomplete."""

        comm, rank = self.comm, self.comm.rank
        f = path.with_name(f"{path.stem}.{rank}.npz")
        f0 = path.with_name(f"{path.stem}.0.npz")
        if not comm.bcast(f0.is_file() if rank == 0 else None):
            return False
        problems = None
        if rank == 0:
            with np.load(f0) as d0:
                stored = json.loads(str(d0["fingerprint"])) if "fingerprint" in d0 else None
                if stored is None and int(d0["nprocs"]) != comm.size:
                    stored = {"processes": int(d0["nprocs"])}
            problems = differences(
                stored, fingerprint(self.setup, comm.size))
        problems = comm.bcast(problems)
        if not problems:
            d = np.load(f) if f.is_file() else None
            its = comm.allgather(None if d is None else int(d["iteration"]))
            if None in its or len(set(its)) > 1:
                problems = [f"it is incomplete (iterations per process: {its})"]
        if problems:
            raise CheckpointMismatch(
                f"the checkpoint {f0.parent} does not belong to this problem: "
                + "; ".join(problems))
        self.alpha, self.iteration = d["alpha"], int(d["iteration"])
        self.tau = float(d["tau"])
        if "J_scale" in d:
            self._J_scale = float(d["J_scale"])
        self.history = History(**json.loads(str(d["history"])))
        if "alpha_evaluated" in d:
            self.alpha_evaluated = d["alpha_evaluated"]
        self.states.load_state(d)
        if self.connectivity is not None:
            self.connectivity.load_state(d)
        mma = {k[4:]: d[k] for k in d.files if k.startswith("mma_")}
        if mma:
            mma["J0"] = float(mma["J0"])
            self.mma_state = mma
        return True

    # -- the loop -------------------------------------------------------------------------
    def stepped_objective(self) -> np.ndarray:
        """The objective history without the jumps of the re-fits: :math:`\\tilde J_i = J_i -
        \\sum_{k \\le i,\\ k \\in R}(J_k - J_{k-1})`, :math:`R` the iterations whose design
        was re-fitted after the one before (``history.reinitialize_shift[k - 1] > 0``): the
        change that the HJ steps alone made.  The history itself without re-fits (and
        the same float values)."""
        J = np.array(self.history.objective, dtype=float)
        shifts = np.array(self.history.reinitialize_shift[: max(len(J) - 1, 0)], dtype=float)
        jumps = np.zeros(len(J))
        if len(shifts) and (shifts > 0).any():
            fitted = np.flatnonzero(shifts > 0) + 1  # the iterations after a re-fit
            jumps[fitted] = J[fitted] - J[fitted - 1]
            return J - np.cumsum(jumps)
        return J

    def converged(self) -> bool:
        """The objective changed by less than ``tolerance`` (relative) over the last
        ``window`` iterations, or -- an HJ loop circling its optimum with a step that
        shrinks on every setback and grows back on every success -- the best objective of
        the last ``2 window`` iterations is not better than the best before them by
        ``tolerance``; and the electrode fraction is within its bound.  The first test reads
        :meth:`stepped_objective` (a re-fit's jump in the objective is not a change made by
        an HJ step: HJ steps that no longer change the design stop the run, whatever the
        re-fits do), the second the objective itself (the peaks of a sawtooth of re-fits
        and recoveries that no longer rise stop it)."""
        o, h = self.settings, self.history
        w = o.window
        if len(h.objective) <= w:
            return False
        Js = self.stepped_objective()
        J = Js[-1]
        scale = max(abs(h.objective[-1]), 1e-300)
        change = max(abs(J - Js[-1 - j]) for j in range(1, w + 1)) / scale
        vol_ok = o.volume_fraction <= 0 or h.volume_fraction[-1] <= (
            o.volume_fraction + o.volume_tolerance)
        if not vol_ok or (self.connectivity is not None and self.connectivity.active
                          and not self.connectivity.satisfied()):
            return False
        if change < o.tolerance:
            return True
        sign = 1.0 if o.maximize else -1.0
        if len(h.objective) <= 2 * w + 1:
            return False
        best_recent = max(sign * np.array(h.objective[-2 * w:]))
        best_before = max(sign * np.array(h.objective[:-2 * w]))
        return bool(best_recent - best_before < o.tolerance * scale)

    def run(self, checkpoint: Path | None = None, max_iterations: int | None = None) -> str:
        """Iterate until converged or the iteration counter reaches ``max_iterations``
        (default: the setting ``optimization.max_iterations``; the ESL loop gives
        ``iteration + inner_iterations``); returns the stopping reason.

        On return ``alpha`` is the design to analyse next (after ``max_iterations`` the
        update of the last evaluated design, which the ESL loop analyses dynamically) and
        ``alpha_evaluated`` the design that the last history entry (objective, volume)
        belongs to; the two coincide on convergence."""
        o = self.settings
        limit = o.max_iterations if max_iterations is None else max_iterations
        update = self._hj_update if o.method == "hamilton_jacobi" else self._mma_update
        alpha_prev, halvings, front_stats = None, 0, None
        while self.iteration < limit:
            interrupt.check()  # a safe point: the last iteration is checkpointed
            try:
                ev = self.evaluate(self.alpha)
            except RuntimeError as err:
                # a design whose state cannot be solved: go half way back to the last
                # solved design (and halve the HJ step), at most 6 times in a row
                if alpha_prev is None or halvings >= 6:
                    raise
                halvings += 1
                self.alpha = 0.5 * (alpha_prev + self.alpha)
                self.tau = max(0.5 * self.tau, 1e-3 * o.step)
                front_stats = None
                LOG.info(f"iteration {self.iteration:4d}: {err}; design step halved")
                continue
            halvings = 0
            self.alpha_evaluated = self.alpha.copy()  # the design the history's last entry is of
            h = self.history
            t0 = time.perf_counter()
            new_alpha, step, ell = update(ev)
            t_upd = time.perf_counter() - t0
            for k, v in (("objective", ev["J"]), ("volume_fraction", ev["V"]), ("step", step),
                         ("multiplier", ell), ("newton_iterations", ev["its"]),
                         ("t_solve", ev["t_solve"]), ("t_adjoint", ev["t_adjoint"]),
                         ("t_update", t_upd), ("state_error", ev["state_error"])):
                getattr(h, k).append(float(v))
            if "temperature" in ev:
                self.connectivity.record(ev)
            levelset.record_front(self.rbf, self.alpha_evaluated, h, front_stats)
            LOG.info(f"iteration {self.iteration:4d}  J = {ev['J']:.6e}  "
                     f"volume = {ev['V']:.4f}  Newton its = {ev['its']:3d}  "
                     f"solve {ev['t_solve']:.2f} s  adjoint {ev['t_adjoint']:.3f} s  "
                     f"update {t_upd:.3f} s"
                     + (f"  T/T_full = {ev['temperature']:.3f}" if "temperature" in ev else ""))
            if self.converged():
                self.set_design(self.alpha)
                return "converged"
            alpha_prev, self.alpha = self.alpha, new_alpha
            front_stats = None  # the front gradient of the next design, if the bound has it
            if o.method == "hamilton_jacobi":  # keep phi well scaled (a bounded alpha)
                self.alpha, front_stats = levelset.bound_level_set(
                    self.rbf, self.alpha, self.iteration + 1, self.setup.plan.levelset, h)
            self.iteration += 1
            if checkpoint is not None:
                self.save(checkpoint)
        self.set_design(self.alpha)
        return "max_iterations"
