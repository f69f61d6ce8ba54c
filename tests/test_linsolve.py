"""The linear-solver options (solve.linsolve): the default is the historical MUMPS LDL^T,
and other MUMPS choices give the same static solution to 1e-10."""

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.base import scene
from dea_fenicsx.solve import linsolve, problem

SCENE = Path(__file__).resolve().parents[1] / "demos" / "scenes" / "planar_dea.toml"


def test_default_options_are_the_historical_ones():
    assert linsolve.solver_options(1000) == {"ksp_type": "preonly", "pc_type": "cholesky",
                                             "pc_factor_mat_solver_type": "mumps"}


def test_option_choices_and_errors():
    cfg = linsolve.LinearSolverSettings(ordering="pord", parallel_ordering="ptscotch",
                                        blr_tolerance=1e-10, memory_relaxation=50)
    opts = linsolve.solver_options(1000, 2, cfg)
    assert opts["mat_mumps_icntl_7"] == 4
    assert (opts["mat_mumps_icntl_28"], opts["mat_mumps_icntl_29"]) == (2, 1)
    assert (opts["mat_mumps_icntl_35"], opts["mat_mumps_cntl_7"]) == (2, 1e-10)
    assert opts["mat_mumps_icntl_14"] == 50
    assert "mat_mumps_icntl_28" not in linsolve.solver_options(1000, 1, cfg)  # serial
    assert "mat_mumps_icntl_13" not in opts  # the inertia must stay global
    with pytest.raises(ValueError, match="ordering"):
        linsolve.mumps_options(ordering="nested")
    with pytest.raises(ValueError, match="BLR"):
        linsolve.mumps_options(blr_tolerance=-1.0)


def _solve(n: int) -> tuple[np.ndarray, list[int], int]:
    """Probe displacements, negative pivots per step, and the ordering MUMPS used
    (INFOG(7)) in a factorization of the Newton solver after the analysis."""
    raw = tomllib.loads(SCENE.read_text())
    raw["output"] = {"figures": [], "fields": False}
    raw["geometry"]["divisions"] = [n, n]
    raw["voltage"]["steps"] = 3
    setup = problem.build(scene.validate(copy.deepcopy(raw)))
    out = problem.solve(setup)
    assert out.status == "converged", out.message
    u = np.array([out.probes[k]["displacement"] for k in ("O", "A", "B")])
    negative = [s.negative_eigenvalues for r in out.stage_results for s in r.steps]
    solver = problem.static_solver(setup)
    solver.converged_inertia()
    # the factorization of the exact inertia: the kept one (solver.newton = 'reuse', the
    # default) or the SNES's
    ksp = solver.reuse.ksp if solver.reuse is not None else solver.snes.getKSP()
    used = ksp.getPC().getFactorMatrix().getMumpsInfog(7)
    return u, negative, used


@pytest.mark.parametrize("ordering", ["pord", "amd"])
def test_orderings_reach_mumps_and_give_the_same_solution(ordering, monkeypatch):
    u0, neg0, used0 = _solve(6)
    monkeypatch.setattr(linsolve, "settings", linsolve.LinearSolverSettings(ordering=ordering))
    u1, neg1, used1 = _solve(6)
    assert used1 == linsolve.ORDERINGS[ordering] != used0  # the choice is MUMPS's ordering
    assert neg1 == neg0
    assert np.max(np.abs(u1 - u0)) <= 1e-10 * np.max(np.abs(u0))
