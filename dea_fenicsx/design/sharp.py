"""Sharp re-analysis of an electrode design on a mesh conforming to its outline.

An optimization ends at a level set evaluated with the smoothed indicator
:math:`H_s(\\varphi)` on its own mesh.  :func:`sharp_reanalysis` analyses the same design
as a device would see it: the outline :math:`\\varphi = 0` is extracted
(``base.contour``), the design domain remeshed with quadrilaterals whose edges follow it
(``base.remesh``) and the electrode entered cell by cell, a DG0 indicator
:math:`\\chi \\in \\{0, 1\\}` (``PlateModel(electrode="cells")``): the jump of the actuation
strain lies on mesh lines.  It is the scene option ``[electrode] type = 'sharp'`` with
``design`` (a design.npz) or ``expression``; this module makes that scene from another one.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dea_fenicsx.base import remesh
from dea_fenicsx.base.plan import Plan, as_plan
from dea_fenicsx.design import dynamic_gradient, functionals, optimizer
from dea_fenicsx.solve import dynamics, problem


@dataclass
class SharpResult:
    """A sharp re-analysis: the scene's ``analysis`` ('static' or 'dynamic'; a mechanism's
    is its dynamic analysis), its ``objective`` (the scene's optimization objective, None
    if the scene has none or the analysis failed), the conforming ``mesh`` and the
    ``setup``; ``status`` / ``message`` of the analysis and the ``electrode_fraction`` of
    the sharp electrode.  Static: ``outcome`` (:class:`solve.problem.Outcome`).  Dynamic:
    ``trajectory`` and the objective's ``steps``, ``weights``, ``responses``
    (:func:`dynamic_gradient.objective_terms`)."""

    outcome: object
    objective: float | None
    mesh: remesh.ConformingMesh
    setup: object
    analysis: str = "static"
    status: str = "converged"
    message: str = "converged"
    electrode_fraction: float = float("nan")
    trajectory: object = None
    steps: list | None = None
    weights: list | None = None
    responses: list | None = None


REANALYSIS = {"optimize": "static", "optimize_dynamic": "dynamic"}
"""The analysis a design of an optimization is re-analysed with: the one its objective
was evaluated on (a static optimization's static analysis; an ESL optimization's dynamic
analysis, of the plate or of the mechanism)."""


def sharp_plan(plan, design=None, *, expression: str | None = None,
               element_size: float | None = None) -> Plan:
    """The plan of a scene with its electrode replaced by the sharp electrode of
    ``design`` (a design.npz path, or a mapping with ``knots``, ``alpha``,
    ``shape_parameter``: written to a temporary file) or of ``expression``;
    ``element_size``: h of the conforming mesh (default the scene's).  Its analysis is
    the scene's own (an optimization's: :data:`REANALYSIS`)."""
    plan = as_plan(plan)
    changes = {"type": "sharp", "design": "", "expression": expression or ""}
    if design is not None:
        if not isinstance(design, (str, Path)):
            tmp = Path(tempfile.mkdtemp(prefix="dea-sharp-")) / "design.npz"
            np.savez(tmp, **{k: np.asarray(design[k]) for k in ("knots", "alpha",
                                                                   "shape_parameter")})
            design = tmp
        changes["design"] = str(Path(design).resolve())
    elif not expression:
        raise ValueError("sharp_plan: give a design or an expression")
    if element_size is not None:
        changes["sharp_element_size"] = float(element_size)
    plan = plan.replace_section("electrode", **changes)
    plan = plan.replace_section("scene", analysis=REANALYSIS.get(plan.analysis, plan.analysis))
    return replace(plan)


def objective_value(plan, probes: dict) -> float | None:
    """The scene's optimization objective of static probe results (``Outcome.probes``):
    :math:`d \\cdot u(P)` ('probe_displacement') or :math:`|r(A) - r(B)|`
    ('probe_distance'); None if its probes are not there."""
    o = plan.optimization
    if not all(p in probes for p in o.probes):
        return None
    if o.objective == "probe_distance":
        a, b = (np.asarray(probes[p]["position"]) for p in o.probes[:2])
        return float(np.linalg.norm(a - b))
    return float(np.asarray(o.direction) @ np.asarray(probes[o.probes[0]]["displacement"]))


def _has_objective(plan) -> bool:
    names = {p.name for p in plan.probe}
    o = plan.optimization
    return bool(o.probes) and all(p in names for p in o.probes)


def dynamic_objective(setup, traj) -> dict:
    """The time-weighted dynamic objective of a dynamic analysis (``traj`` with its states)
    of a built setup, as the ESL loop evaluates it (:func:`dynamic_gradient.objective_terms`
    with the scene's objective, :func:`functionals.scene_objective`): ``objective``,
    ``steps``, ``weights``, ``responses``."""
    obj = functionals.scene_objective(setup.plan, setup.scale)
    steps, w, responses, _ = dynamic_gradient.objective_terms(setup, obj, traj)
    return {"objective": float(np.dot(w, responses)), "steps": [int(i) for i in steps],
            "weights": [float(x) for x in w], "responses": [float(r) for r in responses]}


def _fraction(setup) -> float:
    return setup.model.electrode_area() / setup.plate_mesh.area()


def sharp_reanalysis(plan, design=None, *, expression: str | None = None,
                     element_size: float | None = None, newton_log=None) -> SharpResult:
    """Build and run the scene with the sharp electrode of ``design`` or ``expression``
    (:func:`sharp_plan`) on its conforming mesh, with the scene's own analysis: static
    (its objective by :func:`objective_value`) or dynamic -- the plate's time integration
    or the mechanism's (joints, rocker) -- with the time-weighted objective of
    :func:`dynamic_objective`.  A time integration that stops early gives its status and
    message and no objective."""
    sp = sharp_plan(plan, design, expression=expression, element_size=element_size)
    setup = problem.build(sp)
    cm = remesh.sharp_electrode(sp)
    if sp.analysis != "dynamic":
        outcome = problem.solve(setup, newton_log)
        return SharpResult(outcome, objective_value(sp, outcome.probes), cm, setup,
                           status=outcome.status, message=outcome.message,
                           electrode_fraction=outcome.electrode_fraction)
    try:
        _, traj, _ = problem.analyse_dynamics(setup, keep_states=True)
    except dynamics.DynamicsStopped as err:
        return SharpResult(None, None, cm, setup, "dynamic", err.status, str(err),
                           _fraction(setup), err.trajectory)
    terms = dynamic_objective(setup, traj) if _has_objective(sp) else {}
    return SharpResult(None, terms.get("objective"), cm, setup, "dynamic",
                       electrode_fraction=_fraction(setup), trajectory=traj,
                       steps=terms.get("steps"), weights=terms.get("weights"),
                       responses=terms.get("responses"))


def smoothed_reanalysis(plan, design) -> dict:
    """The objective of an optimization's design with the optimizer's own (smoothed)
    electrode and mesh, evaluated as the optimizer does: a static scene's static analysis
    and :func:`objective_value`; an ESL scene's dynamic analysis (the plate or the
    mechanism) and :func:`dynamic_objective` (the ESL loop's true dynamic objective).
    ``design``: a design.npz path or a mapping with ``alpha`` (the optimizer's RBF
    coefficients of this scene).  Returns ``objective``, ``electrode_fraction``,
    ``cells``, ``status`` (and for a dynamic scene ``steps``, ``weights``,
    ``responses``)."""
    plan = as_plan(plan)
    setup = problem.build(plan)
    opt = optimizer.Optimizer(setup)
    alpha = np.asarray((np.load(design) if isinstance(design, (str, Path)) else design)["alpha"])
    if alpha.shape != opt.alpha.shape:
        raise ValueError(f"the design has {alpha.size} RBF coefficients, the scene's level set "
                         f"{opt.alpha.size}: not this scene's design")
    opt.set_design(alpha)
    out = {"electrode_fraction": float(opt.volume_fraction()),
           "cells": int(setup.plate_mesh.num_cells)}
    if REANALYSIS.get(plan.analysis, plan.analysis) != "dynamic":
        outcome = problem.solve(setup)
        return {**out, "objective": objective_value(plan, outcome.probes),
                "status": outcome.status}
    try:
        _, traj, _ = problem.analyse_dynamics(setup, keep_states=True)
    except dynamics.DynamicsStopped as err:
        return {**out, "objective": None, "status": err.status}
    return {**out, **dynamic_objective(setup, traj), "status": "converged"}
