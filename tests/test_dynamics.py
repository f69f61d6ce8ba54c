"""Dynamics: generalized-alpha on the ANCF plate.

* the small-amplitude vibration frequency of the prestretched, framed membrane against
  the membrane value f11 = sqrt(S11/rho)/(sqrt(2) a0) (reference side a0, second
  Piola-Kirchhoff prestress S11 of the homogeneous prestretch);
* energy conservation of the undamped rho_inf = 1 integrator: the total energy varies
  by less than 1e-4 of the kinetic energy (stated bound), shrinking like h^2;
* second-order convergence in time (rho_inf = 0.8) against a fine-step solution;
* the ESL property: the static problem under the ESL of a step returns that step's state.
"""

import tomllib
from pathlib import Path

import numpy as np

from dea_fenicsx.base import plan, scene
from dea_fenicsx.design import esl
from dea_fenicsx.solve import dynamics, newton, problem

ROOT = Path(__file__).parent.parent
MU, BULK, RHO, LP = 45e3, 45e6, 960.0, 2.0
A0 = 0.04 / LP  # reference side of the film


def f11():
    l3 = plan.homogeneous_thickness_stretch(LP, MU, BULK, "logJ")
    P11 = MU * LP - MU / LP + BULK * np.log(LP * LP * l3) / LP
    return np.sqrt(P11 / LP / RHO) / (np.sqrt(2) * A0)


def prestretched(n=8, voltage=0.0, electrode=True):
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea.toml").read_text())
    raw["geometry"]["divisions"] = [n, n]
    raw["plate"]["subspace"] = "full"  # the kick below moves the (planar) film out of plane
    raw["voltage"]["value"] = voltage
    if not electrode:
        raw["electrode"] = {"type": "full"}
    raw["output"] = {"figures": [], "fields": False}
    setup = problem.build(scene.validate(raw))
    st = newton.NewtonSolver(setup.model, setup.bc_dofs)
    for stage in setup.stages:
        if stage.name == "prestretch":
            assert newton.run_stage(st, stage).status == "converged"
    return setup, st


def kick(solver, setup, amplitude=0.5):
    """Initial velocity in the (1,1) membrane mode, in z (values and gradients)."""
    X = setup.space.Q.tabulate_dof_coordinates()
    n = setup.space.Q.dofmap.index_map.size_local
    x, y = (X[:n, 0] + A0 / 2) * np.pi / A0, (X[:n, 1] + A0 / 2) * np.pi / A0
    v = solver.v_n.array.reshape(-1, 12)
    v[:, 2] = amplitude * np.sin(x) * np.sin(y)
    v[:, 5] = amplitude * np.pi / A0 * np.cos(x) * np.sin(y)
    v[:, 8] = amplitude * np.pi / A0 * np.sin(x) * np.cos(y)
    solver.v_n.array[solver.bc_local] = 0.0


def free_vibration(rho_inf, dt, periods, n=8, amplitude=0.5):
    setup, st = prestretched(n)
    ga = dynamics.GeneralizedAlphaSolver(setup.model, setup.bc_dofs,
                                         dynamics.AlphaParameters.from_rho(rho_inf),
                                         dynamics.VoltageProgram("constant", 0.0))
    ga.set_bc_values(st.bc_values)
    st.x.copy(ga.q_n)
    kick(ga, setup, amplitude)
    T = 1 / f11()
    return ga, dynamics.integrate(ga, periods * T, dt * T, probes={"O": (0.0, 0.0)},
                                  baseline={"O": np.zeros(3)}, keep_states=False)


def test_membrane_frequency():
    _, traj = free_vibration(1.0, 1 / 40, 3, amplitude=1e-3)  # small amplitude: linear
    w, t = np.array(traj.probes["O"])[:, 2], np.array(traj.t)
    up = [t[i] - w[i] * (t[i + 1] - t[i]) / (w[i + 1] - w[i])
          for i in range(len(w) - 1) if w[i] < 0 <= w[i + 1]]
    f_num = (len(up) - 1) / (up[-1] - up[0])
    assert abs(f_num / f11() - 1) < 5e-3, (f_num, f11())


def test_energy_conservation_rho1():
    drifts = []
    for dt in (1 / 20, 1 / 40):
        _, traj = free_vibration(1.0, dt, 1)
        E = np.array(traj.kinetic) + np.array(traj.potential)
        drifts.append(np.abs(E - E[0]).max() / traj.kinetic[0])
    assert drifts[1] < 1e-4, drifts
    assert drifts[0] / drifts[1] > 3.0, drifts  # ~h^2


def test_second_order_in_time():
    def w_end(dt):
        _, traj = free_vibration(0.8, dt, 0.5)
        return np.array(traj.probes["O"])[-1, 2]

    ref = w_end(1 / 320)
    errs = [abs(w_end(dt) - ref) for dt in (1 / 20, 1 / 40, 1 / 80)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 1.8), (errs, rates)


def test_static_solve_under_esl_returns_the_dynamic_state():
    setup, st = prestretched(8, voltage=5000.0)
    prog = dynamics.VoltageProgram("sine", 5000.0, frequency=50.0)
    ga = dynamics.GeneralizedAlphaSolver(setup.model, setup.bc_dofs,
                                         dynamics.AlphaParameters.from_rho(0.8), prog,
                                         rayleigh=(20.0, 0.0))
    ga.set_bc_values(st.bc_values)
    st.x.copy(ga.q_n)
    q_pre = st.x.array.copy()
    traj = dynamics.integrate(ga, 0.01, 0.001)
    cases = esl.equivalent_static_loads(ga, traj, [4, 7, 10])
    static = newton.NewtonSolver(setup.model, setup.bc_dofs)
    static.set_bc_values(st.bc_values)
    for case in cases:
        static.set_extra_force(case.force)
        setup.model.voltage.value = case.voltage
        static.x.array[:] = q_pre  # from the prestretched state, not from q_i
        ok, _, _ = static.solve()
        assert ok
        q_i = traj.q[case.step]
        err = np.abs(static.x.array - q_i).max() / np.abs(q_i - q_pre).max()
        assert err < 1e-8, err
        # |F_i + (M a_i + C v_i)| / |M a_i + C v_i|: a diagnostic of the integrator's
        # balance-point offset, reported with each case
        assert np.isfinite(case.integrator_mismatch)


def test_kelvin_voigt_dissipates():
    """A voltage switched on at t = 0 drives the film in its plane; with Kelvin-Voigt
    damping (rho_inf = 1, so no numerical dissipation) the total energy, kinetic plus
    enthalpy at the constant voltage, decreases monotonically, by a finite amount."""
    setup, st = prestretched(8)
    ga = dynamics.GeneralizedAlphaSolver(setup.model, setup.bc_dofs,
                                         dynamics.AlphaParameters.from_rho(1.0),
                                         dynamics.VoltageProgram("constant", 5000.0),
                                         kelvin_voigt=2e-3)
    ga.set_bc_values(st.bc_values)
    st.x.copy(ga.q_n)
    traj = dynamics.integrate(ga, 0.01, 0.0005, probes={"O": (0.0, 0.0)},
                              baseline={"O": np.zeros(3)}, keep_states=False)
    E = (np.array(traj.kinetic) + np.array(traj.potential))[1:]
    scale = max(traj.kinetic)
    assert np.all(np.diff(E) < 1e-9 * scale), np.diff(E).max() / scale
    assert E[0] - E[-1] > 0.1 * scale
    assert np.array(traj.probes["O"])[-1, 0] > 0  # the electrode pushes O towards +X
