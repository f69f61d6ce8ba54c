"""An accepted step is a stable, physical state, whatever the step size.

The scene: a quarter of a 20 mm x 20 mm film prestretched by dead loads (equibiaxial edge
tractions t = 150 N/m on the right and top edges, symmetry on the others), penalty law
with kappa/mu = 1e4, full electrode, voltage ramped to 30 kV -- far above its pull-in.
Its homogeneous solution (:func:`dead_load_limit`) has a limit point at 12446.07 V.
Before the acceptance test, 100 voltage steps crossed the limit point in one step and
landed on a spurious equilibrium -- the film turned inside out in its plane and crushed to
1 % of its size (in-plane stretches -0.0097, 6 negative tangent eigenvalues on the 4 x 4
mesh, 5 on the 2 x 2 one; det F ~ 1e-6 > 0) -- and the run ended 'converged' (exit 0),
while 10 or 20 steps stopped at the limit point.  Now every converged step must keep
det F > 0 at every material point and the start state's number of negative pivots.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import dolfinx_solver  # noqa: F401  (must precede dolfinx)

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar
from test_cli import _write_scene

from dea_fenicsx.base import scene, stepping
from dea_fenicsx.solve import dynamics, newton, problem

ROOT = Path(__file__).resolve().parent.parent
MU, H, A, EPS_R, KAPPA_RATIO = 1.0e5, 1.0e-3, 0.01, 4.7, 1.0e4
EPS = EPS_R * scene.EPS0
T_EDGE = 150.0   # N/m per unit reference length
V_END = 30000.0  # V
EMI = stepping.STATUS_EMI


def film(steps: int, divisions: int = 4, voltage: float = V_END) -> dict:
    return {
        "scene": {"name": "dead_load_film"},
        "geometry": {"type": "rectangle", "lower": [0.0, 0.0], "size": [A, A],
                     "divisions": [divisions, divisions]},
        "plate": {"variant": "ancf", "thickness": H},
        "material": {"law": "penalty", "shear_modulus": MU, "bulk_ratio": KAPPA_RATIO,
                     "relative_permittivity": EPS_R},
        "electrode": {"type": "full"},
        "voltage": {"value": voltage, "steps": steps},
        "loads": {"steps": 5},
        "load": [{"type": "edge", "edge": "right", "force": [T_EDGE, 0.0, 0.0]},
                 {"type": "edge", "edge": "top", "force": [0.0, T_EDGE, 0.0]}],
        "bc": [{"where": "left", "type": "symmetry"}, {"where": "bottom", "type": "symmetry"},
               {"where": "point", "at": [0.0, 0.0], "type": "fixed", "components": ["r.z"]}],
        "probe": [{"name": "corner", "at": [A, A]}],
        "output": {"figures": [], "fields": False},
    }


def dW_penalty(lam, l3, kappa):
    """(dW/dlambda, dW/dlambda3) of the penalty law at diag(lam, lam, l3)."""
    J, I1 = lam * lam * l3, 2 * lam**2 + l3**2
    c = J ** (-2 / 3)
    return (MU / 2 * c * (4 * lam - 4 / 3 * I1 / lam) + kappa * (J - 1) * 2 * lam * l3,
            MU / 2 * c * (2 * l3 - 2 / 3 * I1 / l3) + kappa * (J - 1) * lam**2)


def dead_load_limit(kappa=KAPPA_RATIO * MU, t=T_EDGE) -> float:
    """Pull-in voltage of the homogeneous dead-loaded film: the stationarity of
    W(l, l, l3) - eps/2 (Phi/H)^2 l^2/l3 - 2 (t/H)(l - 1) in l and l3, maximized over l."""
    s = t / H

    def balance(l3, lam):  # dPsi/dlam after eliminating the field with dPsi/dl3 = 0
        a, b = dW_penalty(lam, l3, kappa)
        return a + 2 * b * l3 / lam - 2 * s

    def field(lam):  # nominal field on the equilibrium path at in-plane stretch lam
        l3 = brentq(balance, 1e-3, 1.5, args=(lam,), xtol=1e-16, rtol=1e-15)
        return np.sqrt(max(-2 * dW_penalty(lam, l3, kappa)[1] * l3**2 / (EPS * lam**2), 0.0))

    res = minimize_scalar(lambda lam: -field(lam), bounds=(1.7, 3.5), method="bounded",
                          options={"xatol": 1e-12})
    return -res.fun * H


V_C = dead_load_limit()


def run_cli(raw: dict, out: Path, *extra) -> tuple[int, dict, str]:
    path = out.parent / f"{out.name}.toml"
    _write_scene(path, raw)
    proc = subprocess.run([sys.executable, "-m", "dea_fenicsx.face.cli", "run", str(path), "--out",
                           str(out), "--no-figures", "--quiet", *extra], capture_output=True,
                          text=True, cwd=ROOT, timeout=600)
    return proc.returncode, json.loads((out / "results.json").read_text()), proc.stderr


def solve(raw: dict):
    setup = problem.build(scene.validate(raw))
    return setup, problem.solve(setup)


def resolution(steps: int, max_cuts: int = 14) -> float:
    """The smallest voltage step of a stage: the resolution of its stopping voltage."""
    return V_END / steps / 2.0**max_cuts


def test_homogeneous_limit_point():
    """The reference value itself: the dead load stretches the film to ~1.6 and the
    limit point lies at in-plane stretch 2.31, 12446.07 V."""
    assert V_C == pytest.approx(12446.068, abs=1e-2)


def test_100_steps_stop_at_the_limit_point_like_10_and_20(tmp_path):
    """The issue's scene through the CLI: 100 steps now exit 3 with an electromechanical
    instability at the limit point (not 0, 'converged' on the inverted film), like 10 and
    20 steps; every accepted state has the start's inertia (0 negative pivots) and
    det F > 0, and the stopping voltages agree with each other within the step
    resolution and with the homogeneous limit point."""
    code, res, err = run_cli(film(100), tmp_path / "s100")
    assert code == 3, err
    assert res["status"] == EMI, res["message"]
    assert set(res["history"]["negative_eigenvalues"]) == {0}
    assert min(res["history"]["probes"]["corner"])[0] > 0  # never inverted
    v100 = res["last_converged_voltage"]
    for steps in (10, 20):
        code, other, err = run_cli(film(steps), tmp_path / f"s{steps}")
        assert code == 3 and other["status"] == EMI, err
        assert abs(other["last_converged_voltage"] - v100) <= resolution(steps)
    assert V_C * (1 - 2e-5) < v100 <= V_C * (1 + 1e-9), (v100, V_C)

    # the last accepted state, in process: det F > 0, the inertia of the start; with a
    # factorization per Newton iteration ('full') a step of the plate of thickness_strain
    # = 'linear' jumps onto the inverted film and is rejected by the acceptance test; the
    # Newton-Krylov steps of 'reuse' (the default, v100), and every step of the default
    # 'enhanced' plate, fail to converge there instead: the same stop either way
    for kind, strain in (("full", "linear"), ("reuse", "linear"), ("full", "enhanced")):
        raw = film(100)
        raw["plate"]["thickness_strain"] = strain
        setup, out = solve({**raw, "solver": {"newton": kind}})
        last = out.stage_results[-1]
        assert out.status == EMI and abs(last.last_voltage - v100) <= resolution(100)
        assert last.negative_eigenvalues == 0 and last.steps[-1].negative_eigenvalues == 0
        assert last.steps[-1].min_J > 0 and setup.model.min_jacobian() == pytest.approx(
            last.steps[-1].min_J, rel=1e-12)
        if (kind, strain) == ("full", "linear"):
            assert last.rejected >= 1  # the jump onto the inverted film, seen and rejected
        assert "limit point" in out.message


@pytest.mark.parametrize("steps", [7, 10, 20, 50, 100, 200])
def test_step_count_sweep_stops_at_the_limit_point(steps):
    """Any step count stops at the limit point (coarse mesh: the state is homogeneous),
    never 'converged' beyond it, with 0 negative pivots at every accepted step."""
    _, out = solve(film(steps, divisions=2))
    res = out.stage_results[-1]
    assert out.status == EMI, out.message
    assert {r.negative_eigenvalues for r in res.steps} == {0}
    assert min(r.min_J for r in res.steps) > 0
    assert V_C * (1 - 2e-5) < res.last_voltage <= V_C * (1 + 1e-9), (res.last_voltage, V_C)


def test_reference_solver_same_status_and_voltage(tmp_path):
    """The reference solver's own acceptance test (det F, the inertia of its sparse
    symmetric factorization) gives the same status, stopping voltage and step sequence
    (as the FEniCSx path with the same algorithm, a factorization per Newton iteration:
    the Newton-Krylov default cuts its steps near the limit point differently)."""
    raw = {**film(100, divisions=2), "solver": {"newton": "full"}}
    code_r, ref, err_r = run_cli(raw, tmp_path / "ref", "--solver", "reference")
    code_f, fx, err_f = run_cli(raw, tmp_path / "fx")
    assert code_r == code_f == 3, err_r + err_f
    assert ref["status"] == fx["status"] == EMI
    assert abs(ref["last_converged_voltage"] - fx["last_converged_voltage"]) <= resolution(100)
    assert set(ref["history"]["negative_eigenvalues"]) == {0}
    assert min(ref["history"]["min_J"]) > 0
    assert ref["history"]["voltage"] == pytest.approx(fx["history"]["voltage"], rel=1e-12)


@pytest.mark.slow
def test_100_steps_on_two_ranks(tmp_path):
    """The same stop on 2 MPI ranks (min det F reduced over the ranks, MUMPS's global
    inertia)."""
    path = tmp_path / "s100.toml"
    _write_scene(path, film(100))
    mpiexec = Path(sys.executable).parent / "mpiexec"
    proc = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-m", "dea_fenicsx.face.cli",
                           "run", str(path), "--out", str(tmp_path / "o"), "--no-figures",
                           "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    res = json.loads((tmp_path / "o" / "results.json").read_text())
    assert res["status"] == EMI and set(res["history"]["negative_eigenvalues"]) == {0}
    assert V_C * (1 - 2e-5) < res["last_converged_voltage"] <= V_C * (1 + 1e-9)


# ---------------------------------------------------------------------------
# the acceptance rule itself
# ---------------------------------------------------------------------------
def test_reference_inertia_matches_dense_eigenvalues():
    """The reference solver's inertia (sparse symmetric factorization, dense
    Bunch-Kaufman fallback) against dense eigenvalues, on random sparse symmetric
    indefinite matrices."""
    import scipy.sparse as sp

    from dea_fenicsx.reference import solver as rs

    rng = np.random.default_rng(4)
    for _ in range(40):
        n = int(rng.integers(5, 80))
        M = sp.random(n, n, density=0.15, random_state=rng)
        M = (M + M.T + sp.diags(rng.normal(size=n))).tocsc()
        assert rs.negative_eigenvalues(M) == int(np.sum(np.linalg.eigvalsh(M.toarray()) < 0))
    # a zero diagonal (no pivot-free LDL^T): the fallback
    M = sp.csc_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert rs.negative_eigenvalues(M) == 1



def test_acceptance_failure_rule():
    assert stepping.acceptance_failure(0.9, 0, 0) is None
    assert stepping.acceptance_failure(0.9, 3, 3) is None  # a buckled start may go on
    assert "det F <= 0" in stepping.acceptance_failure(0.0, None, 0)
    assert "det F <= 0" in stepping.acceptance_failure(-1e-3, 0, 0)
    assert "det F <= 0" in stepping.acceptance_failure(float("nan"), None, 0)
    msg = stepping.acceptance_failure(0.5, 5, 0)
    assert "from 0 to 5" in msg and "5.000e-01" in msg


def _bare_film(divisions=2, thickness_strain=None):
    raw = film(10, divisions)
    if thickness_strain is not None:
        raw["plate"]["thickness_strain"] = thickness_strain
    setup = problem.build(scene.validate(raw))
    return setup, newton.NewtonSolver(setup.model, setup.bc_dofs)


def test_an_inverted_converged_state_is_rejected():
    """A 'converged' Newton solve onto an inverted state (det F < 0: the director
    flipped) is rejected, rolled back and -- with no cut left -- the stage stops with
    an instability that names the test; the state is the start's."""
    setup, solver = _bad_solver(np.diag([1.2, 1.2, -0.5]))
    q0 = solver.x.array.copy()
    res = newton.run_stage(solver, newton.Stage("voltage", 1, (0.0, 5000.0), max_cuts=0))
    assert res.status == EMI and res.steps == [] and res.rejected == 1
    assert "det F <= 0" in res.message and "-7.200e-01" in res.message, res.message
    assert np.array_equal(solver.x.array, q0)
    assert setup.model.min_jacobian() == pytest.approx(1.0, rel=1e-12)
    assert setup.model.voltage.value == 0.0
    res = newton.run_stage(solver, newton.Stage("load", 1, load_factor=(0.0, 1.0),
                                                  max_cuts=0))
    assert res.status == stepping.STATUS_DIVERGED and "det F <= 0" in res.message


def _bad_solver(A):
    """A plate solver whose every solve 'converges' onto the affine state A."""
    setup, solver = _bare_film()

    class Bad(newton.NewtonSolver):
        def solve(self):
            setup.space.set_affine(A)
            self.x.array[:] = setup.space.q.x.array[: len(self.x.array)]
            self._sync(self.x)
            return True, 1, 2

    return setup, Bad(setup.model, setup.bc_dofs, prefix="dea_bad_")


def test_a_large_step_over_the_limit_point_is_rejected():
    """From the stable film at 12 kV one step over the limit point (12446 V) to 14 kV, no
    cuts: Newton converges onto the inverted film (5 negative pivots on this mesh; from
    this start, a step to 14 kV does -- most others diverge); the step is rejected, the
    state rolled back and the stop is an instability naming the test.  The plate of
    thickness_strain = 'linear': with the default 'enhanced' one this Newton solve fails
    instead of landing on the inverted film (a cut, and the same stop)."""
    setup, solver = _bare_film(thickness_strain="linear")
    for st in setup.stages[:-1]:
        assert newton.run_stage(solver, st).status == "converged"
    res = newton.run_stage(solver, newton.Stage("voltage", 4, (0.0, 12000.0), (1.0, 1.0)))
    assert res.status == "converged"
    q0 = solver.x.array.copy()
    res = newton.run_stage(solver, newton.Stage("voltage", 1, (12000.0, 14000.0), (1.0, 1.0),
                                                  max_cuts=0))
    assert res.status == EMI and res.rejected == 1 and res.steps == [], res.message
    assert "negative pivots of the tangent changed from 0 to 5" in res.message, res.message
    assert "above 12000 V" in res.message and "14000 V" in res.message
    assert np.array_equal(solver.x.array, q0) and setup.model.voltage.value == 12000.0


def test_a_start_state_with_negative_pivots_keeps_them():
    """A stage that starts on an unstable equilibrium (the inverted film, 5 negative
    pivots) goes on as long as their number does not change: the rule is 'no change
    between accepted steps', not 'no negative pivot'."""
    setup, solver = _bare_film()
    for st in setup.stages[:-1]:
        assert newton.run_stage(solver, st).status == "converged"
    setup.model.voltage.value = 12500.0
    setup.space.set_affine(np.diag([-0.0101, -0.0101, 0.0098]))
    solver.x.array[:] = setup.space.q.x.array[: len(solver.x.array)]
    assert solver.solve()[0]
    assert solver.converged_inertia() == 5
    res = newton.run_stage(solver, newton.Stage("voltage", 4, (12500.0, 20000.0), (1.0, 1.0)))
    assert res.status == "converged" and res.negative_eigenvalues == 5
    assert [r.negative_eigenvalues for r in res.steps] == [5, 5, 5, 5]
    assert all(r.min_J > 0 for r in res.steps)


def test_converged_inertia_is_that_of_the_converged_state():
    """The inertia comes from a factorization at the converged state, not from Newton's
    last one (of the last-but-one iterate): at the limit point's far side -- the
    inverted film -- both are 5, but in the first steps of a voltage ramp Newton's last
    factorization (of a compressed, not yet expanded iterate) can show a negative pivot
    that the converged state does not have."""
    setup, solver = _bare_film()
    for st in setup.stages[:-1]:
        newton.run_stage(solver, st)
    assert solver.converged_inertia() == 0
    setup.model.voltage.value = 12500.0
    setup.space.set_affine(np.diag([-0.0101, -0.0101, 0.0098]))
    solver.x.array[:] = setup.space.q.x.array[: len(solver.x.array)]
    solver.solve()
    assert solver.converged_inertia() == 5 and solver.negative_eigenvalues() == 5


def test_dynamics_rejects_an_inverted_step():
    """A time step that 'converges' onto an inverted state is rejected and cut; when the
    cuts are exhausted the integration stops with a message naming det F, and the state
    is the last accepted one."""
    setup, _ = _bare_film()
    ga = dynamics.GeneralizedAlphaSolver(setup.model, setup.bc_dofs,
                                         dynamics.AlphaParameters.from_rho(0.8),
                                         dynamics.VoltageProgram("constant", 0.0))
    good = ga.q_n.array.copy()

    def step(h):
        setup.space.set_affine(np.diag([1.0, 1.0, -0.2]))
        ga.q_n.array[:] = setup.space.q.x.array[: len(ga.q_n.array)]
        ga.t_n += h
        ga.set_state_to(ga.q_n)
        return True, 1

    ga.step = step
    with pytest.raises(RuntimeError, match="det F <= 0"):
        dynamics.integrate(ga, 1e-3, 1e-3, max_cuts=1)
    assert np.array_equal(ga.q_n.array, good) and ga.t_n == 0.0
    assert setup.model.min_jacobian() == pytest.approx(1.0, rel=1e-12)
