"""The size estimate of a scene: unknowns, memory and time, from its keys alone.

:func:`estimate` counts the work a filled scene asks for without generating a mesh or any
array of that size; :func:`available_memory` is what this machine offers and
:func:`refuse_if_too_large` the :class:`base.schema.SceneError` of a scene beyond it.
"""

from __future__ import annotations

import math
import os

from dea_fenicsx.base.schema import MAX_TIME_STEPS, SceneError

_MEMORY_BASE = 200 * 2**20
"""Resident memory of a run of a tiny scene (Python, DOLFINx, PETSc, compiled forms) [B]."""
_MEMORY_PER_NLOGN = {"ancf": 560.0, 2: 250.0, 3: 350.0, 4: 460.0}
"""Bytes per N log2(N) (N unknowns) of the sparse tangent, its MUMPS LDL^T factor and the
Newton vectors: peak RSS of static runs of planar_dea on this machine (ANCF 20x20 .. 80x80:
5,292 unknowns 211 MiB, 20,172 335 MiB, 44,652 555 MiB, 78,732 869 MiB; 175,692 ~1.8 GB;
Lagrange degree 2 on 40x40, 24,726 unknowns 273 MiB; degree 4 on 20x20, 30,846 unknowns
390 MiB), above the base; nested dissection fills a 2D factor as N log N.  Checked up to
175,692 ANCF unknowns (120x120: 1,787 MiB measured, 1,835 MiB modelled) by
``demos/bench_scaling.py``; the MUMPS factor itself has 2.94e7 entries at 78,732 unknowns
and 1.41e8 at 311,052 (N^1.14)."""
_SECONDS_PER_NEWTON = (2.94, 78_732, 1.45)
"""(seconds, unknowns, exponent) of one Newton iteration (assembly, transfer, MUMPS):
2.8-2.9 s at 78,732 ANCF unknowns (one idle core), dominated by the MUMPS LDL^T
factorization whose flops grow as N^1.47 (1.85e10 at 78,732, 1.39e11 at 311,052
unknowns: ``demos/bench_scaling.py``; nested dissection of a 2D mesh: N^1.5); the
assemblies grow as N."""
_SLOT_SHARE = 0.5
"""A mechanism's ESL case keeps a tangent and its MUMPS factor: this share of the solver
part above per case (``rssr_optimize.toml``, 8,436 unknowns, 10 cases: peak RSS 818 MB
against 496 MB without them, 32 MB per case; the model gives 62 MB for the solver)."""
LARGE_SECONDS = 60.0
"""Work estimated above this many seconds is reported as large (``estimate['large']``)."""


def available_memory() -> int:
    """Memory available to a new process [B]: MemAvailable of /proc/meminfo, else the
    free physical pages (os.sysconf), else 0 (unknown: nothing is refused)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return 0


def _mesh_counts(g: dict) -> dict:
    """Vertices, cells and edges of the mesh a scene asks for, without making it."""
    tri = g["cell_type"] == "triangle"
    if g["mesh"] == "structured":
        nx, ny = g["divisions"]
        v, c = (nx + 1) * (ny + 1), nx * ny * (2 if tri else 1)
        e = nx * (ny + 1) + ny * (nx + 1) + (nx * ny if tri else 0)
        return {"vertices": v, "cells": c, "edges": e}
    (lx, ly), h = g["size"], g["element_size"]
    area, perimeter = lx * ly, 2 * (lx + ly)
    # equilateral triangles of side h (area sqrt(3)/4 h^2); quads of side h; + boundary
    c = area / h**2 * (4 / math.sqrt(3) if tri else 1.0) + perimeter / h
    v = (c / 2 if tri else c) + perimeter / h + 1
    return {"vertices": v, "cells": c, "edges": v + c}


def _lagrange_nodes(counts: dict, k: int, tri: bool) -> float:
    """Scalar Lagrange DOFs of degree k (k = 0: none)."""
    if k < 1:
        return 0.0
    interior = (k - 1) * (k - 2) / 2 if tri else (k - 1) ** 2
    return counts["vertices"] + (k - 1) * counts["edges"] + interior * counts["cells"]


def _fmt_bytes(b: float) -> str:
    for unit, size in (("PiB", 2**50), ("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def _fmt_count(n: float) -> str:
    if n >= 1e12:
        return f"{n:.3g}"
    if n >= 1e9:
        return f"{n / 1e9:.3g} billion"
    if n >= 1e6:
        return f"{n / 1e6:.3g} million"
    return f"{round(n):,}"


def estimate(data: dict, counts: dict | None = None, available: int | None = None) -> dict:
    """Size of the work a validated scene asks for, from its keys alone (no mesh, matrix
    or array of that size is made).

    Args:
        data: the filled scene sections (``Scene.data``).
        counts: vertices, cells and edges of a mesh file (read at validation); None for a
            generated mesh (counted from divisions or element_size).
        available: the memory available [B] (0 = unknown); None: :func:`available_memory`.

    Returns:
        A dict: ``vertices``, ``cells``, ``unknowns``, ``knots``, ``time_steps``,
        ``newton_iterations`` (rough), ``memory`` [B] and its parts ``memory_solver``,
        ``memory_levelset``, ``memory_history``, ``memory_slots`` (a mechanism's ESL
        factorizations), ``available`` [B] (0 = unknown),
        ``seconds`` (rough, one core), ``key`` (the key that sets the largest part),
        ``large`` (True if more than a quarter of the memory or LARGE_SECONDS) and
        ``summary`` (one line to print).
    """
    g, plate = data["geometry"], data["plate"]
    analysis = data["scene"]["analysis"]
    if counts is None:
        if g["type"] == "mesh_file":
            raise ValueError("estimate: a mesh file scene needs the counts of its mesh")
        counts = _mesh_counts(g)
        size_key = "geometry.divisions" if g["mesh"] == "structured" else "geometry.element_size"
    else:
        size_key = "geometry.element_size" if g["type"] == "disc" else "geometry.file"
    tri = counts.get("triangle", g["cell_type"] == "triangle")
    nv = float(counts["vertices"])
    if plate["variant"] == "ancf":
        unknowns = 12.0 * nv
        per = _MEMORY_PER_NLOGN["ancf"]
    else:
        p = plate["degree"]
        unknowns = 3.0 * (_lagrange_nodes(counts, p, tri) + _lagrange_nodes(counts, p - 1, tri))
        per = _MEMORY_PER_NLOGN[p]
    solver = per * unknowns * math.log2(max(unknowns, 2.0))
    knots = 0.0
    levelset_bytes = 0.0
    if analysis in ("optimize", "optimize_dynamic"):
        kx, ky = data["levelset"]["knots"]
        knots = float(kx + 1) * float(ky + 1)
        # G, its LU and the gradient basis at the knots (2 components), plus temporaries;
        # the vertex-knot basis E and its temporaries (differences, squares)
        levelset_bytes = 8.0 * (6.0 * knots**2 + 4.0 * nv * knots)
    steps = 0.0
    history = 0.0
    if analysis in ("dynamic", "optimize_dynamic"):
        d = data["dynamics"]
        steps = (d["t_end"] - d["t_start"]) / d["dt"]
        per_step = 1024.0  # time, voltage, probes, energies
        keep = analysis == "optimize_dynamic" or (
            data["mechanism"]["type"] != "none" and "mechanism" in data["output"]["figures"])
        if keep:  # state, velocity and acceleration of every step (+ ESL load cases)
            per_step += 3 * 8.0 * unknowns * (2 if analysis == "optimize_dynamic" else 1)
        history = steps * per_step
    slots = 0.0
    if analysis == "optimize_dynamic" and data["mechanism"]["type"] != "none":
        # a tangent and its factorization kept per ESL case (the bordered solves' stale
        # steps): measured 32 MB each at 8,436 unknowns, about half the solver's model
        e = data["esl"]
        slots = _SLOT_SHARE * solver * (len(e["steps"]) or steps)
    memory = _MEMORY_BASE + solver + levelset_bytes + history + slots
    # factorized Newton iterations: ~4 per static step, ~3 per time step, ~3 per design
    # iteration and load case, ~4 per ESL case solve (measured on the planar DEA scenes);
    # with a kept factorization (solver.newton = 'reuse') the equivalents in cost are ~2
    # per static step (its acceptance factorization and Krylov corrections), ~2 per design
    # or ESL case solve and ~1.5 per time step (the default and the full planar scenes)
    reuse = data["solver"]["newton"] == "reuse"
    per_step, per_time, per_design, per_case = (2.0, 1.5, 2.0, 2.0) if reuse else \
        (4.0, 3.0, 3.0, 4.0)
    static_steps = data["loads"]["steps"] * bool(data["load"]) + data["voltage"]["steps"] + \
        (data["prestretch"]["steps"] if data["prestretch"]["mode"] == "stage" else 0)
    newton = per_step * static_steps
    if analysis == "optimize":
        cases = max(1, len(data["optimization"]["load_cases"]))
        newton += data["optimization"]["max_iterations"] * cases * per_design
    if analysis in ("dynamic", "optimize_dynamic"):
        newton += per_time * steps
    if analysis == "optimize_dynamic":
        e = data["esl"]
        n_cases = len(e["steps"]) or steps
        newton = e["max_outer"] * (newton + e["inner_iterations"] * n_cases * per_case)
    s0, n0, expo = _SECONDS_PER_NEWTON
    seconds = newton * s0 * (unknowns / n0) ** expo + 1e-5 * knots**1.5
    parts = {size_key: solver, "levelset.knots": levelset_bytes, "dynamics.dt": history,
             "esl.steps": slots}
    key = max(parts, key=parts.get)
    avail = available_memory() if available is None else available
    summary = (f"about {_fmt_count(unknowns)} unknowns ({_fmt_count(nv)} vertices"
               + (f", {_fmt_count(knots)} knots" if knots else "")
               + (f", {_fmt_count(steps)} time steps" if steps else "")
               + f"), estimated {_fmt_bytes(memory)} of memory"
               + (f" of the {_fmt_bytes(avail)} available" if avail else "")
               + f" and roughly {_fmt_seconds(seconds)} on one core")
    return {"vertices": nv, "cells": float(counts["cells"]), "unknowns": unknowns,
            "knots": knots, "time_steps": steps, "newton_iterations": newton,
            "memory": memory, "memory_solver": solver, "memory_levelset": levelset_bytes,
            "memory_history": history, "memory_slots": slots, "available": avail,
            "seconds": seconds, "key": key,
            "large": bool(seconds > LARGE_SECONDS or (avail and memory > avail / 4)),
            "summary": summary}


def _fmt_seconds(t: float) -> str:
    if t < 120:
        return f"{t:.2g} s"
    if t < 7200:
        return f"{t / 60:.2g} min"
    if t < 3 * 86400:
        return f"{t / 3600:.2g} h"
    if t < 1e3 * 365 * 86400:
        return f"{t / 86400:.3g} days"
    return "more than a thousand years"


def refuse_if_too_large(est: dict) -> None:
    """SceneError if the time steps exceed MAX_TIME_STEPS or the memory estimate exceeds the
    available memory; the message names the key and gives the estimate."""
    if est["time_steps"] > MAX_TIME_STEPS:
        raise SceneError(f"dynamics.dt: {_fmt_count(est['time_steps'])} time steps from t_start "
                         f"to t_end, more than the {MAX_TIME_STEPS:,} allowed (roughly "
                         f"{_fmt_seconds(est['seconds'])} on one core)")
    if est["available"] and est["memory"] > est["available"]:
        key = est["key"]
        what = (f"about {_fmt_count(est['unknowns'])} unknowns" if key.startswith("geometry")
                else f"{_fmt_count(est['knots'])} knots, dense RBF matrices of "
                     f"{_fmt_bytes(est['memory_levelset'])}" if key == "levelset.knots"
                else f"{_fmt_count(est['time_steps'])} stored time steps of "
                     f"{_fmt_count(est['unknowns'])} unknowns")
        raise SceneError(f"{key}: {what}, estimated {_fmt_bytes(est['memory'])} in all, more "
                         f"than the {_fmt_bytes(est['available'])} available")
