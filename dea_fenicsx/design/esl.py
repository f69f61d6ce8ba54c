"""System-wise equivalent static loads (ESL) and the time-step weights.

For a dynamic state :math:`(q_i, \\Phi_i)` at :math:`t_i`, the static problem of load
case i is posed on the whole system with its constraints,

.. math::  R_i(q; \\varphi) = f_{int}(q; \\varphi, \\Phi_i) - f_{ext}(t_i) + F_i = 0,
   \\qquad F_i = f_{ext}(t_i) - f_{int}(q_i; \\varphi^k, \\Phi_i),

i.e. the inertia and damping forces of the dynamic analysis are frozen as a load while
the electrostatic forces stay design-dependent.  :math:`F_i` is the static residual of
the dynamic state, which makes the ESL property exact: for the analysed design
:math:`\\varphi^k`, :math:`q_i` solves :math:`R_i = 0`.  It equals
:math:`M a_i + C v_i` of the integrator up to generalized-alpha's offset of the balance
point (:math:`t_{n+1-\\alpha_f}`) and of its acceleration variable; that mismatch is
reported per case.

Time-step weights (``shared/research/paper.md`` section 9: the grey-theory recipe is not
in our copy; this is the documented reconstruction):

* ``uniform``: :math:`w_i = 1/n`;
* ``given``: user weights, normalised to sum 1;
* ``whitening``: user "regularized whitening values" :math:`x_i` (one per step, the
  whitenization of grey numbers): :math:`w_i = x_i / \\sum_j x_j`;
* ``response``: whitening from the current design's responses, :math:`x_i = |J_i|`;
* ``response_linear``: the linear whitenization weight function
  :math:`x_i = (|J_i| - \\min|J|)/(\\max|J| - \\min|J|)`.

The system (a plate, or the coupler of a mechanism) is that of the state map
(:mod:`design.statemaps`): its dynamic analysis, its ESL static problems and its
baselines.  The loop drives the inner optimization by an iteration budget
(``Optimizer.run(max_iterations=...)``); it writes nothing into the scene or its plan.
"""

from __future__ import annotations

import logging

import numpy as np

from dea_fenicsx.base import interrupt, levelset
from dea_fenicsx.design import dynamic_gradient, optimizer, statemaps
from dea_fenicsx.design.statemaps import LoadCase  # noqa: F401  (the ESL load case)
from dea_fenicsx.design.weights import WEIGHTS, time_step_weights  # noqa: F401  (moved there)

LOG = logging.getLogger(__name__)  # progress at INFO (the CLI shows it, rank 0)


def equivalent_static_loads(dyn_solver, traj, steps) -> list[LoadCase]:
    """ESL load cases at output steps ``steps`` of a trajectory (``dynamics.integrate``).

    Uses a static Newton solver on the same model and system as ``dyn_solver`` (the
    state map's, :meth:`statemaps.StateMap.equivalent_static_loads`) to evaluate
    :math:`f_{int}(q_i) - f_{ext}(t_i)` with the same constraints.
    """
    return statemaps.for_solver(dyn_solver).equivalent_static_loads(dyn_solver, traj, steps)


def optimize_dynamic(setup, checkpoint=None, resume: bool = False):
    """ESL-based dynamic electrode optimization (the outer/inner loop).

    Outer cycle k: dynamic analysis of design k; ESL load cases at the chosen steps with
    their weights; ``inner_iterations`` of the static multi-load-case optimization
    (``optimizer.Optimizer`` with those cases); stop when the electrode indicator changes
    on less than ``design_tolerance`` of the film between cycles (mean of
    :math:`|H_s^{k+1} - H_s^k|` over the vertices).  Each
    cycle also records the true dynamic objective :math:`\\sum_i w_i J(q_i)` of the
    analysed design (the ESL objective is only its static surrogate).

    Returns (optimizer, log dict); the log holds the coefficients after every cycle
    (``alpha``, the first entry the initial design).  With ``checkpoint`` (a path
    ``.../checkpoint.npz``) the state is saved after every outer cycle, and ``resume``
    continues from it: the next cycle starts from the saved design, so an interrupted run
    ends where an uninterrupted one does.  ``esl.refine > 0``: that many Hamilton-Jacobi
    iterations with the true dynamic gradient follow (:func:`dynamic_gradient.refine`; the
    log's ``refine`` entry).
    """
    import json
    import time as _time


    e = setup.plan.esl
    opt = optimizer.Optimizer(setup)
    states = opt.states
    history = {"outer": [], "inner_iterations": [], "dynamic_objective": [], "responses": [],
               "times": [], "weights": [],
               "design_change": [], "t_dynamic": [], "t_inner": [], "esl_mismatch": [],
               "alpha": [opt.alpha.tolist()]}
    model = setup.model
    log_file = None if checkpoint is None else checkpoint.with_name("esl_history.json")
    if resume and checkpoint is not None and opt.load(checkpoint) and log_file.is_file():
        history = json.loads(log_file.read_text())
        LOG.info(f"resuming the ESL loop after outer cycle {history['outer'][-1]}")

    def indicator(alpha):
        return levelset.heaviside_np(opt.E @ alpha, model.heaviside_width, model.heaviside_floor)

    def mean_all(values):
        return opt.comm.allreduce(float(values.sum()), op=_sum()) / \
            opt.comm.allreduce(len(values), op=_sum())

    h_old = indicator(opt.alpha)
    converged = bool(history["design_change"]) and \
        history["design_change"][-1] < e.design_tolerance
    for k in range(len(history["outer"]), 0 if converged else e.max_outer):
        interrupt.check()  # a safe point: the last outer cycle is checkpointed
        t0 = _time.perf_counter()
        opt.set_design(opt.alpha)
        solver, traj, _ = states.analyse_dynamics()
        _pose_like(states, solver, traj)
        t1 = _time.perf_counter()
        steps = list(e.steps) or list(range(1, len(traj.t)))
        cases = states.equivalent_static_loads(solver, traj, steps)
        responses = [states.value(opt.objective, c) for c in cases]
        w = time_step_weights(e.weights, responses, e.values or None)
        for c, wi in zip(cases, w, strict=True):
            c.weight = float(wi)
        J_dyn = float(np.dot(w, responses))
        opt.set_load_cases(cases)
        opt.run(max_iterations=opt.iteration + e.inner_iterations)
        t2 = _time.perf_counter()
        h_new = indicator(opt.alpha)
        change = mean_all(np.abs(h_new - h_old))  # fraction of the film that changed
        h_old = h_new
        for key, val in (("outer", k), ("inner_iterations", e.inner_iterations),
                         ("dynamic_objective", J_dyn), ("responses", responses),
                         ("times", [c.time for c in cases]), ("weights", w.tolist()),
                         ("design_change", change), ("t_dynamic", t1 - t0),
                         ("t_inner", t2 - t1),
                         ("esl_mismatch", [c.integrator_mismatch for c in cases]),
                         ("alpha", opt.alpha.tolist())):
            history.setdefault(key, []).append(val)
        LOG.info(f"outer {k}: dynamic objective {J_dyn:.6e}, {e.inner_iterations} inner "
            f"iterations, design change {change:.2e}, dynamic analysis {t1 - t0:.1f} s, "
            f"inner loop {t2 - t1:.1f} s")
        if checkpoint is not None:
            opt.save(checkpoint)
            if opt.comm.rank == 0:
                tmp = log_file.with_suffix(".tmp")
                tmp.write_text(json.dumps(history))
                tmp.replace(log_file)
        if change < e.design_tolerance:
            break
    if e.refine > 0:  # true-gradient HJ iterations (design.dynamic_gradient)
        history["refine"] = dynamic_gradient.refine(opt, e.refine)
    opt.set_design(opt.alpha)
    return opt, history


def _pose_like(states, dyn_solver, traj) -> None:
    """The ESL static problems have the dynamic analysis's Dirichlet values (for a plate:
    the prestretched frame; a state map's solver starts from the unstretched one, and a
    dynamic state with those values is no warm start: its first solve fell back to the
    scene's stages), and, as the reference count of the stable branch, the negative
    eigenvalues of the initial state's static tangent (which the stages would have set)."""
    static = states.solver
    if len(static.bc_values) == len(dyn_solver.bc_values):
        static.set_bc_values(dyn_solver.bc_values)
    if getattr(states, "stable_inertia", 0) is None and traj.initial_negatives is not None:
        states.stable_inertia = traj.initial_negatives


def _sum():
    from mpi4py import MPI

    return MPI.SUM
