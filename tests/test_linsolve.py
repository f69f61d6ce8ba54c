"""The linear-solver options (solve.linsolve): the default is the historical MUMPS LDL^T
(of the free rows), and other MUMPS choices give the same static solution to 1e-10."""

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
    used = linsolve.factor_matrix(ksp.getPC()).getMumpsInfog(7)
    return u, negative, used


@pytest.mark.parametrize("ordering", ["pord", "amd"])
def test_orderings_reach_mumps_and_give_the_same_solution(ordering, monkeypatch):
    u0, neg0, used0 = _solve(6)
    monkeypatch.setattr(linsolve, "settings", linsolve.LinearSolverSettings(ordering=ordering))
    u1, neg1, used1 = _solve(6)
    assert used1 == linsolve.ORDERINGS[ordering] != used0  # the choice is MUMPS's ordering
    assert neg1 == neg0
    assert np.max(np.abs(u1 - u0)) <= 1e-10 * np.max(np.abs(u0))


def _constrained_matrix(n: int, fixed: np.ndarray, d: float, shift: float):
    """A sparse symmetric (indefinite for shift > 2) matrix: the 1D Laplacian stencil
    [-1, 2, -1] minus ``shift`` I, then the rows and columns ``fixed`` zeroed with
    diagonal ``d`` (as the solvers' zeroRowsColumns)."""
    from petsc4py import PETSc

    A = PETSc.Mat().createAIJ((n, n), nnz=3, comm=PETSc.COMM_SELF)
    for i in range(n):
        A.setValue(i, i, 2.0 - shift)
        if i > 0:
            A.setValue(i, i - 1, -1.0)
        if i < n - 1:
            A.setValue(i, i + 1, -1.0)
    A.assemble()
    A.zeroRowsColumns(fixed.astype(PETSc.IntType), diag=d)
    return A


def _direct(A, free_rows: bool, fixed, monkeypatch):
    from petsc4py import PETSc

    monkeypatch.setattr(linsolve, "FREE_ROWS", free_rows)
    ksp = PETSc.KSP().create(PETSc.COMM_SELF)
    ksp.setType("preonly")
    linsolve.direct_solver(ksp, A, fixed)
    ksp.setOperators(A, A)
    ksp.setUp()
    return ksp


@pytest.mark.parametrize("shift, d", [(0.0, 3.0), (2.5, 3.0), (2.5, -2.0)])
def test_free_rows_solve_and_inertia_are_those_of_the_whole_matrix(shift, d, monkeypatch):
    """FreeRowsCholesky factorizes only the free rows: its solution of K x = b, right-hand
    side on the fixed rows included, is the whole matrix's to round-off, and its negative
    pivots are the whole matrix's (Sylvester), a negative fixed diagonal included; the
    eigenvalues of the stencil are 2 - 2 cos(k pi / (n + 1)) - shift, so shift 2.5 makes
    about a quarter of the free ones negative."""
    n = 40
    fixed = np.array([0, 7, 8, 20, 30, 39])  # 15 %: above FREE_ROWS_MIN_FRACTION
    A = _constrained_matrix(n, fixed, d, shift)
    x = {}
    neg = {}
    for free_rows in (False, True):
        ksp = _direct(A, free_rows, fixed, monkeypatch)
        b = A.createVecRight()
        b.array[:] = np.sin(np.arange(n) + 1.0)
        out = b.duplicate()
        ksp.solve(b, out)
        assert ksp.getConvergedReason() > 0
        x[free_rows] = out.array.copy()
        neg[free_rows] = linsolve.negative_pivots(ksp.getPC())
        assert (ksp.getPC().getType() == "python") == free_rows
    dense = A.convert("dense").getDenseArray()
    expect = int(np.sum(np.linalg.eigvalsh(dense) < 0))
    assert neg[True] == neg[False] == expect
    assert expect > 0 if (shift > 2 or d < 0) else expect == 0
    assert np.max(np.abs(x[True] - x[False])) <= 1e-12 * np.max(np.abs(x[False]))
    assert np.allclose(x[True][fixed], np.sin(fixed + 1.0) / d, rtol=1e-15, atol=0)


def test_free_rows_give_the_static_solution_of_the_whole_matrix(monkeypatch):
    """The planar DEA (in-plane subspace: 5 of 12 unknowns per vertex fixed) with and
    without FREE_ROWS: the same probes to 1e-10 and the same inertia at every step."""
    u1, neg1, _ = _solve(6)
    monkeypatch.setattr(linsolve, "FREE_ROWS", False)
    u0, neg0, _ = _solve(6)
    assert neg1 == neg0
    assert np.max(np.abs(u1 - u0)) <= 1e-10 * np.max(np.abs(u0))


def test_few_fixed_rows_keep_the_whole_matrix(monkeypatch):
    """Below FREE_ROWS_MIN_FRACTION of fixed rows the whole matrix is factorized (the free
    block's extraction would cost more than the fixed rows do)."""
    fixed = np.array([0, 39])
    A = _constrained_matrix(40, fixed, 3.0, 0.0)
    assert _direct(A, True, fixed, monkeypatch).getPC().getType() == "cholesky"
