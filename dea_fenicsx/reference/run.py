"""Run a static or dynamic ANCF scene with the independent NumPy reference solver.

Dynamic scenes (``scene.analysis = 'dynamic'``): see :func:`run_dynamic` and the
comment above it (mass matrix, Rayleigh damping and generalized-alpha of
:mod:`reference_solver`, voltage programme :class:`VoltageProgramme` implemented here).

``dea-fenicsx run SCENE --solver reference`` lands here.  The scene semantics are those
of :mod:`dea_fenicsx.solve.problem` (same mesh, boundary conditions, stages, probes, energies
and result format), but every piece of mechanics comes from
:mod:`dea_fenicsx.reference.solver` (hand-derived residual and tangent, sparse LU Newton)
and from this module: nothing of the UFL code (``kinematics``, ``material``, ``model``,
``solvers``) is imported, so an agreement between the two solvers means something.

Shared with the FEniCSx path, because they are *input policy*, not mechanics:
the validated scene (:mod:`scene`), the mesh generators (:func:`base.plan.plate_mesh`,
:mod:`geometry`), the nodal level-set values (:mod:`electrode`'s NumPy functions), the
rule of which (field, component) a boundary-condition kind fixes
(:func:`base.plan.bc_components`) and the result format (:mod:`results`).

Computed independently here: the nodes of the boundary edges and point conditions, the
load vectors, the homogeneous prestretch state (its thickness stretch from
:math:`P_{33} = 0` of the reference solver's own stress), the Newton stepping with step
cuts, the probe interpolation (containing cell found and the bilinear map inverted here,
then the reference solver's ACM shape functions), the energies and the electrode area.

Stages (each only if the scene asks for it), as in :mod:`analysis`:

1. ``prestretch`` (``prestretch.mode = 'stage'``): reference mesh = frame mesh /
   lambda_p; the boundary values go linearly from the reference to the homogeneous state
   diag(lambda_p, lambda_p, lambda_3); the initial guess of each step is the homogeneous
   state diag(l, l, l3(l)), l = 1 + s (lambda_p - 1).
2. ``load``: loads ramped by the load factor 0 -> 1, prescribed displacements added.
3. ``voltage``: voltage ramped 0 -> ``voltage.value`` at constant load factor.

Each step is solved by :func:`newton` here (the reference solver's hand-derived residual
and tangent, a consistent Dirichlet predictor, sparse LU; by default it iterates to the
round-off level rather than to the FEniCSx default ``1e-13 max(mu, bulk) H L``, so the
reference is the tighter of the two; an explicit ``solver.atol`` is honoured).  A failed
step is halved and the step grows back after a success; the stage stops when the step
falls below ``2**-solver.max_cuts`` of the initial one, and a stopped voltage stage is
classified as an electromechanical instability when Bergan's current stiffness parameter
S_k = (dPhi^2_k / |dq_k|) / (dPhi^2_1 / |dq_1|) of the last accepted step is below 0.05
(the policy of :func:`solvers.run_stage`).  The acceptance test of a converged step is
that policy's too (:func:`stepping.acceptance_failure`): det F > 0 at every material point
(:func:`reference_solver.min_det_F`; the assembly already turns det F <= 0 into NaN) and
the number of negative eigenvalues of the free-DOF tangent at the converged state
(:func:`reference_solver.negative_eigenvalues`, a symmetric factorization) equal to that
of the stage's start state; a step that fails it is rolled back and cut, and a stage
that stops after such a rejection is classified by :func:`stepping.classify_unstable_stop`.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

from dea_fenicsx import __version__
from dea_fenicsx.base import results as results_mod
from dea_fenicsx.base.plan import Plan, as_plan
from dea_fenicsx.base.scene import Scene, SceneError
from dea_fenicsx.base.stepping import (
    INSTABILITY_RATIO,
    STATUS_OK,
    StageResult,
    acceptance_failure,
    step_stage,
)
from dea_fenicsx.reference import solver as rs
from dea_fenicsx.reference.setup import (  # noqa: F401  (re-exported)
    _affine_state,
    _edge_on_side,
    _evaluate,
    _mesh_area,
    _Setup,
    _Stage,
    build,
    electrode_area,
    energies,
    evaluate,
    interpolate,
    locate,
    thickness_stretch,
)

SOLVER_NAME = "dea-fenicsx-reference"
EXIT_OK, EXIT_INPUT, EXIT_STOPPED = 0, 2, 3


# ---------------------------------------------------------------------------
# Stepping
# ---------------------------------------------------------------------------
def _apply(setup: _Setup, voltage: float, load_factor: float) -> None:
    """Put the step's voltage and loads into the problem (assembled at factor 1)."""
    pb = setup.problem
    pb.voltage = float(voltage)
    pb.point_forces = [(n, load_factor * f) for n, f in setup.point_loads]
    pb.edge_tractions = [(e, load_factor * t) for e, t in setup.edge_loads]


def _solve_linear(A, b):
    """x with A x = b (A symmetric, CSC): SuperLU in symmetric mode with a minimum-degree
    ordering of A + A^T and no pivoting (fast), checked, else SuperLU with partial pivoting."""
    try:
        x = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True}).solve(b)
        if np.all(np.isfinite(x)) and \
                np.linalg.norm(A @ x - b) <= 1e-8 * max(np.linalg.norm(b), 1e-300):
            return x
    except RuntimeError:
        pass
    try:
        x = spla.splu(A).solve(b)
    except RuntimeError:        # singular
        return None
    return x if np.all(np.isfinite(x)) else None


def _state(pb, q):
    """(R, K) at q at the problem's current loads, or None if not finite (e.g. det F <= 0)."""
    st = rs.finite_assembly(pb, q, 1.0)
    return None if st is None else st[1:]


def newton(pb: rs.ReferenceProblem, q: np.ndarray, d_idx: np.ndarray, d_new: np.ndarray,
           free: np.ndarray, rtol: float, atol: float, floor: float, max_it: int,
           stol: float = 1e-12, return_tangent: bool = False):
    """Newton solve of R_f(q) = 0 with the Dirichlet DOFs moved from q[d_idx] to d_new.

    The first correction is the consistent predictor K_ff dq_f = -(R_f + K_fd dq_d) (it
    also applies the Dirichlet increment); R0 is the norm of its right-hand side.  The
    iteration stops when ||R_f|| <= max(rtol R0, atol), or -- at round-off -- when the
    correction is below ``stol`` ||q|| (PETSc SNES's step test) or the residual no longer
    halves while ||R_f|| <= max(1e-6 R0, floor), ``floor`` an estimate of the round-off
    level of the internal force.  (The stagnation test matters for the 'enhanced' plate
    at large bulk ratios: its director length is only mu-stiff, so the bulk-size
    round-off of the residual moves the correction by more than ``stol`` ||q||.)
    With atol = 0 (the default here) the state is thus converged to round-off.
    A correction leading to a non-finite state is halved (up to 12 times).
    Returns (converged, q, iterations); q is the input state if not converged.  With
    ``return_tangent``: (converged, q, iterations, K_ff at q -- the converged state -- or
    None).
    """
    def out(ok, q_out, its, Kff=None):
        return (ok, q_out, its, Kff if ok else None) if return_tangent else (ok, q_out, its)

    q_in = q
    q = q.copy()
    st = _state(pb, q)
    if st is None:
        return out(False, q_in, 0)
    R, K = st
    dq_d = d_new - q[d_idx]
    Kfree = K[free]
    rhs = -R[free] - (Kfree[:, d_idx] @ dq_d if len(d_idx) else 0.0)
    R0 = float(np.linalg.norm(rhs))
    if R0 <= atol and not np.any(dq_d):
        return out(True, q, 0, Kfree[:, free].tocsc())

    last = [np.inf]

    def converged(res, alpha, dq_f, q):
        stalled, last[0] = res >= 0.5 * last[0], res  # no progress: at round-off
        return res <= max(rtol * R0, atol) or (
            (alpha * np.linalg.norm(dq_f) <= stol * np.linalg.norm(q) or stalled)
            and res <= max(1e-6 * R0, floor))

    res = rs.newton_backtracking(lambda x: _state(pb, x), q, st, rhs, free,
                                 lambda st, b: _solve_linear(st[1][free][:, free].tocsc(), b),
                                 converged, max_it, dirichlet=(d_idx, d_new, dq_d))
    if not res.converged:
        return out(False, q_in, res.iterations)
    return out(True, res.x, res.iterations,
               res.state[1][free][:, free].tocsc() if return_tangent else None)


def _run_stage(setup: _Setup, stage: _Stage, q: np.ndarray, probe, log,
               instability_ratio: float = INSTABILITY_RATIO):
    """One stage with step cutting and the acceptance test of a converged step (the
    policy of ``solvers.run_stage``); returns (q, result)."""
    t0 = time.perf_counter()
    pb = setup.problem
    free = np.setdiff1d(np.arange(pb.num_dofs), setup.d_idx)
    sc = setup.plan.solver
    atol = setup.plan.newton_atol if setup.plan.newton_atol is not None else 0.0
    floor = rs._default_atol(pb)
    d_start = q[setup.d_idx].copy()
    v0, v1 = stage.voltage
    l0, l1 = stage.load_factor
    def at(s):
        return v0 + s * (v1 - v0), l0 + s * (l1 - l0), d_start + s * (stage.bc_target - d_start)

    records = []
    # the inertia of the start state, at the start loads: every accepted step must keep it
    _apply(setup, *at(0.0)[:2])
    st0 = _state(pb, q)
    inertia = rs.negative_eigenvalues(st0[1][free][:, free]) if st0 is not None else -1
    trial = {}

    def try_step(s, s_try):
        v, lf, d_new = at(s_try)
        _apply(setup, v, lf)
        if stage.predictor is not None:
            guess = stage.predictor(s_try).reshape(-1)
            guess[setup.d_idx] = d_new
        else:
            guess = q.copy()
        ok, trial["q"], its, trial["Kff"] = newton(
            pb, guess, setup.d_idx, d_new, free, sc.rtol, atol, floor, sc.max_iterations,
            return_tangent=True)
        trial["v_prev"], trial["v"], trial["lf"] = at(s)[0], v, lf
        return ok, its, ""

    def acceptance():   # no inverted material, the inertia of the start state
        min_J = rs.min_det_F(pb, trial["q"])
        negative = rs.negative_eigenvalues(trial["Kff"]) if min_J > 0 else None
        return min_J, negative, acceptance_failure(min_J, negative, inertia)

    def accept(_s, s_try, its, min_J, negative):
        nonlocal q
        q_new, v, v_prev = trial["q"], trial["v"], trial["v_prev"]
        dv2, norm = v * v - v_prev * v_prev, float(np.linalg.norm(q_new - q))
        q = q_new
        records.append({"stage": stage.name, "s": s_try, "voltage": v,
                        "load_factor": trial["lf"], "newton_iterations": its,
                        "negative_eigenvalues": negative, "min_J": min_J,
                        "probes": probe(q)})
        return dv2 / norm if dv2 > 0 and norm > 0 else None

    status, message, s, cuts, its_total, ratio, rejected = step_stage(
        stage.name, stage.steps, stage.max_cuts, stage.voltage, inertia, try_step,
        acceptance, accept, lambda _s: None, log, instability_ratio)
    v_last, lf_last, _ = at(s)
    _apply(setup, v_last, lf_last)   # the problem holds the loads of the returned state
    return q, StageResult(status, message, s, v_last, records, cuts, its_total,
                          time.perf_counter() - t0, ratio, inertia, rejected)


# ---------------------------------------------------------------------------
# Whole run
# ---------------------------------------------------------------------------
def nodal_fields(setup: _Setup, q: np.ndarray) -> dict[str, np.ndarray]:
    """Vertex fields in the exchange-format layout (reference coordinates of the model)."""
    qb = np.asarray(q).reshape(-1, 4, 3)
    X = np.column_stack([setup.points, np.zeros(len(setup.points))])
    pb = setup.problem
    ind = (np.ones(len(X)) if pb.phi is None else
           rs.smoothed_heaviside(pb.phi, pb.heaviside_width, pb.heaviside_floor))
    return {"reference_coordinates": X, "position": qb[:, 0].copy(), "r_x": qb[:, 1].copy(),
            "r_y": qb[:, 2].copy(), "r_z": qb[:, 3].copy(), "displacement": qb[:, 0] - X,
            "indicator": np.asarray(ind, dtype=float)}


def run_scene(scene: Scene, log: Callable[[str], None] | None = None):
    """Solve a validated static ANCF scene; returns (result dict, nodal fields dict).

    Raises:
        SceneError: Lagrange variant, triangles, a point condition or load not at a mesh
            vertex, an edge without mesh edges, a probe outside the mesh.
    """

    log = log or (lambda _m: None)
    setup = build(scene, log)
    t0 = time.perf_counter()
    names = list(setup.probes)
    located = locate(setup.points, setup.cells, np.array([setup.probes[n] for n in names])) \
        if names else []
    baseline = {"r": np.column_stack([np.array([setup.probes[n] for n in names]).reshape(-1, 2),
                                      np.zeros(len(names))]), "frozen": False}

    def probe(qq):
        if not names:
            return {}
        r = evaluate(setup, qq, located)
        return {n: (r[i] - baseline["r"][i]).tolist() for i, n in enumerate(names)}

    q = setup.q0.copy()
    _apply(setup, 0.0, 0.0)
    status, message, stage_results = STATUS_OK, "converged", []
    for stage in setup.stages:  # (each with the plan's solver.max_cuts)
        if stage.name != "prestretch" and names and not baseline["frozen"]:
            baseline["r"], baseline["frozen"] = evaluate(setup, q, located), True
        q, res = _run_stage(setup, stage, q, probe, log)
        stage_results.append(res)
        if res.status != STATUS_OK:
            status, message = res.status, res.message
            break
    t_solve = time.perf_counter() - t0

    history = results_mod.stage_history(stage_results, names)
    final = evaluate(setup, q, located) if names else np.zeros((0, 3))
    probes = {n: {"at": list(as_plan(scene).probe[i].at), "position": final[i].tolist(),
                  "displacement": (final[i] - baseline["r"][i]).tolist()}
              for i, n in enumerate(names)}
    result = results_mod.record(
        solver={"name": SOLVER_NAME, "version": __version__, "variant": "ancf",
                "numpy": np.__version__,
                "quadrature": {"in_plane_points": setup.problem.n_gauss,
                               "thickness_points": setup.problem.n_gauss_z}},
        scene=scene, status=status, message=message,
        mesh=(len(setup.cells), len(setup.points), setup.problem.num_dofs),
        probes=probes, history=history, energies=energies(setup, q),
        electrode_area=electrode_area(setup),
        electrode_fraction=electrode_area(setup) / _mesh_area(setup),
        stages=setup.stages, stage_results=stage_results,
        last_converged_voltage=setup.problem.voltage,
        timings={**setup.timings, "solve": t_solve})
    return result, nodal_fields(setup, q)


def main(scene: Scene, out: Path, log: Callable[[str], None] | None = None) -> int:
    """Run a scene with the reference solver and write its result into ``out``.

    Exit codes as in :mod:`cli`: 0 converged, 2 scene not runnable by this solver
    (nothing written), 3 stopped early (results up to the last converged step).
    The result is written into a temporary sibling directory that is renamed to
    ``out`` at the end (an existing ``out`` is replaced only if it is a result directory).
    """
    log = log or (lambda _m: None)
    out = Path(out)
    t0 = time.perf_counter()
    plan = as_plan(scene)
    try:
        if plan.mechanism.type != "none":
            raise SceneError("mechanism: the reference solver has no multibody joints; run "
                             "mechanism scenes with the FEniCSx solver")
        follower = [i for i, ld in enumerate(plan.load) if ld.type in ("moment", "pressure")]
        if follower or plan.geometry.type == "disc":
            what = (f"load[{follower[0]}]: the reference solver has no moment or pressure "
                    "loads" if follower else "geometry.type: the reference solver has no disc")
            raise SceneError(f"{what}; run this scene with the FEniCSx solver")
        if plan.analysis == "dynamic":
            result, fields = run_dynamic(scene, log)
        else:
            result, fields = run_scene(scene, log)
    except SceneError as err:
        import sys
        print(f"error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except RuntimeError as err:     # a dynamic scene whose initial static stages failed
        import sys
        print(f"stopped: {err}", file=sys.stderr)
        return EXIT_STOPPED
    t1 = time.perf_counter()
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    try:
        tmp.mkdir(parents=True, exist_ok=False)
        result["timings"]["output"] = 0.0
        results_mod.write(tmp, result, fields if plan.output.fields else None)
        result["timings"]["output"] = time.perf_counter() - t1
        results_mod.write(tmp, result, None)
        if out.exists():
            if not (out / "results.json").exists():
                raise RuntimeError(f"refusing to replace {out}: it is not a result directory")
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    log(f"wrote {out}")
    probes = ", ".join(f"{n}: u = ({p['displacement'][0]:.4e}, {p['displacement'][1]:.4e}, "
                       f"{p['displacement'][2]:.4e}) m" for n, p in result["probes"].items())
    if plan.analysis == "dynamic" and result["status"] == STATUS_OK:
        print(f"{scene.name}: dynamic done ({time.perf_counter() - t0:.1f} s, reference "
              f"solver) -> {out}")
        return EXIT_OK
    print(f"{scene.name}: {result['status']} ({time.perf_counter() - t0:.1f} s, reference "
          f"solver) -> {out}" + (f"; {probes}" if probes else ""))
    if result["status"] != STATUS_OK:
        import sys
        print(f"stopped: {result['message']}", file=sys.stderr)
        return EXIT_STOPPED
    return EXIT_OK


# ---------------------------------------------------------------------------
# Dynamics (scene.analysis = 'dynamic')
# ---------------------------------------------------------------------------
# The semantics of dynamics.analyse / cli._dynamic, with the mechanics of the reference
# solver: static stages before the voltage (prestretch, loads; a voltage stage to Phi(0)
# only if Phi(0) != 0), then generalized-alpha (or Newmark) from rest with the reference
# solver's consistent mass matrix (in-plane rule of quadrature degree
# plate.quadrature_degree + 2, two points in z), Rayleigh damping C = a_M M + a_K K0 (K0 the
# reference tangent at the initial state), its own Newton loop (rs.alpha_step), output every
# dynamics.dt, a failing step halved at most dynamics.max_cuts times.  Probe displacements
# are measured from the state at t = 0.
@dataclasses.dataclass(frozen=True)
class VoltageProgramme:
    """Phi(t) from the scene's [voltage] section (implemented here, independently)."""

    kind: str
    value: float
    frequency: float = 1.0
    offset: float = 0.0
    ramp_time: float = 1.0
    table_time: tuple = ()
    table_value: tuple = ()

    @classmethod
    def from_scene(cls, scene: Scene | Plan) -> VoltageProgramme:
        """The programme of the [voltage] section of a plan (or of a scene)."""
        v = as_plan(scene).voltage
        return cls(v.program, float(v.value), float(v.frequency), float(v.offset),
                   float(v.ramp_time), tuple(float(x) for x in v.table_time),
                   tuple(float(x) for x in v.table_value))

    def __call__(self, t: float) -> float:
        t = float(t)
        if self.kind == "constant":
            return self.value
        if self.kind == "ramp":
            return self.value * min(1.0, max(0.0, t / self.ramp_time))
        if self.kind == "sine":
            return self.offset + self.value * float(np.sin(2.0 * np.pi * self.frequency * t))
        if self.kind == "table":
            tt, vv = self.table_time, self.table_value
            if t <= tt[0]:
                return vv[0]
            if t >= tt[-1]:
                return vv[-1]
            k = np.searchsorted(tt, t, side="right").item() - 1
            w = (t - tt[k]) / (tt[k + 1] - tt[k])
            return (1.0 - w) * vv[k] + w * vv[k + 1]
        raise SceneError(f"voltage.program: unknown programme {self.kind!r}")


def run_dynamic(scene: Scene, log: Callable[[str], None] | None = None):
    """Solve a validated dynamic ANCF scene; returns (result dict, nodal fields dict)."""

    log = log or (lambda _m: None)
    plan = as_plan(scene)
    if plan.analysis != "dynamic":
        raise SceneError("run_dynamic needs scene.analysis = 'dynamic'")
    setup = build(scene, log)
    pb = setup.problem
    integ = plan.integrator
    program = VoltageProgramme.from_scene(plan)
    names = list(setup.probes)
    located = locate(setup.points, setup.cells, np.array([setup.probes[n] for n in names])) \
        if names else []

    # static stages before the voltage
    t0 = time.perf_counter()
    stages = []
    t_start = integ.t_start
    for st in setup.stages:
        if st.name == "voltage":
            if program(t_start) == 0.0:
                continue
            st = dataclasses.replace(st, voltage=(0.0, program(t_start)))
        stages.append(st)  # (with the plan's solver.max_cuts)
    setup.stages = stages
    q = setup.q0.copy()
    _apply(setup, 0.0, 0.0)
    stage_results = []
    for st in stages:
        q, res = _run_stage(setup, st, q, lambda _q: {}, log)
        stage_results.append(res)
        if res.status != STATUS_OK:
            raise RuntimeError(f"initial static stage '{st.name}' failed: {res.message}")
    lf = 1.0 if any(st.name == "load" for st in stages) else 0.0
    t_static = time.perf_counter() - t0

    # mass, damping, scheme
    t1 = time.perf_counter()
    n_mass = (plan.plate.quadrature_degree + 2 + 2) // 2
    M = rs.mass_matrix(pb, plan.material.density, n_gauss=n_mass, n_gauss_z=2)
    C = None
    if integ.damping == "rayleigh":
        _, _, K0 = rs.assemble(pb, q, 1.0)      # at the initial state and its loads
        C = rs.rayleigh_damping(M, K0, *integ.rayleigh)
    scheme = (rs.AlphaScheme.newmark() if integ.scheme == "newmark"
              else rs.AlphaScheme.generalized_alpha(integ.rho_inf))
    free = np.setdiff1d(np.arange(pb.num_dofs), setup.d_idx)
    atol = rs._default_atol(pb)
    max_it = plan.solver.max_iterations

    base = evaluate(setup, q, located) if names else np.zeros((0, 3))
    hist = {"t": [], "voltage": [], "probes": {n: [] for n in names},
            "velocity": {n: [] for n in names}, "kinetic_energy": [], "potential_energy": []}
    v = np.zeros_like(q)
    a = np.zeros_like(q)
    t_n = t_start

    def record():
        phi_t = program(t_n)
        hist["t"].append(t_n)
        hist["voltage"].append(phi_t)
        if names:
            r = evaluate(setup, q, located)
            w = _evaluate(setup.points, setup.cells, v, located)
            for i, n in enumerate(names):
                hist["probes"][n].append((r[i] - base[i]).tolist())
                hist["velocity"][n].append(w[i].tolist())
        hist["kinetic_energy"].append(float(0.5 * v @ (M @ v)))
        _apply(setup, phi_t, lf)
        hist["potential_energy"].append(energies(setup, q)["total"])

    record()
    dt, max_cuts = integ.dt, integ.max_cuts
    n_out = round((integ.t_end - t_n) / dt)
    its_total, cuts_total, steps = 0, 0, 0
    status, message = STATUS_OK, "converged"
    for _k in range(n_out):
        target = t_n + dt
        h, cuts = dt, 0
        t_sub = t_n
        failed = False
        while t_sub < target - 1e-12 * dt:
            h = min(h, target - t_sub)
            _apply(setup, 0.0, lf)
            step = rs.alpha_step(pb, M, C, scheme, q, v, a, h,
                                 program(t_sub + (1.0 - scheme.alpha_f) * h), setup.d_idx,
                                 free, atol=atol, max_iter=max_it)
            its_total += step.iterations
            why = "Newton did not converge"
            if step.converged:   # acceptance: no inverted material at q_{n+1}
                min_J = rs.min_det_F(pb, step.q)
                if min_J > 0:
                    q, v, a = step.q, step.v, step.a
                    t_sub += h
                    steps += 1
                    continue
                why = (f"the converged state has det F <= 0 at a material point "
                       f"(min det F = {min_J:.3e}: inverted material)")
            cuts += 1
            cuts_total += 1
            h /= 2
            log(f"  step at t = {t_sub:.6g} s failed ({why}); h = {h:.3g} s")
            if cuts > max_cuts:
                failed = True
                break
        if failed:
            status = "diverged"
            message = f"time step failed at t = {t_sub:.6g} s even with h = {h:.3g} s: {why}"
            t_n = t_sub
            break
        t_n = target
        record()
        log(f"t = {t_n:.5g} s  voltage = {hist['voltage'][-1]:.5g} V  "
            f"Newton its so far {its_total}")
    t_dyn = time.perf_counter() - t1

    _apply(setup, program(t_n), lf)
    final = evaluate(setup, q, located) if names else np.zeros((0, 3))
    wfin = _evaluate(setup.points, setup.cells, v, located) if names else np.zeros((0, 3))
    probes = {n: {"at": list(plan.probe[i].at), "displacement": hist["probes"][n][-1]
                  if status == STATUS_OK else (final[i] - base[i]).tolist(),
                  "velocity": wfin[i].tolist()}
              for i, n in enumerate(names)}
    area = electrode_area(setup)
    result = results_mod.record(
        solver={"name": SOLVER_NAME, "version": __version__, "variant": "ancf",
                "numpy": np.__version__,
                "quadrature": {"in_plane_points": pb.n_gauss,
                               "thickness_points": pb.n_gauss_z,
                               "mass_in_plane_points": n_mass, "mass_thickness_points": 2},
                "integrator": {"name": integ.scheme, **dataclasses.asdict(scheme)}},
        scene=scene, status=status, message=message,
        mesh=(len(setup.cells), len(setup.points), pb.num_dofs),
        probes=probes, history=hist, energies=energies(setup, q),
        electrode_area=area, electrode_fraction=area / _mesh_area(setup),
        stages=stages, stage_results=stage_results, last_converged_voltage=pb.voltage,
        timings={**setup.timings, "static": t_static, "dynamics": t_dyn,
                 "newton_iterations": its_total, "step_cuts": cuts_total,
                 "time_steps": steps})
    return result, nodal_fields(setup, q)
