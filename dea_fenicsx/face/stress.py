"""The stress suite (``dea-fenicsx stress``): the solvers swept across the hard corners of
their input space, every cell judged *correct* or a *clean stop*.

Dimensions (each a family of coarse scenes built here, a few cells each; ``full`` widens
every range):

* ``steps``: voltage step counts 1 ... 200 of the dead-loaded penalty film across its
  limit point (``tests/test_stability.py``): the stop must be an electromechanical
  instability at the homogeneous limit-point voltage :func:`film_limit_voltage`.
* ``bulk``: bulk ratios 1e1 ... 1e5 for both laws (logJ, penalty), free equibiaxial
  membrane at 0.9 of its own pull-in field: the stretch must be the homogeneous one
  (:func:`homogeneous_stretch`).
* ``mesh``: the same membrane on distorted (0 ... 0.3), graded and stretched (cell aspect
  ratio up to 1:50) meshes: a homogeneous state is represented exactly on any mesh, so the
  closed form must still hold.  A distortion of 0.3 is beyond the scene key's range
  (``geometry.distortion < 0.25``, where every cell is convex *by construction*); it is
  generated here, checked convex and passed as a mesh file.
* ``thickness``: thickness/size 1e-1 ... 1e-4 of the membrane solved on the *full* set of
  unknowns (``plate.subspace = 'full'``: bending stiffness 1e-8 of the membrane one at the
  thin end), field scaled with the thickness: the same closed-form stretch.
* ``prestretch``: the planar DEA (pinned frame, electrode on the left) prestretched 1 ... 6,
  nominal field 20 MV/m in the stretched film: converged or a clean stop.
* ``dynamics``: the dynamic planar DEA with time steps 1e-5 ... 0.1 s and rho_inf 0 ... 1,
  the voltage ramped to 5 kV over the three steps run.
* ``design``: random electrode designs, MQ-RBF level sets with random coefficients on a
  3 x 3 knot grid (the optimizer's parameterization), shifted so that about half of the
  film is electroded.

Each cell records its status, Newton iterations, step cuts (and rejected converged
steps), the smallest det F over all accepted states, the largest number of negative
pivots of the tangent over the accepted steps and at the final state, the final residual
(recomputed at the final state by a fresh solver, relative to the force scale
max(mu, bulk) H L), and the wall time.  A cell is

* ``correct``: status as expected and the closed form met to its tolerance;
* ``clean``: no closed form, a converged run or a stop with a status, and every check
  below holds;
* ``FAIL``: anything else (a check failed, a closed form missed, an exception, a
  timeout).

The checks of every accepted state (whatever the status): everything finite; det F > 0
at every material point of every accepted step and of the final state; the number of
negative pivots of every accepted step and of the final state equal to the expected one
(0: every stable state here is a minimum); the final static residual below
:data:`RESIDUAL_TOL` of the force scale.  A cell that runs longer than its timeout is
stopped at the next safe point between steps (the ``interrupt`` machinery, driven by
SIGALRM) and fails as a hang.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import signal
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import dolfinx_solver  # noqa: F401  (must precede dolfinx)

import numpy as np

from dea_fenicsx.base import interrupt
from dea_fenicsx.base import mesh as bmesh
from dea_fenicsx.base import scene as scene_mod
from dea_fenicsx.solve import dynamics, newton, problem

EPS0 = 8.8541878128e-12
RESIDUAL_TOL = 1e-8  # final |R| / (max(mu, bulk) H L) of an accepted state
EXPECTED_PIVOTS = 0  # every accepted state of the suite is a stable equilibrium (a minimum)
VERDICTS = ("correct", "clean", "FAIL")

# ---------------------------------------------------------------------------------------
# closed forms (homogeneous states), written from the two stationarity conditions of
# Psi(l, l3) = W(diag(l, l, l3)) - eps/2 e^2 l^2 / l3 (nominal field e = Phi / H)
# ---------------------------------------------------------------------------------------


def _dW(law: str, mu: float, bulk: float, lam: float, l3: float) -> tuple[float, float]:
    """(dW/dl, dW/dl3) at diag(l, l, l3): W = mu/2 (I1 - 3) - mu ln J + bulk/2 (ln J)^2
    ('logJ') or mu/2 (J^-2/3 I1 - 3) + bulk/2 (J - 1)^2 ('penalty'); dW/dl is the
    derivative along both in-plane stretches together."""
    J = lam * lam * l3
    if law == "logJ":
        lnJ = math.log(J)
        return (2 * mu * (lam - 1 / lam) + 2 * bulk * lnJ / lam,
                mu * (l3 - 1 / l3) + bulk * lnJ / l3)
    I1 = 2 * lam * lam + l3 * l3
    c = J ** (-2.0 / 3.0)
    return (mu * c * (2 * lam - 2 / 3 * I1 / lam) + 2 * bulk * (J - 1) * lam * l3,
            mu * c * (l3 - I1 / (3 * l3)) + bulk * (J - 1) * lam * lam)


def _thickness_stretch(law, mu, bulk, lam, load=0.0):
    """l3 of the homogeneous equilibrium at in-plane stretch l: with the field eliminated
    by the l3 condition (eps e^2 l^2/(2 l3^2) = -dW/dl3), the l condition reads
    dW/dl + 2 l3/l dW/dl3 = 2 load (``load``: dead edge traction / H)."""
    from scipy.optimize import brentq

    def g(s):
        a, b = _dW(law, mu, bulk, lam, math.exp(s))
        return a + 2 * math.exp(s) / lam * b - 2 * load

    lo, hi = -2.0 * math.log(lam) - 3.0, 1.0
    return math.exp(brentq(g, lo, hi, xtol=1e-15, rtol=1e-15))


def homogeneous_field(law: str, mu: float, bulk: float, eps: float, lam: float,
                      load: float = 0.0) -> float:
    """Nominal field e = Phi/H [V/m] of the homogeneous equibiaxial equilibrium at
    in-plane stretch ``lam`` (``load``: equibiaxial dead edge traction / H, Pa)."""
    l3 = _thickness_stretch(law, mu, bulk, lam, load)
    b = _dW(law, mu, bulk, lam, l3)[1]
    return math.sqrt(max(-2.0 * b * l3 * l3 / (eps * lam * lam), 0.0))


def homogeneous_peak(law, mu, bulk, eps, load=0.0, bounds=(1.0001, 4.0)) -> tuple[float, float]:
    """(stretch, field) at the limit point (the largest field) of the homogeneous path."""
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(lambda s: -homogeneous_field(law, mu, bulk, eps, s, load),
                          bounds=bounds, method="bounded", options={"xatol": 1e-12})
    return float(res.x), float(-res.fun)


def homogeneous_stretch(law, mu, bulk, eps, e) -> float:
    """In-plane stretch of the stable homogeneous branch of the free film at nominal
    field ``e`` (below the peak)."""
    from scipy.optimize import brentq

    lam_c, e_c = homogeneous_peak(law, mu, bulk, eps)
    if e >= e_c:
        raise ValueError(f"field {e:g} above the pull-in field {e_c:g}")
    return brentq(lambda s: homogeneous_field(law, mu, bulk, eps, s) - e, 1.0, lam_c,
                  xtol=1e-15, rtol=1e-15)


# ---------------------------------------------------------------------------------------
# cells
# ---------------------------------------------------------------------------------------

MU, EPS_R = 1.0e5, 4.7
EPS = EPS_R * EPS0
A_FILM, H_FILM, T_EDGE, V_FILM = 0.01, 1.0e-3, 150.0, 30000.0  # the dead-load film


PULL_IN = ("the electroded part's limit point, about 11.7 kV on 4 x 4 (the membrane, "
           "plane stress exact, 12.1 kV); see docs/stability.md")


@dataclass
class Cell:
    """One run of the suite: ``raw`` is the scene (a dict); ``expect`` what is checked
    beyond the generic tests: ``{"status": ..., "limit_voltage": V, "resolution": dV}``
    or ``{"status": "converged", "stretch": l, "tol": ...}`` or ``{}``."""

    dimension: str
    label: str
    raw: dict
    expect: dict = field(default_factory=dict)
    mesh: object = None  # a base.mesh.PlateMesh written to a file for the run, or None
    row: str = ""  # heat-map row (default: the dimension)
    col: str = ""  # heat-map column (default: the label)
    note: str = ""  # a known property of the model this cell shows (in the table)


@dataclass
class CellResult:
    """What a cell produced (one row of the table)."""

    dimension: str
    label: str
    verdict: str
    status: str
    newton_iterations: int = 0
    cuts: int = 0
    rejected: int = 0
    min_J: float | None = None
    negative_pivots: int | None = None
    expected_pivots: int = EXPECTED_PIVOTS
    residual: float | None = None  # final |R| / (max(mu, bulk) H L)
    seconds: float = 0.0
    value: str = ""  # the closed-form comparison, or the last voltage
    reason: str = ""  # why FAIL (or the stop message)
    row: str = ""
    col: str = ""
    note: str = ""


def _scene(name: str, **sections) -> dict:
    raw = {"scene": {"name": name}, "output": {"figures": [], "fields": False}}
    raw.update(sections)
    return raw


def film(steps: int, divisions: int = 2) -> dict:
    """The dead-loaded penalty film (kappa/mu = 1e4) of the reliability issue, ramped to
    30 kV past its limit point (about 12.45 kV)."""
    return _scene(
        "stress_film",
        geometry={"lower": [0.0, 0.0], "size": [A_FILM, A_FILM],
                  "divisions": [divisions, divisions]},
        plate={"variant": "ancf", "thickness": H_FILM},
        material={"law": "penalty", "shear_modulus": MU, "bulk_ratio": 1e4,
                  "relative_permittivity": EPS_R},
        electrode={"type": "full"}, voltage={"value": V_FILM, "steps": steps},
        loads={"steps": 5},
        load=[{"type": "edge", "edge": "right", "force": [T_EDGE, 0.0, 0.0]},
              {"type": "edge", "edge": "top", "force": [0.0, T_EDGE, 0.0]}],
        bc=_symmetry_bcs(), probe=[{"name": "corner", "at": [A_FILM, A_FILM]}])


def film_limit_voltage() -> float:
    """Limit-point voltage of the homogeneous dead-loaded film [V]."""
    return homogeneous_peak("penalty", MU, 1e4 * MU, EPS, T_EDGE / H_FILM,
                            bounds=(1.7, 3.5))[1] * H_FILM


def _symmetry_bcs():
    return [{"where": "left", "type": "symmetry"}, {"where": "bottom", "type": "symmetry"},
            {"where": "point", "at": [0.0, 0.0], "type": "fixed", "components": ["r.z"]}]


def membrane(law: str = "penalty", bulk_ratio: float = 1e3, h: float = 1e-3,
             fraction: float = 0.9, geometry: dict | None = None,
             subspace: str = "auto", steps: int = 6) -> tuple[dict, dict]:
    """The free equibiaxial membrane (quarter, symmetry conditions, full electrode) at
    ``fraction`` of its own pull-in field; returns (scene, expectation)."""
    _, e_c = homogeneous_peak(law, MU, bulk_ratio * MU, EPS)
    e = fraction * e_c
    geo = {"lower": [0.0, 0.0], "size": [A_FILM, A_FILM], "divisions": [2, 2]}
    geo.update(geometry or {})
    raw = _scene("stress_membrane", geometry=geo,
                 plate={"variant": "ancf", "thickness": h, "subspace": subspace},
                 material={"law": law, "shear_modulus": MU, "bulk_ratio": bulk_ratio,
                           "relative_permittivity": EPS_R},
                 electrode={"type": "full"}, voltage={"value": e * h, "steps": steps},
                 bc=_symmetry_bcs(), probe=[{"name": "corner", "at": [A_FILM, A_FILM]}])
    if fraction >= 1.0:  # across pull-in: the stop at the limit point
        return raw, {"status": "electromechanical_instability", "limit_voltage": e_c * h,
                     "resolution": e * h / steps / 2.0**14 + 1e-4 * e_c * h}
    lam = homogeneous_stretch(law, MU, bulk_ratio * MU, EPS, e)
    return raw, {"status": "converged", "stretch": lam, "tol": 1e-8}


def planar_dea(stretch: float = 2.0, divisions: int = 4, electrode: dict | None = None,
               field_mv: float = 20.0) -> dict:
    """The planar DEA of ``demos/scenes/planar_dea.toml`` on a coarse mesh, prestretched
    ``stretch`` x ``stretch`` (stage), at a nominal field ``field_mv`` MV/m in the stretched
    film."""
    h = 1.0e-3
    volts = field_mv * 1e6 * h / stretch**2
    el = electrode or {"type": "shapes", "heaviside_width": 0.04 / divisions,
                       "shape": [{"type": "rectangle", "lower": [-0.018, -0.016],
                                  "upper": [-0.002, 0.016]}]}
    return _scene(
        "stress_planar_dea",
        geometry={"lower": [-0.02, -0.02], "size": [0.04, 0.04],
                  "divisions": [divisions, divisions]},
        plate={"variant": "ancf", "thickness": h},
        material={"law": "logJ", "shear_modulus": 45.0e3, "bulk_ratio": 1000.0,
                  "relative_permittivity": 4.7, "density": 960.0},
        prestretch={"stretch": stretch, "mode": "stage", "steps": 1} if stretch != 1.0 else {},
        electrode=el, voltage={"value": volts, "steps": 10},
        bc=[{"where": "boundary", "type": "pinned"}],
        probe=[{"name": "O", "at": [0.0, 0.0]}, {"name": "A", "at": [0.0, 0.008]}])


def dynamic_dea(dt: float, rho_inf: float, steps: int = 3) -> dict:
    """The dynamic planar DEA (4 x 4), the voltage ramped to 5 kV over ``steps`` steps of
    ``dt``."""
    raw = planar_dea(2.0)
    raw["scene"]["analysis"] = "dynamic"
    raw["voltage"] = {"value": 5000.0, "program": "ramp", "ramp_time": steps * dt}
    raw["dynamics"] = {"t_end": steps * dt, "dt": dt, "rho_inf": rho_inf}
    return raw


def random_design(seed: int, knots: int = 3) -> dict:
    """An MQ-RBF level set phi = sum_i a_i sqrt(|x - x_i|^2 + c^2) - m on a ``knots`` x
    ``knots`` grid of the frame, a_i ~ N(0, 1) (seeded), m the median of the sum over the
    film (about half of it electroded), as an electrode expression."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-0.02, 0.02, knots)
    c = xs[1] - xs[0]
    a = rng.normal(size=(knots, knots))
    gx, gy = np.meshgrid(np.linspace(-0.02, 0.02, 41), np.linspace(-0.02, 0.02, 41))

    def phi(x, y):
        return sum(a[j, i] * np.sqrt((x - xs[i]) ** 2 + (y - xs[j]) ** 2 + c * c)
                   for i in range(knots) for j in range(knots))

    m = float(np.median(phi(gx, gy)))
    terms = [f"({a[j, i]:.6g})*sqrt((x-({xs[i]:.6g}))**2+(y-({xs[j]:.6g}))**2+{c * c:.6g})"
             for i in range(knots) for j in range(knots)]
    expr = " + ".join(terms) + f" - ({m:.9g})"
    return planar_dea(2.0, electrode={"type": "expression", "expression": expr,
                                      "heaviside_width": 0.01})


def distorted_mesh(distortion: float, divisions: int = 4, seed: int = 0):
    """A structured mesh of the membrane's square with interior nodes moved by up to
    ``distortion`` of the spacing (any value below 0.5: convexity is checked by
    ``base.mesh.rectangle``)."""
    return bmesh.rectangle(0.0, 0.0, A_FILM, A_FILM, divisions, divisions,
                           distortion=distortion, seed=seed)


def cells(full: bool = False) -> list[Cell]:
    """The cells of the coarse suite (``full``: the wide one)."""
    out: list[Cell] = []
    v_c = film_limit_voltage()
    # --- voltage step counts across pull-in
    for n in ((1, 2, 3, 5, 7, 10, 20, 50, 100, 200) if full else (1, 3, 10, 50, 200)):
        out.append(Cell("steps", f"{n}", film(n), {
            "status": "electromechanical_instability", "limit_voltage": v_c,
            "resolution": V_FILM / n / 2.0**14 + 2e-5 * v_c}, row="steps", col=f"{n}"))
    if full:  # the planar DEA across its instability (no closed form: clean stops)
        for n in (1, 10, 100):
            raw = planar_dea(2.0, field_mv=150.0)
            raw["voltage"]["steps"] = n
            out.append(Cell("steps", f"planar DEA {n}", raw, row="steps DEA", col=f"{n}",
                            note=PULL_IN))
    # --- bulk ratio, both laws
    ratios = (1e1, 1e2, 1e3, 1e4, 1e5) if full else (1e1, 1e3, 1e5)
    for law in ("logJ", "penalty"):
        for k in ratios:
            raw, exp = membrane(law, k)
            out.append(Cell("bulk", f"{law} {k:.0e}", raw, exp, row=f"bulk {law}",
                            col=f"{k:.0e}"))
    # the planar DEA (pinned, prestretched, partial electrode): no closed form
    for law in ("logJ", "penalty"):
        for k in ((1e1, 1e3, 1e4, 1e5) if full else (1e1, 1e5)):
            raw = planar_dea(2.0)
            raw["material"].update(law=law, bulk_ratio=k)
            out.append(Cell("bulk", f"planar DEA {law} {k:.0e}", raw,
                            row=f"bulk DEA {law}", col=f"{k:.0e}"))
    # --- mesh distortion, grading, aspect ratio (homogeneous: exact on any mesh)
    for d in ((0.0, 0.1, 0.2, 0.24, 0.3, 0.4) if full else (0.0, 0.2, 0.3)):
        raw, exp = membrane(geometry={"divisions": [4, 4]})
        if d < 0.25:
            raw["geometry"].update({"distortion": d, "seed": 1})
            out.append(Cell("mesh", f"distortion {d:g}", raw, exp, row="mesh distortion",
                            col=f"{d:g}"))
        else:
            out.append(Cell("mesh", f"distortion {d:g}", raw, exp,
                            mesh=distorted_mesh(d, 4, seed=1), row="mesh distortion",
                            col=f"{d:g}"))
    for g in ((0.5, 2.0, 3.0) if full else (2.0,)):
        raw, exp = membrane(geometry={"divisions": [4, 4], "grading": [g, g]})
        out.append(Cell("mesh", f"grading {g:g}", raw, exp, row="mesh grading", col=f"{g:g}"))
    for ar in ((5, 10, 20, 50) if full else (10, 50)):
        raw, exp = membrane(geometry={"divisions": [1, ar]})
        out.append(Cell("mesh", f"aspect 1:{ar}", raw, exp, row="mesh aspect", col=f"1:{ar}"))
    # --- thickness / size, on the full set of unknowns (bending included)
    for r in ((1e-1, 1e-2, 1e-3, 1e-4) if full else (1e-1, 1e-2, 1e-4)):
        raw, exp = membrane(h=r * A_FILM, subspace="full")
        out.append(Cell("thickness", f"H/L {r:.0e}", raw, exp, row="thickness H/L",
                        col=f"{r:.0e}"))
    if full:  # across pull-in at the thin end and on the 1:50 cells, in one step
        raw, exp = membrane(h=1e-4 * A_FILM, subspace="full", fraction=1.05, steps=50)
        out.append(Cell("thickness", "H/L 1e-04 above pull-in", raw, exp,
                        row="thickness H/L", col="1e-04 >pull-in"))
        raw, exp = membrane(geometry={"divisions": [1, 50]}, fraction=1.05, steps=1)
        out.append(Cell("mesh", "aspect 1:50 above pull-in", raw, exp, row="mesh aspect",
                        col="1:50 >pull-in"))
    # --- prestretch of the planar DEA
    for lp in ((1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0) if full else (1.0, 2.0, 4.0, 6.0)):
        out.append(Cell("prestretch", f"{lp:g}", planar_dea(lp), row="prestretch",
                        col=f"{lp:g}"))
    # --- time steps and rho_inf of the dynamic planar DEA
    dts = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1) if full else (1e-5, 1e-3, 1e-1)
    rhos = (0.0, 0.25, 0.5, 0.75, 1.0) if full else (0.0, 0.5, 1.0)
    for dt in dts:
        for rho in rhos:
            out.append(Cell("dynamics", f"dt {dt:.0e} rho {rho:g}", dynamic_dea(dt, rho),
                            row=f"dyn rho {rho:g}", col=f"dt {dt:.0e}"))
    # --- random electrode designs
    for seed in range(10 if full else 3):
        out.append(Cell("design", f"seed {seed}", random_design(seed), row="random design",
                        col=f"seed {seed}"))
    return out


# ---------------------------------------------------------------------------------------
# running a cell
# ---------------------------------------------------------------------------------------


class _Timeout(Exception):
    pass


def _finite(x) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))


def _force_scale(setup) -> float:
    plan = setup.plan
    box = setup.plate_mesh.bounding_box()
    return max(plan.mu, plan.bulk) * plan.thickness * max(box[2] - box[0], box[3] - box[1])


def _final_checks(setup) -> tuple[float, int, float]:
    """(min det F, negative pivots, |R| / force scale) of the model's current state, with
    a fresh static solver (its own factorization at this state)."""
    solver = problem.static_solver(setup, newton.NewtonOptions(
        rtol=setup.newton_options.rtol, atol=setup.newton_options.atol))
    try:
        min_j = setup.model.min_jacobian()
        res = solver.residual_norm() / _force_scale(setup)
        neg = solver.converged_inertia() if min_j > 0 else -1
    finally:
        solver.snes.destroy()
    return float(min_j), int(neg), float(res)


def _static(cell: Cell, setup, result: CellResult) -> list[str]:
    out = problem.solve(setup)
    result.status = out.status
    result.reason = "" if out.status == "converged" else out.message
    stages = out.stage_results
    result.newton_iterations = sum(r.newton_iterations for r in stages)
    result.cuts = sum(r.cuts for r in stages)
    result.rejected = sum(r.rejected for r in stages)
    steps = [s for r in stages for s in r.steps]
    problems = []
    min_js = [s.min_J for s in steps]
    pivots = [s.negative_eigenvalues for s in steps] + [r.negative_eigenvalues for r in stages]
    min_j, neg, res = _final_checks(setup)
    result.min_J = float(min(min_js + [min_j]))
    result.negative_pivots = int(max(pivots + [neg]))
    result.residual = res
    if set(pivots + [neg]) != {cell_expected_pivots(cell)}:
        problems.append(f"negative pivots {sorted(set(pivots + [neg]))}, expected "
                        f"{cell_expected_pivots(cell)}")
    if not result.min_J > 0:
        problems.append(f"min det F = {result.min_J:.3e}")
    if not (math.isfinite(res) and res <= RESIDUAL_TOL):
        problems.append(f"final residual {res:.3e} of the force scale")
    vals = [p for r in out.probes.values() for p in r["displacement"]]
    if not (_finite(vals) and _finite(list(out.energies.values()))):
        problems.append("non-finite probe or energy")
    # the closed forms
    exp = cell.expect
    last_v = stages[-1].last_voltage if stages else float("nan")
    result.value = f"V = {last_v:.6g}"
    if "stretch" in exp and out.status == exp.get("status", "converged"):
        u = out.probes["corner"]["displacement"]
        lam = 1.0 + u[0] / A_FILM
        err = abs(lam - exp["stretch"])
        result.value = f"stretch {lam:.10f} (closed form {exp['stretch']:.10f}, err {err:.1e})"
        if not (err <= exp["tol"] and abs(u[0] - u[1]) <= exp["tol"] * A_FILM):
            problems.append(f"stretch {lam:.12g} vs closed form {exp['stretch']:.12g}")
    if "limit_voltage" in exp and out.status == exp["status"]:
        vc, dv = exp["limit_voltage"], exp["resolution"]
        result.value = f"V = {last_v:.6f} (limit point {vc:.6f}, {last_v - vc:+.3g})"
        if not vc - dv <= last_v <= vc * (1 + 1e-9):
            problems.append(f"stopped at {last_v:.6f} V, the limit point is {vc:.6f} V")
    if exp.get("status") and out.status != exp["status"]:
        problems.append(f"status {out.status}, expected {exp['status']}")
    return problems


def cell_expected_pivots(_cell: Cell) -> int:
    """Negative pivots of every accepted state of a cell (0: minima)."""
    return EXPECTED_PIVOTS


def _dynamic(cell: Cell, setup, result: CellResult) -> list[str]:
    problems = []
    solver = None
    try:
        with _step_residuals():
            solver, traj, _ = problem.analyse_dynamics(setup, keep_states=False)
        result.status = "converged"
    except dynamics.DynamicsStopped as err:
        traj, result.status, result.reason = err.trajectory, err.status, str(err)
    except RuntimeError as err:  # an initial static stage failed: a clean stop
        result.status, result.reason = "stopped", str(err)
        traj = None
    if traj is not None:
        result.newton_iterations = traj.newton_iterations
        result.cuts, result.rejected = traj.cuts, traj.rejected
        result.min_J = float(min(traj.min_J)) if traj.min_J else None
        if traj.min_J and not min(traj.min_J) > 0:
            problems.append(f"min det F = {min(traj.min_J):.3e}")
        vals = [c for v in traj.probes.values() for p in v for c in p] + traj.kinetic \
            + traj.potential
        if not _finite(vals):
            problems.append("non-finite probe or energy in the trajectory")
        if traj.t:
            result.value = f"t = {traj.t[-1]:.3g} s, V = {traj.voltage[-1]:.5g}"
            if traj.probes.get("O"):
                result.value += f", u_O = {traj.probes['O'][-1][0]:.3e} m"
    if solver is not None:  # the residual of the last step's dynamic equation
        res = getattr(solver, "last_residual", None)
        if res is not None:
            result.residual = res / _force_scale(setup)
            if not (math.isfinite(result.residual) and result.residual <= RESIDUAL_TOL):
                problems.append(f"final residual {result.residual:.3e} of the force scale")
        solver.snes.destroy()
    return problems


@contextlib.contextmanager
def _step_residuals():
    """Inside: every accepted generalized-alpha step records on its solver
    (``last_residual``) the norm of its own residual at the converged state, recomputed
    from the step's start state (the solver itself only knows the Newton tolerance it met).
    The step's start and end states are restored around the evaluation."""
    cls = dynamics.GeneralizedAlphaSolver
    original = cls.step

    def step(self, h):
        before = self.snapshot()
        ok, its = original(self, h)
        if ok:
            after, x_new = self.snapshot(), self.x.copy()
            self.restore(before)  # q_n, v_n, a_n of the step's start (h, voltage: as set)
            x_new.copy(self.x)
            self._sync(self.x)
            self._residual(None, self.x, self.R)
            self.last_residual = float(self.R.norm())
            self.restore(after)
            x_new.copy(self.x)
            x_new.destroy()
        else:
            for vec in before[:4]:
                vec.destroy()
        return ok, its

    cls.step = step
    try:
        yield
    finally:
        cls.step = original


def run_cell(cell: Cell, timeout: float = 120.0) -> CellResult:
    """Run one cell in this process and judge it (see the module docstring).  The run is
    stopped at the next safe point after ``timeout`` seconds (a FAIL)."""
    result = CellResult(cell.dimension, cell.label, "FAIL", "error",
                        row=cell.row or cell.dimension, col=cell.col or cell.label,
                        note=cell.note)
    t0 = time.perf_counter()
    fired = {"alarm": False}

    def alarm(_signum, _frame):
        fired["alarm"] = True
        os.kill(os.getpid(), signal.SIGTERM)  # to interrupt's handler: a safe-point stop

    restore = interrupt.install()
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with tempfile.TemporaryDirectory(prefix="dea-stress-") as tmp:
            raw = cell.raw
            if cell.mesh is not None:
                path = bmesh.write_mesh(cell.mesh, Path(tmp) / "mesh.msh")
                geo = {k: v for k, v in raw["geometry"].items()
                       if k not in ("lower", "size", "divisions", "distortion", "seed",
                                    "grading", "mesh")}
                raw = {**raw, "geometry": {**geo, "type": "mesh_file", "file": str(path)}}
            try:
                sc = scene_mod.validate(raw)
                setup = problem.build(sc)
                interrupt.reassert()  # in case PETSc initialized here (its SIGTERM handler)
            except scene_mod.SceneError as err:
                result.status, result.reason = "refused", str(err)
                result.verdict = "FAIL"
                return result
            if setup.plan.analysis == "dynamic":
                problems = _dynamic(cell, setup, result)
            else:
                problems = _static(cell, setup, result)
        if result.status == "converged":
            result.note = ""  # the note names a stop
        if problems:
            result.verdict, result.reason = "FAIL", "; ".join(problems)
        elif cell.expect:
            result.verdict = "correct"
        else:
            result.verdict = "clean"
    except interrupt.Interrupted:
        if not fired["alarm"]:
            raise
        result.status, result.verdict = "timeout", "FAIL"
        result.reason = f"no result within {timeout:g} s (stopped at a safe point)"
    except Exception as err:  # noqa: BLE001  (a crash is a FAIL of the cell, recorded)
        result.status, result.verdict = "error", "FAIL"
        result.reason = f"{type(err).__name__}: {err}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
        restore()
        result.seconds = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------------------------------
# the suite, its table and its heat map
# ---------------------------------------------------------------------------------------

COLUMNS = ("dimension", "label", "verdict", "status", "newton_iterations", "cuts",
           "rejected", "min_J", "negative_pivots", "expected_pivots", "residual", "seconds",
           "value", "reason", "note")


def run(cell_list: list[Cell], timeout: float = 120.0, log=print,
        results: list | None = None) -> list[CellResult]:
    """Run the cells one after the other; ``log`` gets one line per cell.  The results
    are appended to ``results`` (a new list by default) as they come, so that a caller
    interrupted half-way keeps the cells done."""
    results = [] if results is None else results
    for i, cell in enumerate(cell_list):
        r = run_cell(cell, timeout)
        results.append(r)
        if log:
            log(f"[{i + 1}/{len(cell_list)}] {r.dimension:10s} {r.label:22s} {r.verdict:7s} "
                f"{r.status:30s} its {r.newton_iterations:4d} cuts {r.cuts:3d} "
                f"{r.seconds:6.1f} s  {r.reason[:100] if r.verdict == 'FAIL' else r.value}")
        # a signal that came after the cell's last safe point would be lost at the next
        # cell's interrupt.install() (which clears the flag): act on it here, between cells
        signum = interrupt.pending()
        if signum:
            raise interrupt.Interrupted(signum)
    return results


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) >= 1e-2 or v == 0 else f"{v:.2e}"
    return str(v)


def write_table(results: list[CellResult], out: Path) -> tuple[Path, Path]:
    """``stress.csv`` (every column) and ``stress.md`` (a Markdown table) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out / "stress.csv", out / "stress.md"
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in results:
            d = asdict(r)
            w.writerow(["" if d[c] is None else d[c] for c in COLUMNS])
    head = ("| dimension | cell | verdict | status | Newton its | cuts (rejected) | min det F "
            "| neg. pivots | residual | time [s] | value |")
    lines = [head, "|" + "---|" * 11]
    for r in results:
        status = r.status.replace("electromechanical_instability", "EMI")
        lines.append(f"| {r.dimension} | {r.label} | {r.verdict} | {status} | "
                     f"{r.newton_iterations} | {r.cuts} ({r.rejected}) | {_fmt(r.min_J)} | "
                     f"{_fmt(r.negative_pivots)} | {_fmt(r.residual)} | {r.seconds:.1f} | "
                     f"{(r.reason if r.verdict == 'FAIL' else r.value).replace('|', '/')}"
                     f"{' (note: ' + r.note + ')' if r.note else ''} |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


def heatmap(results: list[CellResult], path: Path) -> Path:
    """The heat map of the cells (rows: the swept families, columns: their values), two
    panels: the verdict (green correct, blue clean stop / no closed form, red FAIL; text:
    the value and the status) and the Newton iterations of the cell (log colour scale;
    text: iterations and cuts).  Matplotlib, Agg backend (headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, LogNorm

    rows = list(dict.fromkeys(r.row for r in results))
    width = max(sum(1 for r in results if r.row == row) for row in rows)
    verdict = np.full((len(rows), width), np.nan)
    its = np.full((len(rows), width), np.nan)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(3.0 + 2.4 * width, 0.9 + 0.42 * len(rows)))
    short = {"converged": "conv", "electromechanical_instability": "EMI",
             "diverged": "div", "timeout": "timeout", "error": "error", "refused": "refused"}
    for i, row in enumerate(rows):
        for j, r in enumerate([r for r in results if r.row == row]):
            verdict[i, j] = VERDICTS.index(r.verdict)
            its[i, j] = max(r.newton_iterations, 1)
            ax.text(j, i, f"{r.col}: {short.get(r.status, r.status)}", ha="center",
                    va="center", fontsize=6.5)
            bx.text(j, i, f"{r.col}: {r.newton_iterations} / {r.cuts}", ha="center",
                    va="center", fontsize=6.5, color="white" if its[i, j] < 60 else "black")
    cmap = ListedColormap(["#7fc97f", "#9ecae1", "#f4a582"]).with_extremes(bad="white")
    ax.imshow(np.ma.masked_invalid(verdict), cmap=cmap, vmin=-0.5, vmax=2.5, aspect="auto")
    im = bx.imshow(np.ma.masked_invalid(its), cmap="viridis", aspect="auto",
                   norm=LogNorm(vmin=max(np.nanmin(its), 1), vmax=max(np.nanmax(its), 10)))
    fig.colorbar(im, ax=bx, label="Newton iterations (text: iterations / cuts)")
    for a in (ax, bx):
        a.set_yticks(range(len(rows)), rows, fontsize=8)
        a.set_xticks([])
    bx.set_yticklabels([])
    n = {v: sum(r.verdict == v for r in results) for v in VERDICTS}
    ax.set_title(f"{n['correct']} correct (green), {n['clean']} clean (blue: no closed "
                 f"form), {n['FAIL']} FAIL (red)", fontsize=9)
    bx.set_title("Newton iterations per cell", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def select(cell_list: list[Cell], dimensions) -> list[Cell]:
    """The cells of the named dimensions (all if ``dimensions`` is empty)."""
    if not dimensions:
        return cell_list
    unknown = set(dimensions) - {c.dimension for c in cell_list}
    if unknown:
        raise ValueError(f"unknown dimension(s) {sorted(unknown)}; known: "
                         f"{sorted({c.dimension for c in cell_list})}")
    return [c for c in cell_list if c.dimension in dimensions]


def main(args) -> int:
    """``dea-fenicsx stress``: run the suite, write the table and the heat map into
    ``args.out``; exit 0 if no cell FAILs, else 3 (2 for an unknown dimension)."""
    import sys

    try:
        chosen = select(cells(args.full), args.only or [])
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.timeout <= 0:
        print(f"error: --timeout must be positive, got {args.timeout:g}", file=sys.stderr)
        return 2
    out = Path(args.out)
    t0 = time.perf_counter()
    results: list[CellResult] = []
    stopped = None
    try:
        run(chosen, args.timeout, log=None if args.quiet else print, results=results)
    except (interrupt.Interrupted, KeyboardInterrupt) as stop:  # SIGINT/SIGTERM: the
        stopped = stop if isinstance(stop, interrupt.Interrupted) else interrupt.Interrupted(2)
    if not results:
        print(f"stress: interrupted by {stopped.name} before the first cell; nothing written",
              file=sys.stderr)
        return stopped.exit_code
    csv_path, md_path = write_table(results, out)  # the cells done (all, unless stopped)
    fig = heatmap(results, out / "stress.png")
    fails = [r for r in results if r.verdict == "FAIL"]
    print(f"stress: {len(results)} cells in {time.perf_counter() - t0:.0f} s, "
          f"{sum(r.verdict == 'correct' for r in results)} correct, "
          f"{sum(r.verdict == 'clean' for r in results)} clean, {len(fails)} FAIL -> "
          f"{csv_path}, {md_path}, {fig}")
    if stopped is not None:
        print(f"stress: interrupted by {stopped.name} after {len(results)} of {len(chosen)} "
              "cells (the table holds those)", file=sys.stderr)
        return stopped.exit_code
    return 3 if fails else 0
