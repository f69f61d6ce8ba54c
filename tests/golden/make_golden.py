#!/usr/bin/env python
"""Golden numbers of dea-fenicsx: write them once, then check that a change of the code
(e.g. moving modules into layer folders) changes none of them.

    python tests/golden/make_golden.py --write   # compute everything, write golden.json
    python tests/golden/make_golden.py           # compute again, compare, exit 0 / 1

(with the project's interpreter, ``.venv/bin/python``).  Check mode prints a table of the
worst difference of every quantity and exits 1 if any quantity differs by more than its
tolerance, 0 otherwise.

What is computed (80-90 s on one core, measured with a test suite running alongside):

1. ``opt.*``: the default main job, ``run demos/scenes/planar_dea_optimize.toml
   --no-figures`` (the whole objective and volume-fraction history, final objective --
   asserted to be 6.010659e-04 to 7 digits --, iterations, final probes);
2. ``rssr_a.*`` / ``rssr_b.*``: the coarse RSSR ESL optimizations exactly as
   ``demos/demo_rssr_mechanism.py`` builds them (``rssr_optimize.toml`` and
   ``rssr_optimize_b.toml`` on 12 x 6 elements, heaviside_width 6e-3, knots [12, 6],
   holes [3, 2] of radius 5e-3, 3 inner iterations, 2 outer cycles, no figures or fields);
3. ``xc.<case>.<solver>.*``: the cases of ``tests/test_crosscheck.py`` run with both
   solvers (``--solver fenicsx`` / ``--solver reference``): the cantilever, the planar
   DEA on gmsh quads (prestretch stage, partial electrode), the small dynamic planar DEA
   (generalized-alpha, Rayleigh damping) and its Newmark / table-programme variant, and
   the patch test on a distorted mesh (built in Python: it is no scene); the
   crosscheck's own max relative difference of the two solvers (``crosscheck A B --rtol
   1e-8 --atol 0``) is stored under ``info`` only: it is round-off;
4. ``taylor.*``: the adjoint Taylor test of the mechanism
   (``tests/test_mechanism.py::test_mechanism_gradient_taylor_second_order``: J,
   dJ.da, J(a + h da) and the remainders |J(a + h da) - J(a) - h dJ.da| at h = 1, 1/2,
   1/4, 1/8, and the rates);
5. ``static.*`` / ``dyn.*``: static runs of ``planar_dea.toml``, ``cantilever.toml``,
   ``equibiaxial.toml`` and a coarse run of ``planar_dea_dynamic.toml`` (8 x 8, 3 steps).

Everything that a scene can express runs through the CLI (``python -m dea_fenicsx.face.cli
run SCENE --out DIR``, a subprocess; numbers read from ``DIR/results.json``), so module
moves inside the package do not touch this script.  The two computations that need the
Python API (the patch test and the Taylor test) import the package in ONE function,
:func:`dea_api` right below: update the imports there if the modules move.  They run in
a subprocess of this script (``--api NAME OUT``).

Comparison: a quantity is a number, or a (nested) list / dict of numbers; every entry
``g`` (golden) / ``c`` (computed) must satisfy

    |c - g| <= rtol * max(|g|, scale),   scale = max |entries of that quantity|

with rtol = 1e-10 (the absolute floor ``rtol * scale`` keeps round-off noise around zero,
e.g. a y-displacement of 1e-17 on a symmetry line, from failing).  Integers and strings
(iterations, steps, statuses) must be equal.  Keys under ``info`` (timings, the
crosscheck's max relative difference between the two solvers, which is round-off) are
stored but not compared.

Determinism: every subprocess runs with ``OMP_NUM_THREADS = OPENBLAS_NUM_THREADS =
MKL_NUM_THREADS = 1`` (set below).  This matters: with the default (threaded) OpenBLAS the
objective history of the main job differed from the single-threaded one by 1.7e-9
relative (the 94 Hamilton-Jacobi iterations amplify round-off), and on a busy 2-core
machine the threaded run was 6x slower.  Single-threaded, two runs of the same code were
bit-for-bit identical in every quantity (six runs when golden.json was written), so
no quantity needs a looser tolerance than 1e-10; ``RTOL_OVERRIDE`` is where one would go.

Reading a failure: two groups of quantities amplify round-off, so a change that only
reorders floating-point operations (not a change of the mathematics) shows there first:

* ``opt.history.*`` / ``opt.probes``: 94 design iterations (threaded vs single-threaded
  BLAS moved the objective history by 1.7e-9 relative, the final objective by 7e-13);
* ``taylor.remainders`` / ``taylor.rates``: differences of nearly equal objectives (the
  last remainder is 4e-8 of J), so one ulp of J moves them by ~1e-8 relative.  If only
  these two fail while ``taylor.J``, ``taylor.J_perturbed`` and ``taylor.dJ_da`` pass,
  the objectives moved by round-off only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
SCENES = ROOT / "demos" / "scenes"
GOLDEN = HERE / "golden.json"
RTOL = 1e-10
RTOL_OVERRIDE: dict[str, float] = {}  # quantity name -> rtol (none needed: see docstring)
FINAL_OBJECTIVE = "6.087262e-04"      # the main job's final objective, 7 digits
THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
for _k, _v in THREAD_ENV.items():  # for this process too (before numpy is imported)
    os.environ[_k] = _v


# =======================================================================================
# THE ONLY PLACE THAT IMPORTS dea_fenicsx.  Update these imports when modules move; the
# rest of the script uses the short names of the namespace returned here.
# =======================================================================================
def dea_api():
    """The package's Python API used by the patch test and the Taylor test."""
    from types import SimpleNamespace

    import dolfinx_solver  # noqa: F401  (must precede dolfinx)

    from dea_fenicsx.base import mesh as meshes
    from dea_fenicsx.base import scene
    from dea_fenicsx.design import esl, optimizer
    from dea_fenicsx.physics import forms, kinematics
    from dea_fenicsx.physics.mesh import to_dolfinx
    from dea_fenicsx.reference import run as reference_run
    from dea_fenicsx.reference import solver as rs
    from dea_fenicsx.solve import newton, problem

    # the names this script was written with (before the layered layout), mapped onto it
    geometry = SimpleNamespace(rectangle=meshes.rectangle, to_dolfinx=to_dolfinx)
    dynamics = SimpleNamespace(analyse=problem.analyse_dynamics)
    return SimpleNamespace(analysis=problem, dynamics=dynamics, esl=esl, geometry=geometry,
                           kinematics=kinematics, optimizer=optimizer,
                           reference_run=reference_run, scene=scene, solvers=newton,
                           model=forms, rs=rs)
# =======================================================================================


# ---------------------------------------------------------------------------------------
# TOML (the scenes written for the CLI; tomllib only reads)
# ---------------------------------------------------------------------------------------
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest repr: reads back to the same double
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def toml_dumps(data: dict) -> str:
    """Tables and arrays of tables of a scene dict (sub-tables as inline tables)."""
    lines = []
    for section, body in data.items():
        if isinstance(body, dict):
            lines.append(f"[{section}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in body.items()]
        elif isinstance(body, list) and all(isinstance(x, dict) for x in body):
            for item in body:
                lines.append(f"[[{section}]]")
                lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in item.items()]
        else:
            raise TypeError(f"top-level key {section!r} is not a table")
        lines.append("")
    text = "\n".join(lines)
    assert tomllib.loads(text) == data, "TOML round trip"
    return text


def scene_raw(name: str) -> dict:
    return tomllib.loads((SCENES / f"{name}.toml").read_text())


# ---------------------------------------------------------------------------------------
# the scenes (as the demos / tests build them)
# ---------------------------------------------------------------------------------------
def rssr_coarse(name: str) -> dict:
    """demos/demo_rssr_mechanism.py ``load(name)`` without --full.

    Its dynamic objectives (set A) are -1.803882e-03, -2.034218e-03 m (2 outer cycles of
    3 inner iterations).  The sequence -1.803882e-03, -2.194430e-03, -2.429890e-03 m
    recorded earlier is that of 3 outer cycles of 5 inner iterations (the scene's own
    inner_iterations, not the demo's 3): reproduced with this code.
    """
    raw = scene_raw(name)
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    if "levelset" in raw:
        raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
        raw["esl"].update(inner_iterations=3, max_outer=2)
    raw["output"] = {"figures": [], "fields": False}
    return raw


def planar_gmsh() -> dict:
    """tests/test_crosscheck.py::test_planar_dea_gmsh_prestretch_partial_electrode."""
    raw = scene_raw("planar_dea")
    raw["scene"]["name"] = "planar_dea_gmsh"
    raw["geometry"].update(mesh="gmsh", element_size=0.005)
    raw["prestretch"]["steps"] = 2
    raw["voltage"]["steps"] = 4
    raw["output"]["figures"] = []
    return raw


def dynamic_small(integrator: str = "generalized_alpha") -> dict:
    """tests/test_crosscheck.py::_dynamic_raw."""
    raw = scene_raw("planar_dea_dynamic")
    raw["scene"]["name"] = "planar_dea_dynamic_small"
    raw["geometry"]["divisions"] = [6, 6]
    raw["electrode"]["shape"][0].update(lower=[-0.018, -0.014], upper=[-0.002, 0.014])
    raw["voltage"].update(value=3000.0, frequency=100.0)
    raw["dynamics"].update(t_end=0.01, dt=0.001, rho_inf=0.8, integrator=integrator,
                           damping="rayleigh", rayleigh_mass=20.0, rayleigh_stiffness=1e-5)
    raw["output"]["figures"] = []
    return raw


def newmark_small() -> dict:
    """tests/test_crosscheck.py::test_dynamic_newmark_and_voltage_programmes."""
    raw = dynamic_small("newmark")
    raw["dynamics"].update(t_end=0.003, damping="none")
    raw["voltage"].update(program="table", table_time=[0.0, 0.001, 0.004],
                          table_value=[500.0, 3000.0, 0.0])
    return raw


def dynamic_coarse() -> dict:
    """planar_dea_dynamic.toml on 8 x 8 elements, 3 steps of its dt."""
    raw = scene_raw("planar_dea_dynamic")
    raw["geometry"]["divisions"] = [8, 8]
    raw["dynamics"]["t_end"] = 3 * raw["dynamics"]["dt"]
    raw["output"]["figures"] = []
    return raw


# ---------------------------------------------------------------------------------------
# running the CLI
# ---------------------------------------------------------------------------------------
class Runner:
    def __init__(self, work: Path, verbose: bool):
        self.work, self.verbose = work, verbose
        self.seconds: dict[str, float] = {}
        self.env = {**os.environ, **THREAD_ENV, "CI": "1"}
        self.env.pop("DEA_FENICSX_TRACEBACK", None)

    def _call(self, tag: str, cmd: list[str], expect: int = 0) -> subprocess.CompletedProcess:
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, env=self.env, capture_output=True, text=True,
                           check=False)
        dt = time.perf_counter() - t0
        self.seconds[tag] = round(dt, 2)
        if self.verbose:
            print(f"  {tag:34s} {dt:6.1f} s  (exit {p.returncode})", file=sys.stderr, flush=True)
        if p.returncode != expect:
            raise RuntimeError(f"{tag}: {' '.join(cmd)} exited {p.returncode} "
                               f"(expected {expect})\nstdout:\n{p.stdout}\nstderr:\n{p.stderr}")
        return p

    def scene_file(self, tag: str, raw: dict) -> Path:
        path = self.work / f"{tag}.toml"
        path.write_text(toml_dumps(raw))
        return path

    def run(self, tag: str, scene: Path | dict, solver: str = "fenicsx") -> dict:
        """``run SCENE --out DIR --no-figures --quiet [--solver reference]``; results.json."""
        if isinstance(scene, dict):
            scene = self.scene_file(tag, scene)
        out = self.work / tag
        cmd = [sys.executable, "-m", "dea_fenicsx.face.cli", "run", str(scene), "--out", str(out),
               "--no-figures", "--quiet"]
        if solver != "fenicsx":
            cmd += ["--solver", solver]
        self._call(tag, cmd)
        res = json.loads((out / "results.json").read_text())
        res["_dir"] = str(out)
        return res

    def crosscheck(self, tag: str, a: dict, b: dict) -> tuple[int, float]:
        """``crosscheck A B --rtol 1e-8 --atol 0``: exit code and the largest ``rel``."""
        p = subprocess.run([sys.executable, "-m", "dea_fenicsx.face.cli", "crosscheck", a["_dir"],
                            b["_dir"], "--rtol", "1e-8", "--atol", "0"], cwd=ROOT,
                           env=self.env, capture_output=True, text=True, check=False)
        rels = []
        lines = p.stdout.splitlines()
        start = next((i for i, ln in enumerate(lines) if ln.startswith("quantity")), None)
        for ln in lines[start + 2:] if start is not None else []:
            cols = ln.split()
            if len(cols) < 6 or cols[5] not in ("OK", "FAIL"):
                continue
            try:
                rels.append(float(cols[4]))
            except ValueError:
                pass
        return p.returncode, max(rels) if rels else float("nan")

    def api(self, tag: str, name: str) -> dict:
        out = self.work / f"{tag}.json"
        self._call(tag, [sys.executable, str(Path(__file__).resolve()), "--api", name, str(out)])
        return json.loads(out.read_text())


# ---------------------------------------------------------------------------------------
# what is kept of a result
# ---------------------------------------------------------------------------------------
def probes_of(res: dict, key: str = "displacement") -> dict:
    return {n: p[key] for n, p in res["probes"].items()}


def static_numbers(res: dict) -> dict:
    """Sub-quantities of a static run (each its own quantity: its own scale)."""
    return {"probes": probes_of(res), "probe_history": (res.get("history") or {}).get("probes"),
            "energies": res["energies"], "electrode_area": res["electrode_area"],
            "last_converged_voltage": res["last_converged_voltage"],
            "status": res["status"], "steps": res["steps"],
            "newton_iterations": res["newton_iterations"]}


def history_numbers(res: dict) -> dict:
    """Sub-quantities of a dynamic run's history."""
    h = res["history"]
    return {"t": h["t"], "voltage": h["voltage"], "probe_history": h["probes"],
            "velocity_history": h["velocity"], "kinetic_energy": h["kinetic_energy"],
            "potential_energy": h["potential_energy"]}


def max_rel(a, b) -> float:
    """max |a - b| / max(|a|, |b|) over all entries (a quantity's own scale)."""
    fa, fb = flatten(a), flatten(b)
    va = [v for _, v in fa]
    vb = [v for _, v in fb]
    scale = max(max(abs(x) for x in va), max(abs(x) for x in vb))
    return max(abs(x - y) for x, y in zip(va, vb, strict=True)) / scale if scale else 0.0


# ---------------------------------------------------------------------------------------
# the computations
# ---------------------------------------------------------------------------------------
def compute(run: Runner) -> tuple[dict, dict]:
    """All golden quantities (compared) and informational numbers (not compared)."""
    q, info = {}, {}

    # 1. the default main job ------------------------------------------------------------
    r = run.run("opt", SCENES / "planar_dea_optimize.toml")
    o = r["optimization"]
    q["opt.history.objective"] = o["history"]["objective"]
    q["opt.history.volume_fraction"] = o["history"]["volume_fraction"]
    q["opt.final_objective"] = o["final_objective"]
    q["opt.final_volume_fraction"] = o["final_volume_fraction"]
    q["opt.iterations"] = o["iterations"]
    q["opt.stop"] = o["stop"]
    q["opt.probes"] = probes_of(r)
    q["opt.energies"] = r["energies"]
    assert f"{o['final_objective']:.6e}" == FINAL_OBJECTIVE, \
        f"final objective {o['final_objective']!r} is not {FINAL_OBJECTIVE}"

    # 2. the coarse RSSR ESL optimizations (the demo's) ----------------------------------
    for tag, name in (("rssr_a", "rssr_optimize"), ("rssr_b", "rssr_optimize_b")):
        r = run.run(tag, rssr_coarse(name))
        o, e = r["optimization"], r["optimization"]["esl"]
        q[f"{tag}.esl.dynamic_objective"] = e["dynamic_objective"]
        q[f"{tag}.esl.responses"] = e["responses"]
        q[f"{tag}.esl.weights"] = e["weights"]
        q[f"{tag}.history.objective"] = o["history"]["objective"]
        q[f"{tag}.probe_history.P"] = r["history"]["probes"]["P"]
        q[f"{tag}.probes"] = probes_of(r)
        q[f"{tag}.history.t"] = r["history"]["t"]
        q[f"{tag}.driver_work"] = r["mechanism"]["driver_work"]

    # 3. the crosscheck cases, both solvers ----------------------------------------------
    cases = {"cantilever": (SCENES / "cantilever.toml", False),
             "planar_gmsh": (planar_gmsh(), False),
             "dynamic": (dynamic_small(), True),
             "newmark": (newmark_small(), True)}
    for case, (scene, dynamic) in cases.items():
        pair = {}
        for solver in ("fenicsx", "reference"):
            tag = f"xc.{case}.{solver}"
            pair[solver] = r = run.run(tag, scene, solver)
            q[f"{tag}.probes"] = probes_of(r)
            q[f"{tag}.energies"] = r["energies"]
            q[f"{tag}.status"] = r["status"]
            if dynamic:
                q[f"{tag}.probe_history"] = r["history"]["probes"]
                q[f"{tag}.velocity_history"] = r["history"]["velocity"]
            elif r.get("history", {}).get("probes"):
                q[f"{tag}.probe_history"] = r["history"]["probes"]
        a, b = pair["fenicsx"], pair["reference"]
        code, worst = run.crosscheck(f"xc.{case}", a, b)
        info[f"xc.{case}.crosscheck_exit"] = code
        info[f"xc.{case}.crosscheck_max_rel"] = worst
        info[f"xc.{case}.probe_max_rel"] = max_rel(probes_of(a), probes_of(b))
        if a.get("history", {}).get("probes") and b.get("history", {}).get("probes"):
            info[f"xc.{case}.history_max_rel"] = max_rel(a["history"]["probes"],
                                                         b["history"]["probes"])
    patch = run.api("xc.patch", "patch")
    for solver in ("fenicsx", "reference"):
        q[f"xc.patch.{solver}.probes"] = patch[solver]["probes"]
        q[f"xc.patch.{solver}.energy"] = patch[solver]["energy"]
    q["xc.patch.exact_energy"] = patch["exact_energy"]
    info.update({f"xc.patch.{k}": v for k, v in patch["info"].items()})

    # 4. the mechanism Taylor test ---------------------------------------------------------
    t = run.api("taylor", "taylor")
    for k in ("J", "dJ_da", "J_perturbed", "remainders", "rates", "epsilons"):
        q[f"taylor.{k}"] = t[k]
    info["taylor.dJ_da_over_last_remainder"] = abs(t["dJ_da"]) / t["remainders"][-1]

    # 5. breadth: static scenes and a coarse dynamic run ----------------------------------
    for name in ("cantilever", "planar_dea", "equibiaxial"):
        r = (cases_result(run, "xc.cantilever.fenicsx") if name == "cantilever"  # same run
             else run.run(f"static.{name}", SCENES / f"{name}.toml"))
        q.update({f"static.{name}.{k}": v for k, v in static_numbers(r).items()})
    r = run.run("dyn.planar_dea_dynamic", dynamic_coarse())
    q.update({f"dyn.planar_dea_dynamic.{k}": v for k, v in history_numbers(r).items()})
    q["dyn.planar_dea_dynamic.probes"] = probes_of(r)
    q["dyn.planar_dea_dynamic.energies"] = r["energies"]
    q["dyn.planar_dea_dynamic.status"] = r["status"]
    return q, info


def cases_result(run: Runner, tag: str) -> dict:
    """A result already computed (the cantilever of the crosscheck is the static run)."""
    res = json.loads((run.work / tag / "results.json").read_text())
    res["_dir"] = str(run.work / tag)
    return res


# ---------------------------------------------------------------------------------------
# the Python-API parts (run in a subprocess: ``--api NAME OUT``)
# ---------------------------------------------------------------------------------------
def api_patch() -> dict:
    """tests/test_crosscheck.py::test_patch_test_distorted_mesh: the affine boundary map on
    a distorted 4 x 3 mesh, FEniCSx and the reference; positions at 9 points."""
    api = dea_api()  # first: dolfinx_solver must be imported before dolfinx

    import dolfinx.mesh as dmesh
    import numpy as np
    from mpi4py import MPI
    from scipy.optimize import brentq
    from scipy.spatial import cKDTree

    geometry, kinematics, model_mod, solvers = api.geometry, api.kinematics, api.model, api.solvers
    reference_run, rs = api.reference_run, api.rs
    fields = ("r", "r_x", "r_y", "r_z")

    pm = geometry.rectangle(0.0, 0.0, 1.0, 0.8, 4, 3, distortion=0.24, seed=5)
    H, mu, lam = 0.05, 1.0e3, 3.0e3
    F2 = np.array([[1.12, 0.07], [-0.04, 0.91]])
    J2 = np.linalg.det(F2)
    l3 = brentq(lambda t: mu * t + (lam * np.log(J2 * t) - mu) / t, 0.2, 5.0, xtol=1e-15)
    F0 = np.zeros((3, 3))
    F0[:2, :2], F0[2, 2] = F2, l3
    axis = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    Rot = np.eye(3) + np.sin(0.3) * Kx + (1 - np.cos(0.3)) * Kx @ Kx
    A = Rot @ F0
    q_exact = reference_run._affine_state(pm.points, A)

    msh = geometry.to_dolfinx(pm, MPI.COMM_WORLD)
    space = kinematics.plate_space(msh, "ancf")
    model = model_mod.PlateModel(space, H, model_mod.Material(mu, lam, "logJ"))
    msh.topology.create_connectivity(1, 2)
    facets = dmesh.exterior_facet_indices(msh.topology)
    bc = np.unique(np.concatenate([space.dofs(f, c, 1, facets) for f in fields
                                   for c in range(3)]))
    space.set_affine(A)
    target = space.q.x.array.copy()
    space.set_affine(np.eye(3))
    solver = solvers.NewtonSolver(model, bc, solvers.NewtonOptions(rtol=1e-12))
    res_f = solvers.run_stage(solver, solvers.Stage("load", 4, bc_target=target))
    assert res_f.status == solvers.STATUS_OK

    x, y = pm.points.T
    on_bnd = np.isclose(x, 0) | np.isclose(x, 1.0) | np.isclose(y, 0) | np.isclose(y, 0.8)
    bnodes = np.nonzero(on_bnd)[0]
    prob = rs.ReferenceProblem(points=pm.points, cells=pm.cells, H=H, mu=mu, law="logJ",
                               lam=lam, n_gauss=3, n_gauss_z=2,
                               dirichlet=[(n, f, c, q_exact[n, f, c]) for n in bnodes
                                          for f in range(4) for c in range(3)])
    res = rs.solve(prob, load_steps=1, tol=1e-12)
    assert res.converged

    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(0.05, 0.95, 6), rng.uniform(0.05, 0.75, 6)])
    pts = np.vstack([pts, pm.points[[0, 7, 13]]])
    X = np.column_stack([pts, np.zeros(len(pts))])
    uf = space.evaluate(pts) - X
    ur = reference_run.interpolate(pm.points, pm.cells, res.q, pts) - X
    W = 0.5 * mu * (np.sum(A * A) - 3) - mu * np.log(np.linalg.det(A)) \
        + 0.5 * lam * np.log(np.linalg.det(A)) ** 2
    ef = model.energies()["total"]
    # the nodal states (matched by coordinates) for the informational agreement numbers
    n = space.Q.dofmap.index_map.size_local
    Xq = space.Q.tabulate_dof_coordinates()[:n, :2]
    _, perm = cKDTree(pm.points).query(Xq)
    qf = np.empty((pm.num_points, 4, 3))
    qf[perm] = space.q.x.array.reshape(-1, 4, 3)[:len(perm)]
    scale = np.abs(q_exact).max()
    return {"fenicsx": {"probes": uf.tolist(), "energy": float(ef)},
            "reference": {"probes": ur.tolist(), "energy": float(res.energy)},
            "exact_energy": float(W * H * pm.area()),
            "info": {"probe_max_rel": float(np.abs(uf - ur).max() / np.abs(uf).max()),
                     "state_max_rel": float(np.abs(qf - res.q).max() / scale),
                     "fenicsx_vs_exact_max_rel": float(np.abs(qf - q_exact).max() / scale),
                     "reference_vs_exact_max_rel": float(np.abs(res.q - q_exact).max() / scale)}}


def api_taylor() -> dict:
    """tests/test_mechanism.py: the ``esl_setup`` fixture (coarse rssr_optimize, ESL steps
    1-3 with weights 1/3, t_end 0.16) and test_mechanism_gradient_taylor_second_order."""
    import copy

    import numpy as np

    api = dea_api()
    raw = copy.deepcopy(scene_raw("rssr_optimize"))
    raw["geometry"]["divisions"] = [12, 6]
    raw["levelset"].update(knots=[12, 6], holes=[3, 2], hole_radius=5e-3)
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["output"] = {"figures": [], "fields": False}
    for section, values in {"esl": {"steps": [1, 2, 3], "weights": "uniform", "values": []},
                            "dynamics": {"t_end": 0.16},
                            # static solves to round-off, as the test's fixture (the enhanced
                            # plate's director length is only mu-stiff)
                            "solver": {"atol": 1e-11}}.items():
        raw.setdefault(section, {}).update(values)
    setup = api.analysis.build(api.scene.validate(raw))
    opt = api.optimizer.Optimizer(setup)
    opt.set_design(opt.alpha)
    solver, traj, _ = api.dynamics.analyse(setup, keep_states=True)
    cases = api.esl.equivalent_static_loads(solver, traj, [1, 2, 3])
    for c in cases:
        c.weight = 1.0 / 3
    opt.set_load_cases(cases)

    rng = np.random.default_rng(3)
    alpha = opt.alpha0 + 0.02 * np.abs(opt.alpha0).max() * rng.uniform(-1, 1, opt.alpha0.shape)
    ev = opt.evaluate(alpha)
    da = 1e-4 * np.abs(alpha).max() * rng.uniform(-1, 1, alpha.shape)
    eps = [1.0, 0.5, 0.25, 0.125]
    Jp, rem = [], []
    dJda = float(ev["dJ"] @ da)
    for h in eps:
        Jh = float(opt.evaluate(alpha + h * da)["J"])
        Jp.append(Jh)
        rem.append(abs(Jh - float(ev["J"]) - h * dJda))
    rates = np.log2(np.array(rem[:-1]) / np.array(rem[1:]))
    assert abs(dJda) > 1e3 * rem[-1], (dJda, rem)
    assert np.all(rates > 1.8), (rem, rates)
    return {"J": float(ev["J"]), "dJ_da": dJda, "J_perturbed": Jp, "remainders": rem,
            "rates": rates.tolist(), "epsilons": eps}


API_PARTS = {"patch": api_patch, "taylor": api_taylor}


# ---------------------------------------------------------------------------------------
# comparison
# ---------------------------------------------------------------------------------------
def flatten(value, path: str = "") -> list[tuple[str, object]]:
    """(path, leaf) pairs in a fixed order (dict keys sorted)."""
    if isinstance(value, dict):
        return [x for k in sorted(value) for x in flatten(value[k], f"{path}.{k}" if path else k)]
    if isinstance(value, (list, tuple)):
        return [x for i, v in enumerate(value) for x in flatten(v, f"{path}[{i}]")]
    return [(path, value)]


def compare_quantity(name: str, golden, computed) -> dict:
    """The worst entry of one quantity: ratio = |c - g| / (rtol max(|g|, scale))."""
    rtol = RTOL_OVERRIDE.get(name, RTOL)
    fg, fc = flatten(golden), flatten(computed)
    row = {"quantity": name, "n": len(fg), "rtol": rtol, "abs": 0.0, "rel": 0.0,
           "ratio": 0.0, "where": "", "ok": True, "note": ""}
    if [p for p, _ in fg] != [p for p, _ in fc]:
        missing = sorted({p for p, _ in fg} ^ {p for p, _ in fc})
        row.update(ok=False, ratio=math.inf, rel=math.inf, abs=math.inf,
                   note=f"structure differs: {', '.join(missing[:3]) or 'order'}")
        return row
    floats = [abs(g) for _, g in fg if isinstance(g, (int, float)) and not isinstance(g, bool)
              and math.isfinite(g)]
    scale = max(floats, default=0.0)
    for (path, g), (_, c) in zip(fg, fc, strict=True):
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (g, c))
        if numeric and (isinstance(g, float) or isinstance(c, float)):  # 5000 == 5000.0
            g, c = float(g), float(c)
            if math.isnan(g) and math.isnan(c):
                continue
            d = abs(c - g)
            allowed = rtol * max(abs(g), scale)
            ratio = (0.0 if d == 0 else math.inf) if allowed == 0 else d / allowed
            if not math.isfinite(d):
                ratio = 0.0 if c == g else math.inf
            denom = max(abs(g), scale)
            rel = d / denom if denom > 0 else (0.0 if d == 0 else math.inf)
            if ratio > row["ratio"]:
                row.update(ratio=ratio, rel=rel, abs=d, where=path)
        elif type(g) is not type(c) or g != c:  # ints, strings, bools: exactly
            row.update(ok=False, ratio=math.inf, rel=math.inf, abs=math.inf, where=path,
                       note=f"{g!r} != {c!r}")
            return row
    row["ok"] = row["ratio"] <= 1.0
    return row


def compare(golden: dict, computed: dict) -> list[dict]:
    rows = []
    for name in sorted(set(golden) | set(computed)):
        if name not in computed:
            rows.append({"quantity": name, "n": 0, "rtol": RTOL, "abs": math.inf,
                         "rel": math.inf, "ratio": math.inf, "where": "", "ok": False,
                         "note": "not computed"})
        elif name not in golden:
            rows.append({"quantity": name, "n": 0, "rtol": RTOL, "abs": math.inf,
                         "rel": math.inf, "ratio": math.inf, "where": "", "ok": False,
                         "note": "not in golden.json (run --write?)"})
        else:
            rows.append(compare_quantity(name, golden[name], computed[name]))
    return rows


def table(rows: list[dict]) -> str:
    head = ("quantity", "n", "worst |diff|", "rel", "tol", "check", "where / note")
    body = []
    for r in sorted(rows, key=lambda r: (-r["ratio"], r["quantity"])):
        body.append((r["quantity"], str(r["n"]), f"{r['abs']:.3e}", f"{r['rel']:.3e}",
                     f"{r['rtol']:.0e}", "OK" if r["ok"] else "FAIL",
                     " ".join(x for x in (r["where"], r["note"]) if x)))
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)).rstrip(),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths, strict=True)).rstrip()
              for b in body]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help="compute and write golden.json")
    p.add_argument("--golden", type=Path, default=GOLDEN, help="golden file (default: %(default)s)")
    p.add_argument("--save", type=Path, help="also write the computed numbers to this file")
    p.add_argument("--keep", type=Path, help="keep the run directories here (default: a "
                   "temporary directory, removed at the end)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--api", nargs=2, metavar=("NAME", "OUT"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.api:  # a Python-API part, in its own process
        name, out = args.api
        Path(out).write_text(json.dumps(API_PARTS[name](), indent=1))
        return 0

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dea-golden-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        run = Runner(work, not args.quiet)
        quantities, info = compute(run)
    seconds = time.perf_counter() - t0
    info["seconds"] = {"total": round(seconds, 1), **run.seconds}
    meta = {"written": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "python": platform.python_version(),
            "platform": platform.platform(), "threads": THREAD_ENV, "rtol": RTOL,
            "rtol_override": RTOL_OVERRIDE, "command": "python tests/golden/make_golden.py --write"}
    data = {"meta": meta, "info": info, "quantities": quantities}
    if args.save:
        args.save.write_text(json.dumps(data, indent=1) + "\n")
    if args.write:
        args.golden.write_text(json.dumps(data, indent=1) + "\n")
        print(f"wrote {len(quantities)} quantities to {args.golden} ({seconds:.0f} s)")
        return 0

    golden = json.loads(args.golden.read_text())
    rows = compare(golden["quantities"], quantities)
    print(table(rows))
    bad = [r for r in rows if not r["ok"]]
    worst = max((r["rel"] for r in rows if math.isfinite(r["rel"])), default=0.0)
    print(f"\n{len(rows) - len(bad)} of {len(rows)} quantities agree with {args.golden.name} "
          f"(rtol {RTOL:.0e}); worst relative difference {worst:.3e}; {seconds:.0f} s")
    for key in sorted(k for k in info if k.endswith("crosscheck_exit")):
        if info[key] != 0:
            print(f"note: {key} = {info[key]} (the two solvers disagree above 1e-8)")
    if bad:
        print(f"MISMATCH in {len(bad)}: {', '.join(r['quantity'] for r in bad)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
