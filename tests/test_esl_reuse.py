"""What the ESL loop carries from one outer cycle to the next leaves the answers where a
fresh start puts them: the dynamic analysis with the solvers and the design-independent
initial state of an earlier analysis (plate and mechanism) gives the trajectory of an
analysis built anew, to the Newton tolerance;
and the ESL static problems, posed with the dynamic analysis's Dirichlet values, start
at the dynamic state (no Newton iteration, no staged solve)."""

import copy
import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401  (must precede dolfinx)

import numpy as np
from count_communicators import free_communicators  # (tests/: the pytest plugin)
from petsc4py import PETSc

from dea_fenicsx.base import scene
from dea_fenicsx.design import esl, optimizer
from dea_fenicsx.solve import dynamics, newton, problem

ROOT = Path(__file__).parent.parent
PETSc.Log.begin()  # the event counts below (MUMPS numeric factorizations)


def factorizations() -> int:
    return PETSc.Log.Event("MatCholFctrNum").getPerfInfo()["count"]


def load(name: str) -> dict:
    return tomllib.loads((ROOT / "demos/scenes" / name).read_text())


def planar() -> dict:
    raw = load("planar_dea_dynamic_distance.toml")
    raw["geometry"]["divisions"] = [10, 10]
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["dynamics"].update(t_end=1.0, dt=0.25)
    raw["esl"].update(steps=[1, 2, 3, 4], inner_iterations=1, max_outer=1)
    raw["output"] = {"figures": [], "fields": False}
    return raw


def rssr() -> dict:
    """The mechanism's ESL scene on a 12 x 6 mesh, two time steps."""
    raw = copy.deepcopy(load("rssr_optimize.toml"))
    raw["geometry"]["divisions"] = [12, 6]
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["dynamics"]["t_end"] = 0.14
    raw["esl"].update(steps=[1, 2], values=[0.5, 1.0])
    raw["output"] = {"figures": [], "fields": False}
    return raw


def two_designs(raw):
    """A setup, its optimizer, and two designs (the initial one and a perturbed one)."""
    setup = problem.build(scene.validate(raw))
    opt = optimizer.Optimizer(setup)
    rng = np.random.default_rng(3)
    alpha_b = opt.alpha * (1 + 0.2 * rng.uniform(-1, 1, opt.alpha.shape))
    return setup, opt, [opt.alpha.copy(), alpha_b]


def analyses(raw, keep: bool):
    """The dynamic analyses of design A then design B on one setup (kept solvers or
    built anew); returns the trajectory of B and the factorizations of B's analysis."""
    saved = dynamics.KEEP_ACROSS_ANALYSES
    dynamics.KEEP_ACROSS_ANALYSES = keep
    try:
        setup, opt, designs = two_designs(raw)
        opt.set_design(designs[0])
        problem.analyse_dynamics(setup, keep_states=True)
        opt.set_design(designs[1])
        before = factorizations()
        _, traj, _ = problem.analyse_dynamics(setup, keep_states=True)
        return traj, factorizations() - before
    finally:
        dynamics.KEEP_ACROSS_ANALYSES = saved


def max_state_difference(a, b) -> float:
    return max(float(np.max(np.abs(qa - qb))) for qa, qb in zip(a.q, b.q, strict=True))


def test_plate_dynamics_with_kept_solvers_is_the_fresh_analysis():
    """The second analysis of a setup (another design) with the solvers and the
    (voltage-free, design-independent) prestretched state of the first: every output
    state within 1e-10 of the frame size of the analysis built anew (the Newton
    tolerance), and fewer factorizations (no static stage)."""
    fresh, f_fresh = analyses(planar(), keep=False)
    kept, f_kept = analyses(planar(), keep=True)
    assert len(kept.t) == len(fresh.t) == 5
    assert max_state_difference(kept, fresh) <= 1e-10 * 0.04
    assert kept.initial_negatives == fresh.initial_negatives
    assert f_kept < f_fresh, (f_kept, f_fresh)


def test_mechanism_dynamics_with_kept_solvers_is_the_fresh_analysis():
    """The same for the RSSR coupler (two steps, design-dependent initial state): kept,
    the second analysis seeks its initial equilibrium from the first design's in one
    step (``mechanism.warm_equilibrium``) and predicts its time steps from the first
    trajectory (``MechanismDynamic._previous_design_predictor``); the states and rocker
    angles are the fresh analysis's to the Newton tolerance, in fewer factorizations
    and Newton iterations.  (The Newton paths differ, so the states differ by their
    stopping errors: residuals up to the tolerance, 6.5e-10 N here, on a coupler whose
    compliance is ~3 m/N -- measured 1.9e-10 m, 2.6e-9 of its length.)"""
    fresh, f_fresh = analyses(rssr(), keep=False)
    kept, f_kept = analyses(rssr(), keep=True)
    assert f_kept < f_fresh, (f_kept, f_fresh)
    assert kept.newton_iterations < fresh.newton_iterations
    assert max_state_difference(kept, fresh) <= 1e-8 * 0.072
    assert np.allclose(kept.extra["theta3"], fresh.extra["theta3"], rtol=0, atol=1e-10)
    assert np.allclose(kept.extra["driver_work"], fresh.extra["driver_work"], rtol=1e-8,
                       atol=1e-15)


def test_first_esl_solves_start_at_the_dynamic_state(monkeypatch):
    """Posed with the dynamic analysis's (prestretched) Dirichlet values, every ESL case
    of the first inner iteration is solved by its dynamic state: no Newton iteration and
    no fall-back to the scene's stages (which the unstretched values of the state map's
    solver used to cause for the first case); the stable inertia of the static problems
    is that of the initial state."""
    stages = []
    real = newton.run_stage

    def spy(solver, stage, *args, **kw):
        stages.append(stage.name)
        return real(solver, stage, *args, **kw)

    monkeypatch.setattr(newton, "run_stage", spy)
    opt, hist = esl.optimize_dynamic(problem.build(scene.validate(planar())))
    assert opt.history.newton_iterations[0] == 0
    assert stages == ["prestretch"], stages  # the dynamic analysis's initial stage only
    assert opt.states.stable_inertia == 0
    assert len(hist["dynamic_objective"]) == 1


def test_mechanism_initial_state_from_the_last_design_is_the_staged_one():
    """The start of a mechanism's analysis for a new design, from the last design's
    equilibrium in one step against the scene's voltage ramp from the rigid placement:
    the same equilibrium and, as the three differenced static states are polished to
    the round-off floor (``MechanismStatic.polish``), the same initial acceleration to
    1e-6 (unpolished, the stopping points' differences amplified by 1/delta^2 made it
    differ by 8e-5 at 36 x 18), in fewer factorizations."""
    from dea_fenicsx.solve import mechanism

    setup, opt, designs = two_designs(rssr())
    program = dynamics.program_from_scene(setup.plan)
    t0 = setup.plan.integrator.t_start
    static = mechanism.static_solver(setup)
    first = mechanism.initial_state(static, program, t0, setup.stages)
    warm = (first[0].copy(), first[3][0], static.initial_negatives)
    opt.set_design(designs[1])
    out, counts = {}, {}
    for name, w in (("staged", None), ("warm", warm)):
        before = factorizations()
        static = mechanism.static_solver(setup)
        out[name] = mechanism.initial_state(static, program, t0, setup.stages, warm=w)
        counts[name] = factorizations() - before
        assert static.initial_negatives == warm[2]
    (q_s, v_s, a_s, th_s), (q_w, v_w, a_w, th_w) = out["staged"], out["warm"]
    assert np.max(np.abs(q_s - first[0])) > 1e-6  # the designs' equilibria differ
    assert np.max(np.abs(q_w - q_s)) <= 1e-12
    assert np.max(np.abs(v_w - v_s)) <= 1e-8 * np.max(np.abs(v_s))
    assert np.max(np.abs(a_w - a_s)) <= 1e-6 * np.max(np.abs(a_s))
    assert np.allclose(th_w, th_s, rtol=1e-6, atol=1e-12)
    assert counts["warm"] < counts["staged"], counts


def test_mechanism_esl_solves_with_stale_steps_same_loop(monkeypatch):
    """The mechanism's ESL solves starting with modified Newton steps on their case's own
    last factorization (``statemaps.STALE_STEPS``, one factorization slot per case)
    against full Newton from the last state: the same objectives (measured 1.8e-8) and
    the same design (6e-8), in fewer factorizations (42 against 50).  Both rest on
    adjoints from factorizations made near the converged state
    (``mechanism.ADJOINT_STALENESS``): with the last iterate's, wherever it was made,
    the designs differed by 3e-4 after three iterations."""
    from dea_fenicsx.design import statemaps

    raw = rssr()
    raw["esl"].update(inner_iterations=3, max_outer=1)
    runs = {}
    for stale in (False, True):
        monkeypatch.setattr(statemaps, "STALE_STEPS", stale)
        before = factorizations()
        opt, hist = esl.optimize_dynamic(problem.build(scene.validate(copy.deepcopy(raw))))
        runs[stale] = (opt, factorizations() - before)
    (a, fa), (b, fb) = runs[False], runs[True]
    assert len(a.history.objective) == len(b.history.objective) == 3
    assert np.allclose(a.history.objective, b.history.objective, rtol=1e-7, atol=0)
    assert np.abs(a.alpha - b.alpha).max() <= 1e-6 * np.abs(a.alpha).max()
    assert fb < fa, (fb, fa)


def test_esl_cycles_same_objectives_with_kept_solvers():
    """Two outer cycles of the planar ESL loop with and without the kept solvers: the
    same dynamic objectives and designs to 1e-8 relative."""
    raw = planar()
    raw["esl"].update(inner_iterations=2, max_outer=2, design_tolerance=1e-12)
    hists = {}
    saved = dynamics.KEEP_ACROSS_ANALYSES
    try:
        for keep in (False, True):
            dynamics.KEEP_ACROSS_ANALYSES = keep
            hists[keep] = esl.optimize_dynamic(problem.build(scene.validate(raw)))[1]
    finally:
        dynamics.KEEP_ACROSS_ANALYSES = saved
    a, b = hists[False], hists[True]
    assert len(a["dynamic_objective"]) == len(b["dynamic_objective"]) == 2
    assert np.allclose(a["dynamic_objective"], b["dynamic_objective"], rtol=1e-8, atol=0)
    assert np.allclose(a["alpha"][-1], b["alpha"][-1], rtol=1e-8, atol=1e-14)


def test_corotated_predictor_same_states_fewer_iterations(monkeypatch):
    """The mechanism's co-rotated time-step predictor (``mechanism.PREDICTOR``, not the
    default) on four steps where neither predictor cuts a step: the same states to the
    Newton tolerance (measured 5e-11 m, 7e-10 of the coupler length) and rocker angles,
    in fewer Newton iterations (measured 40 against 48)."""
    from dea_fenicsx.solve import mechanism

    raw = rssr()
    raw["dynamics"]["t_end"] = 0.18
    raw["esl"].update(steps=[1, 2, 3, 4], values=[0.25, 0.5, 0.75, 1.0])
    runs = {}
    for kind in ("rigid", "corotated"):
        monkeypatch.setattr(mechanism, "PREDICTOR", kind)
        setup = problem.build(scene.validate(raw))
        runs[kind] = problem.analyse_dynamics(setup, keep_states=True)[1]
    a, b = runs["rigid"], runs["corotated"]
    assert a.cuts == b.cuts == 0
    assert max_state_difference(a, b) <= 1e-8 * 0.072
    assert np.allclose(a.extra["theta3"], b.extra["theta3"], rtol=0, atol=1e-10)
    assert b.newton_iterations < a.newton_iterations, (b.newton_iterations,
                                                       a.newton_iterations)


def test_a_setup_and_its_kept_solvers_are_freed_with_it():
    """A built setup, after a dynamic analysis that keeps its solvers on the model, is
    freed with everything it holds once it is dropped: the mesh, the model, the kept
    static and dynamic solvers -- and with them the MPI communicators of the mesh, of
    PETSc and of MUMPS.  (Python 3.13.0's ``singledispatchmethod`` cache, which
    ``forms.release_dispatch_caches`` turns off, kept every UFL traverser and through it
    every mesh and model alive; the kept solvers' factorizations then used up the 2,046
    communicators of the process within the test suite, and a MUMPS factorization
    aborted it.)"""
    import gc
    import weakref

    raw = load("planar_dea_dynamic.toml")
    raw["geometry"]["divisions"] = [4, 4]
    raw["voltage"]["steps"] = 2
    raw["dynamics"]["t_end"] = raw["dynamics"].get("t_start", 0.0) + 2 * raw["dynamics"]["dt"]

    def cycle():
        setup = problem.build(scene.validate(copy.deepcopy(raw)))
        problem.analyse_dynamics(setup, keep_states=False)
        kept = dynamics.kept(setup)
        assert {"static", "dynamic"} <= set(kept)
        return [weakref.ref(o) for o in (setup.space.mesh, setup.model, kept["static"],
                                         kept["dynamic"])]

    cycle()  # (the first one also makes what a process creates once)
    gc.collect()
    before = free_communicators()
    refs = cycle()
    gc.collect()
    assert [r() is None for r in refs] == [True] * 4
    assert free_communicators() == before
