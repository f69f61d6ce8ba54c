"""The static analysis's linear solves (issue 12): the start inertia of a stage taken from
the acceptance factorization of the previous stage, the block low-rank (BLR) option of the
kept factorization (scene key solver.blr_tolerance) and what the linear solves cost
(problem.linear_record, results.json "linear_solver")."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.base.scene import SceneError
from dea_fenicsx.solve import linsolve, problem

SCENE = Path(__file__).resolve().parents[1] / "demos" / "scenes" / "planar_dea.toml"


def _raw(n: int, steps: int, **solver) -> dict:
    raw = tomllib.loads(SCENE.read_text())
    raw["output"] = {"figures": [], "fields": False}
    raw["geometry"]["divisions"] = [n, n]
    raw["voltage"]["steps"] = steps
    raw["solver"] = solver
    return raw


def _run(raw: dict):
    setup = problem.build(scene.validate(copy.deepcopy(raw)))
    out = problem.solve(setup)
    assert out.status == "converged", out.message
    u = np.array([out.probes[k]["displacement"] for k in ("O", "A", "B")])
    negative = [r.negative_eigenvalues for r in out.stage_results] + \
        [s.negative_eigenvalues for r in out.stage_results for s in r.steps]
    return setup, out, u, negative


def test_the_voltage_stage_starts_from_the_prestretch_acceptance_factorization():
    """Prestretch (1 step) then 2 voltage steps with the kept factorization: one exact
    inertia at the unstretched start, one per accepted step -- 4 factorizations, not 5 (the
    voltage stage's start state and loads are those of the prestretch's last acceptance
    test) -- and the same inertias and probes as the full Newton, which factorizes at every
    Newton iteration and at every start and accepted state."""
    # atol 1e-2 of the default (1e-13 max(mu, bulk) H L = 1.8e-10 N): the enhanced plate's
    # director length is only mu-stiff, so the default leaves ~1e-10 L in the states
    # (docs/model.md), the size of the agreement asserted below
    atol = 1.8e-12
    _, out, u, negative = _run(_raw(8, 2, atol=atol))
    lin = out.linear
    assert lin["mode"] == "reuse"
    assert lin["factorizations"] == 1 + 1 + 2
    assert lin["block_factorizations"] == lin["factorizations"]  # the in-plane subspace
    assert lin["krylov_iterations"] > 0 and lin["flops"] > 0
    _, full, u_full, negative_full = _run(_raw(8, 2, newton="full", atol=atol))
    assert full.linear["mode"] == "full"
    assert full.linear["factorizations"] == full.linear["newton_iterations"] + 1 + 1 + 1 + 2
    assert negative == negative_full == [0] * len(negative)
    assert np.max(np.abs(u - u_full)) <= 1e-10 * np.max(np.abs(u_full))


def test_blr_reaches_the_kept_factorization_and_leaves_the_answer():
    """solver.blr_tolerance sets ICNTL(35) = 2 and CNTL(7) on the kept factorization's
    MUMPS matrix; the converged probes and inertias are those of the full-rank run to
    1e-10 (relative).  (On this small mesh MUMPS compresses little -- its fronts are
    at most a few hundred rows -- so this checks the plumbing and that an approximate
    preconditioner of the exact tangent leaves the answer; the effect on the cost at
    80x80 and 160x160 is in docs/performance.md, demos/bench_scaling.py.)"""
    _, _, u0, neg0 = _run(_raw(10, 2))
    setup, out, u1, neg1 = _run(_raw(10, 2, blr_tolerance=1e-2))
    assert out.linear["blr_tolerance"] == 1e-2
    assert neg1 == neg0
    assert np.max(np.abs(u1 - u0)) <= 1e-10 * np.max(np.abs(u0))
    solver = problem.static_solver(setup)
    solver.converged_inertia()  # the kept factorization (solver.newton = 'reuse')
    F = linsolve.factor_matrix(solver.reuse.ksp.getPC())
    assert F.getMumpsIcntl(35) == 2
    assert F.getMumpsCntl(7) == pytest.approx(1e-2)
    # the full Newton's SNES factorizations stay exact (no MUMPS controls of their own)
    assert linsolve.mumps_controls(1, solver.snes.getKSP().getPC().getPythonContext().config) == {}


def test_blr_tolerance_is_checked():
    with pytest.raises(SceneError, match="blr_tolerance"):
        scene.validate(_raw(4, 1, blr_tolerance=-1.0))
