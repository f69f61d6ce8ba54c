"""Scene files: what to analyse, in TOML, every quantity in SI units.

A scene is validated completely before any work starts: an unknown key, a value of the
wrong type, a negative thickness, a missing mesh file or an electrode outside the design
domain raises :class:`SceneError` naming the key and what was expected (the CLI turns it
into exit code 2).  The schema below is the single source of the documentation:
``dea-fenicsx keys`` prints it, and the README's key table is generated from it.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

EPS0 = 8.8541878128e-12  # vacuum permittivity [F/m]


class SceneError(ValueError):
    """A scene that cannot be run; the message names the key and the expectation."""


@dataclass(frozen=True)
class Key:
    """One scene key: name, type(s), default (``REQUIRED`` if none), unit and meaning."""

    name: str
    types: tuple
    default: Any
    unit: str
    doc: str
    choices: tuple | None = None
    check: Any = None  # callable(value) -> error text or None


REQUIRED = object()
_num = (int, float)


def _positive(v):
    return None if v > 0 else "a positive number"


def _nonneg(v):
    return None if v >= 0 else "a non-negative number"


def _pair(v):
    ok = isinstance(v, list) and len(v) == 2 and all(isinstance(a, _num) and not isinstance(a, bool)
                                                    for a in v)
    return None if ok else "a list of 2 numbers"


def _triple(v):
    ok = isinstance(v, list) and len(v) == 3 and all(isinstance(a, _num) and not isinstance(a, bool)
                                                    for a in v)
    return None if ok else "a list of 3 numbers"


def _pos_pair(v):
    return _pair(v) or (None if all(a > 0 for a in v) else "a list of 2 positive numbers")


def _int_pair(v):
    ok = isinstance(v, list) and len(v) == 2 and all(isinstance(a, int) and a > 0 for a in v)
    return None if ok else "a list of 2 positive integers"


SECTIONS: dict[str, list[Key]] = {
    "scene": [
        Key("name", (str,), REQUIRED, "-", "Scene name (used in result files)."),
        Key("description", (str,), "", "-", "Free text."),
        Key("analysis", (str,), "static", "-",
            "What to run: a static analysis, the static electrode optimization "
            "([optimization], [levelset]), a dynamic analysis ([dynamics]), or the dynamic "
            "electrode optimization by equivalent static loads ([esl]).",
            choices=("static", "optimize", "dynamic", "optimize_dynamic")),
    ],
    "geometry": [
        Key("type", (str,), "rectangle", "-",
            "Design domain: a generated rectangle or a gmsh mesh file.",
            choices=("rectangle", "mesh_file")),
        Key("lower", (list,), [0.0, 0.0], "m", "Rectangle: lower-left corner (x, y).", check=_pair),
        Key("size", (list,), [1.0, 1.0], "m", "Rectangle: side lengths (Lx, Ly).", check=_pos_pair),
        Key("mesh", (str,), "structured", "-",
            "Rectangle: structured grid or unstructured gmsh mesh.", choices=("structured", "gmsh")),
        Key("divisions", (list,), [10, 10], "-", "Structured: cells along x and y.", check=_int_pair),
        Key("grading", (list,), [1.0, 1.0], "-",
            "Structured: exponent g of the node map s -> s^g per direction (1 = uniform).",
            check=_pos_pair),
        Key("distortion", _num, 0.0, "-",
            "Structured: random interior node shift as a fraction of the spacing (< 0.3).",
            check=lambda v: None if 0 <= v < 0.3 else "a number in [0, 0.3)"),
        Key("seed", (int,), 0, "-", "Random seed of the distortion and of gmsh."),
        Key("element_size", _num, 0.1, "m", "gmsh: target element size.", check=_positive),
        Key("cell_type", (str,), "quadrilateral", "-", "Cell shape.",
            choices=("quadrilateral", "triangle")),
        Key("file", (str,), "", "-",
            "mesh_file: path of a gmsh .msh file, relative to the scene file (or to the "
            "repository's meshes/ folder)."),
    ],
    "plate": [
        Key("variant", (str,), "ancf", "-",
            "Kinematics: the 4-node ANCF plate (quadrilaterals) or the Lagrange director plate.",
            choices=("ancf", "lagrange")),
        Key("degree", (int,), 2, "-", "Lagrange variant: order of r0 (d has order - 1).",
            check=lambda v: None if 2 <= v <= 4 else "an integer in [2, 4]"),
        Key("thickness", _num, REQUIRED, "m",
            "Thickness H of the reference (unstretched, unless prestretch.mode = 'reference') film.",
            check=_positive),
        Key("quadrature_degree", (int,), 5, "-",
            "In-plane quadrature degree of every form (5 = 3x3 Gauss points on quads).",
            check=lambda v: None if 1 <= v <= 12 else "an integer in [1, 12]"),
        Key("thickness_points", (int,), 2, "-", "Gauss points through the thickness.",
            check=lambda v: None if 1 <= v <= 5 else "an integer in [1, 5]"),
    ],
    "material": [
        Key("law", (str,), "logJ", "-",
            "Compressibility: 'logJ' (mu/2(I1-3) - mu lnJ + lam/2 ln^2 J) or 'penalty' "
            "(mu/2(J^-2/3 I1 - 3) + kappa/2 (J-1)^2).", choices=("logJ", "penalty")),
        Key("shear_modulus", _num, REQUIRED, "Pa", "Shear modulus mu.", check=_positive),
        Key("bulk_ratio", _num, 1000.0, "-",
            "lam/mu ('logJ') or kappa/mu ('penalty'); ignored if bulk_modulus is given.",
            check=_nonneg),
        Key("bulk_modulus", _num, -1.0, "Pa",
            "lam ('logJ') or kappa ('penalty') directly; -1 = use bulk_ratio."),
        Key("relative_permittivity", _num, 1.0, "-", "eps_r (eps = eps_r * 8.854e-12 F/m).",
            check=_positive),
        Key("density", _num, 1000.0, "kg/m^3", "Mass density (for dynamics).", check=_positive),
    ],
    "prestretch": [
        Key("stretch", _num, 1.0, "-", "Equibiaxial prestretch lambda_p.", check=_positive),
        Key("mode", (str,), "none", "-",
            "'stage': the film is stretched explicitly from its unstretched state (mesh given "
            "in frame coordinates, reference = mesh / lambda_p); 'reference': the stretched "
            "film is a stress-free reference (thickness H / lambda_p^2); 'none'.",
            choices=("none", "stage", "reference")),
        Key("steps", (int,), 1, "-", "Load steps of the prestretch stage (it is homogeneous).",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
    ],
    "electrode": [
        Key("type", (str,), "full", "-",
            "'full' (electrode everywhere), 'shapes' (union/difference of shapes) or "
            "'expression' (level set phi(x, y) > 0 inside).",
            choices=("full", "shapes", "expression")),
        Key("expression", (str,), "", "m", "Level set in x, y [m] (type = 'expression')."),
        Key("heaviside_width", _num, -1.0, "m",
            "Half-width Delta of the smoothed Heaviside; -1 = 1.5 x the mean element size."),
        Key("heaviside_floor", _num, 0.0, "-", "alpha_H: indicator value outside the electrode.",
            check=lambda v: None if 0 <= v < 1 else "a number in [0, 1)"),
    ],
    "voltage": [
        Key("value", _num, 0.0, "V", "Final voltage Phi across the film (ramped from 0)."),
        Key("steps", (int,), 10, "-", "Initial number of voltage steps (cut on divergence).",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
        Key("program", (str,), "ramp", "-",
            "Dynamics: Phi(t) = value ('constant'), value * min(t/ramp_time, 1) ('ramp'), "
            "offset + value sin(2 pi frequency t) ('sine'), or interpolated ('table').",
            choices=("constant", "ramp", "sine", "table")),
        Key("frequency", _num, 1.0, "Hz", "Dynamics: frequency of the sine.", check=_positive),
        Key("offset", _num, 0.0, "V", "Dynamics: offset of the sine."),
        Key("ramp_time", _num, 1.0, "s", "Dynamics: duration of the ramp.", check=_positive),
        Key("table_time", (list,), [], "s", "Dynamics: times of the table (increasing)."),
        Key("table_value", (list,), [], "V", "Dynamics: voltages of the table."),
    ],
    "dynamics": [
        Key("t_start", _num, 0.0, "s",
            "Start of the analysis: its initial state is the static equilibrium at t_start "
            "(with a mechanism: the quasi-static state and velocity of the moving mechanism).",
            check=_nonneg),
        Key("t_end", _num, 1.0, "s", "End time of the analysis.", check=_positive),
        Key("dt", _num, 0.1, "s", "Time step (and output interval); cut on divergence.",
            check=_positive),
        Key("integrator", (str,), "generalized_alpha", "-",
            "Time integrator (Newmark = average acceleration).",
            choices=("generalized_alpha", "newmark")),
        Key("rho_inf", _num, 0.8, "-", "Spectral radius at infinite frequency, in [0, 1].",
            check=lambda v: None if 0 <= v <= 1 else "a number in [0, 1]"),
        Key("damping", (str,), "none", "-",
            "Damping model: none, Rayleigh C = a_M M + a_K K0, or Kelvin-Voigt "
            "S_v = 2 alpha_d mu dE/dt.", choices=("none", "rayleigh", "kelvin_voigt")),
        Key("kelvin_voigt", _num, 0.0, "s", "Kelvin-Voigt retardation time alpha_d.",
            check=_nonneg),
        Key("rayleigh_mass", _num, 0.0, "1/s", "Rayleigh a_M.", check=_nonneg),
        Key("rayleigh_stiffness", _num, 0.0, "s", "Rayleigh a_K (K0: initial tangent).",
            check=_nonneg),
        Key("max_cuts", (int,), 6, "-", "Halvings of a failing time step.",
            check=lambda v: None if v >= 0 else "an integer >= 0"),
    ],
    "esl": [
        Key("steps", (list,), [], "-",
            "Output steps (indices, 0 = t = 0) used as ESL load cases; [] = all but t = 0."),
        Key("weights", (str,), "uniform", "-",
            "Time-step weights: uniform, given (values), whitening (regularized whitening "
            "values), response (|J_i|), response_linear (linear whitenization of |J_i|).",
            choices=("uniform", "given", "whitening", "response", "response_linear")),
        Key("values", (list,), [], "-", "Weights or whitening values, one per ESL step."),
        Key("inner_iterations", (int,), 10, "-", "Static optimization iterations per outer cycle.",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
        Key("max_outer", (int,), 10, "-", "Outer cycles (dynamic analysis + ESL + inner loop).",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
        Key("design_tolerance", _num, 1e-3, "-",
            "Stop when the electrode indicator changes on less than this fraction of the film "
            "between outer cycles (mean |H_s new - H_s old| over the vertices).",
            check=_positive),
    ],
    "mechanism": [
        Key("type", (str,), "none", "-",
            "'rssr': the plate is the coupler of a spatial revolute-spherical-spherical-"
            "revolute four-bar (crank driven at a prescribed angle, rocker free; joints exact, "
            "rocker angle an unknown); 'none': a plate held by [[bc]].", choices=("none", "rssr")),
        Key("crank_pivot", (list,), [0.0, 0.0, 0.0], "m", "Crank ground pivot A0.", check=_triple),
        Key("crank_axis", (list,), [0.0, 0.0, 1.0], "-", "Crank revolute axis a1 (normalised).",
            check=_triple),
        Key("crank_reference", (list,), [1.0, 0.0, 0.0], "-",
            "Direction of the crank at theta1 = 0 (made normal to a1).", check=_triple),
        Key("crank_length", _num, 0.03, "m", "Crank length l1 = |A - A0|.", check=_positive),
        Key("rocker_pivot", (list,), [0.07, 0.0, 0.0], "m", "Rocker ground pivot B0.",
            check=_triple),
        Key("rocker_axis", (list,), [0.0, -0.5, 0.8660254037844386], "-",
            "Rocker revolute axis a2 (normalised).", check=_triple),
        Key("rocker_reference", (list,), [1.0, 0.0, 0.0], "-",
            "Direction of the rocker at theta3 = 0 (made normal to a2).", check=_triple),
        Key("rocker_length", _num, 0.06, "m", "Rocker length l3 = |B - B0|.", check=_positive),
        Key("crank_angle", _num, 0.0, "rad", "Crank angle theta1 at t = 0."),
        Key("crank_speed", _num, 6.283185307179586, "rad/s",
            "Steady crank speed omega (theta1 = theta10 + omega t after the ramp)."),
        Key("ramp_time", _num, 0.0, "s",
            "Smooth start: the crank speed rises as (omega/2)(1 - cos(pi t / ramp_time)).",
            check=_nonneg),
        Key("branch", (int,), 1, "-", "Assembly mode of the rigid linkage (+1 or -1).",
            check=lambda v: None if v in (1, -1) else "+1 or -1"),
        Key("joint_A", (list,), [-0.036, 0.0], "m",
            "Plate point (x, y) joined to the crank tip A by a spherical joint (a vertex).",
            check=_pair),
        Key("joint_B", (list,), [0.036, 0.0], "m",
            "Plate point joined to the rocker tip B (a vertex); the coupler length l2 is "
            "|joint_B - joint_A|.", check=_pair),
        Key("centre", (list,), [0.0, 0.0], "m",
            "Plate point P on the segment AB (a vertex) where the idle spin of the coupler "
            "about AB is removed: r_y . e_Z = 0 there.", check=_pair),
        Key("rocker_inertia", _num, 0.0, "kg m^2", "Rocker moment of inertia J3 about a2.",
            check=_nonneg),
        Key("crank_inertia", _num, 0.0, "kg m^2",
            "Crank moment of inertia J1 about a1 (driver torque and energy only).",
            check=_nonneg),
    ],
    "loads": [
        Key("steps", (int,), 10, "-", "Initial number of mechanical load steps.",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
    ],
    "solver": [
        Key("rtol", _num, 1e-12, "-", "Newton relative residual tolerance.", check=_positive),
        Key("atol", _num, -1.0, "N", "Newton absolute tolerance; -1 = 1e-13 max(mu, bulk) H L (L the domain size)."),
        Key("max_iterations", (int,), 25, "-", "Newton iterations per step.",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
        Key("linesearch", (str,), "basic", "-", "SNES line search.",
            choices=("basic", "bt", "l2", "cp")),
        Key("max_cuts", (int,), 14, "-", "Consecutive step halvings before the stage stops.",
            check=lambda v: None if v >= 0 else "an integer >= 0"),
    ],
    "optimization": [
        Key("objective", (str,), "probe_displacement", "-",
            "Displacement of a probe along 'direction', or the distance between two probes.",
            choices=("probe_displacement", "probe_distance")),
        Key("probes", (list,), ["O"], "-", "Probe name(s) of the objective (1 or 2)."),
        Key("direction", (list,), [1.0, 0.0, 0.0], "-", "Unit direction of the displacement.",
            check=_triple),
        Key("maximize", (bool,), True, "-", "Maximize (true) or minimize the objective."),
        Key("load_cases", (list,), [], "V, -",
            "Static load cases of a weighted objective sum_c w_c J_c, as inline tables "
            "{voltage = V, weight = w}; [] = one case at voltage.value with weight 1.",
            check=lambda v: None if all(
                isinstance(c, dict) and set(c) == {"voltage", "weight"}
                and all(isinstance(c[k], (int, float)) and not isinstance(c[k], bool)
                        for k in c) and c["weight"] >= 0 for c in v)
            else "a list of {voltage = number, weight = number >= 0} tables"),
        Key("volume_fraction", _num, 0.5, "-",
            "Upper bound f of the electrode area fraction; <= 0: no volume constraint."),
        Key("method", (str,), "hamilton_jacobi", "-",
            "Update: the paper's normal-velocity / RBF-coefficient ODE, or MMA (mmapy).",
            choices=("hamilton_jacobi", "mma")),
        Key("max_iterations", (int,), 150, "-", "Optimization iterations.",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
        Key("step", _num, 0.5, "-", "HJ: time step tau in units of the knot spacing (CFL).",
            check=_positive),
        Key("volume_step", _num, 0.02, "-",
            "HJ: largest change of the electrode fraction per iteration.", check=_positive),
        Key("mma_move", _num, 0.1, "-", "MMA: move limit (fraction of the variable range).",
            check=_positive),
        Key("tolerance", _num, 1e-4, "-",
            "Stop when the objective changed by less than this (relative) over 'window' "
            "iterations and the volume bound holds.", check=_positive),
        Key("window", (int,), 5, "-", "Iterations of the convergence test.",
            check=lambda v: None if v >= 1 else "an integer >= 1"),
        Key("volume_tolerance", _num, 1e-3, "-", "Allowed excess of the electrode fraction.",
            check=_positive),
    ],
    "levelset": [
        Key("knots", (list,), [20, 20], "-", "MQ-RBF knot grid: intervals along x and y.",
            check=_int_pair),
        Key("shape_parameter", _num, -1.0, "m", "MQ shape parameter c; -1 = the knot spacing."),
        Key("initial", (str,), "holes", "-",
            "Initial design: a full electrode with a symmetric array of circular holes, or "
            "the [electrode] shapes.", choices=("holes", "electrode")),
        Key("holes", (list,), [4, 4], "-", "Holes along x and y (initial = 'holes').",
            check=_int_pair),
        Key("hole_radius", _num, 1e-3, "m", "Radius of the initial holes.", check=_positive),
    ],
    "output": [
        Key("fields", (bool,), True, "-", "Write VTX fields (ParaView) and fields.npz."),
        Key("figures", (list,), ["electrode", "deformed"], "-",
            "pyvista figures to draw: any of 'electrode', 'deformed', 'mechanism' (a "
            "mechanism's dynamic runs: instants PNG and animated GIF) ([] = none; pyvista is "
            "then not imported).",
            check=lambda v: None if all(f in ("electrode", "deformed", "mechanism") for f in v)
            else "a list of 'electrode', 'deformed', 'mechanism'"),
        Key("displacement_scale", _num, 1.0, "-", "Magnification of the deformed-shape figure.",
            check=_positive),
    ],
}

ARRAYS: dict[str, list[Key]] = {
    "bc": [
        Key("where", (str,), REQUIRED, "-",
            "'left', 'right', 'bottom', 'top' (edges of the domain's bounding box), "
            "'boundary' (all four) or 'point' (then 'at').",
            choices=("left", "right", "bottom", "top", "boundary", "point")),
        Key("at", (list,), [0.0, 0.0], "m", "Point (x, y) of a point condition (a mesh vertex).",
            check=_pair),
        Key("type", (str,), REQUIRED, "-",
            "'clamped' (all coordinates), 'pinned' (position and tangential gradient), "
            "'symmetry' (plane normal to x on left/right, to y on bottom/top), or 'fixed' "
            "(the listed components).", choices=("clamped", "pinned", "symmetry", "fixed")),
        Key("components", (list,), [], "-",
            "type = 'fixed': entries like 'r.z', 'r_x.y' (fields r, r_x, r_y, r_z; "
            "Lagrange: r, r_z)."),
        Key("displacement", (list,), [0.0, 0.0, 0.0], "m",
            "Prescribed displacement of r, applied in the load stage.", check=_triple),
    ],
    "load": [
        Key("type", (str,), REQUIRED, "-", "'point' force at a vertex or 'edge' traction.",
            choices=("point", "edge")),
        Key("at", (list,), [0.0, 0.0], "m", "Point load: vertex (x, y).", check=_pair),
        Key("edge", (str,), "right", "-", "Edge load: bounding-box edge.",
            choices=("left", "right", "bottom", "top")),
        Key("force", (list,), [0.0, 0.0, 0.0], "N (point) or N/m (edge)",
            "Force vector (fixed direction), reached at the end of the load stage.", check=_triple),
    ],
    "probe": [
        Key("name", (str,), REQUIRED, "-", "Probe name (e.g. O, A, B)."),
        Key("at", (list,), REQUIRED, "m",
            "Point (x, y) in the scene's coordinates (the frame, with prestretch).", check=_pair),
    ],
    "shape": [
        Key("type", (str,), REQUIRED, "-", "Electrode shape.", choices=("circle", "rectangle")),
        Key("mode", (str,), "add", "-", "'add' (union) or 'remove' (hole), applied in order.",
            choices=("add", "remove")),
        Key("center", (list,), [0.0, 0.0], "m", "Circle centre.", check=_pair),
        Key("radius", _num, 0.0, "m", "Circle radius.", check=_positive),
        Key("lower", (list,), [0.0, 0.0], "m", "Rectangle lower-left corner.", check=_pair),
        Key("upper", (list,), [0.0, 0.0], "m", "Rectangle upper-right corner.", check=_pair),
    ],
}
# Where the arrays of tables live: top-level [[bc]], [[load]], [[probe]], [[electrode.shape]].
_TOP_ARRAYS = ("bc", "load", "probe")


def _check_key(where: str, key: Key, value):
    if isinstance(value, bool) and bool not in key.types:
        raise SceneError(f"{where}.{key.name}: expected {_type_names(key.types)}, got a boolean")
    if not isinstance(value, key.types):
        raise SceneError(f"{where}.{key.name}: expected {_type_names(key.types)}, "
                         f"got {type(value).__name__} {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise SceneError(f"{where}.{key.name}: expected a finite number, got {value}")
    if key.choices is not None and value not in key.choices:
        raise SceneError(f"{where}.{key.name}: expected one of {list(key.choices)}, got {value!r}")
    if key.check is not None:
        msg = key.check(value)
        if msg:
            raise SceneError(f"{where}.{key.name}: expected {msg}, got {value!r}")


def _type_names(types) -> str:
    names = {int: "a number", float: "a number", str: "a string", bool: "true/false",
             list: "a list"}
    return " or ".join(sorted({names[t] for t in types}))


def _fill(where: str, keys: list[Key], table: dict) -> dict:
    if not isinstance(table, dict):
        raise SceneError(f"{where}: expected a table, got {type(table).__name__}")
    known = {k.name: k for k in keys}
    for name in table:
        if name not in known:
            raise SceneError(f"{where}.{name}: unknown key (known keys: {', '.join(known)})")
    out = {}
    for key in keys:
        if key.name in table:
            value = table[key.name]
            _check_key(where, key, value)
            out[key.name] = float(value) if key.types == _num else value
        elif key.default is REQUIRED:
            raise SceneError(f"{where}.{key.name}: missing required key ({key.doc})")
        else:
            out[key.name] = copy.deepcopy(key.default)
    return out


@dataclass
class Scene:
    """A validated scene: ``data`` holds every section with defaults filled in.

    ``path`` is the scene file (None for scenes given as dicts); ``mesh_path`` the resolved
    mesh file, if any.
    """

    data: dict
    path: Path | None
    mesh_path: Path | None

    def __getitem__(self, section: str) -> dict:
        return self.data[section]

    @property
    def name(self) -> str:
        return self.data["scene"]["name"]


def load(source: str | Path | dict) -> Scene:
    """Read and validate a scene from a TOML file or a dict (same layout)."""
    path = None
    if isinstance(source, dict):
        raw = copy.deepcopy(source)
    else:
        path = Path(source)
        if not path.is_file():
            raise SceneError(f"scene file not found: {path}")
        try:
            raw = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise SceneError(f"{path}: malformed TOML: {err}") from None
    return validate(raw, path)


def validate(raw: dict, path: Path | None = None) -> Scene:
    """Validate a raw scene dict; returns a :class:`Scene` or raises :class:`SceneError`."""
    known = set(SECTIONS) | set(_TOP_ARRAYS)
    for name in raw:
        if name not in known:
            raise SceneError(f"{name}: unknown section (known: {', '.join(sorted(known))})")
    data = {}
    for section, keys in SECTIONS.items():
        table = dict(raw.get(section, {}))
        shapes = table.pop("shape", None) if section == "electrode" else None
        data[section] = _fill(section, keys, table)
        if section == "electrode":
            data[section]["shapes"] = [_fill(f"electrode.shape[{i}]", ARRAYS["shape"], s)
                                       for i, s in enumerate(shapes or [])]
    for arr in _TOP_ARRAYS:
        items = raw.get(arr, [])
        if not isinstance(items, list):
            raise SceneError(f"{arr}: expected an array of tables [[{arr}]]")
        data[arr] = [_fill(f"{arr}[{i}]", ARRAYS[arr], t) for i, t in enumerate(items)]
    mesh_path = _check_consistency(data, path)
    return Scene(data, path, mesh_path)


def _resolve_mesh(file: str, path: Path | None) -> Path:
    candidates = []
    if path is not None:
        candidates.append(path.parent / file)
    candidates.append(Path(file))
    candidates.append(Path(__file__).resolve().parent.parent / "meshes" / Path(file).name)
    for c in candidates:
        if c.is_file():
            return c
    raise SceneError(f"geometry.file: mesh file not found: {file} "
                     f"(looked in {', '.join(str(c) for c in candidates)})")


def domain_box(data: dict, mesh_path: Path | None) -> tuple[float, float, float, float]:
    """Bounding box (xmin, ymin, xmax, ymax) of the design domain in scene coordinates."""
    g = data["geometry"]
    if g["type"] == "rectangle":
        (x0, y0), (lx, ly) = g["lower"], g["size"]
        return x0, y0, x0 + lx, y0 + ly
    from . import geometry
    return geometry.read_mesh(mesh_path).bounding_box()


def _check_consistency(data: dict, path: Path | None) -> Path | None:
    g, plate = data["geometry"], data["plate"]
    mesh_path = None
    if g["type"] == "mesh_file":
        if not g["file"]:
            raise SceneError("geometry.file: required when geometry.type = 'mesh_file'")
        mesh_path = _resolve_mesh(g["file"], path)
        from . import geometry
        try:
            cell_type = geometry.read_mesh(mesh_path).cell_type
        except (ValueError, OSError) as err:
            raise SceneError(f"geometry.file: {err}") from None
    else:
        cell_type = g["cell_type"]
        if g["mesh"] == "gmsh" and g["element_size"] > min(g["size"]):
            raise SceneError("geometry.element_size: expected a size below the domain's sides, "
                             f"got {g['element_size']}")
    if plate["variant"] == "ancf" and cell_type != "quadrilateral":
        raise SceneError("plate.variant: 'ancf' needs quadrilateral cells; use 'lagrange' for "
                         "triangles")
    xmin, ymin, xmax, ymax = domain_box(data, mesh_path)
    tol = 1e-9 * max(xmax - xmin, ymax - ymin)

    def inside(pt, where):
        if not (xmin - tol <= pt[0] <= xmax + tol and ymin - tol <= pt[1] <= ymax + tol):
            raise SceneError(f"{where}: point {pt} is outside the design domain "
                             f"[{xmin}, {xmax}] x [{ymin}, {ymax}]")

    e = data["electrode"]
    if e["type"] == "shapes":
        if not e["shapes"]:
            raise SceneError("electrode.shape: type = 'shapes' needs at least one [[electrode.shape]]")
        from . import electrode
        for i, s in enumerate(e["shapes"]):
            if s["type"] == "rectangle" and not all(a < b for a, b in
                                                    zip(s["lower"], s["upper"], strict=True)):
                raise SceneError(f"electrode.shape[{i}]: expected lower < upper, got "
                                 f"{s['lower']}, {s['upper']}")
            bx = electrode.shape_bounds(s)
            if bx[0] < xmin - tol or bx[1] < ymin - tol or bx[2] > xmax + tol or bx[3] > ymax + tol:
                raise SceneError(f"electrode.shape[{i}]: the {s['type']} {bx} is outside the "
                                 f"design domain [{xmin}, {xmax}] x [{ymin}, {ymax}]")
    elif e["type"] == "expression":
        if not e["expression"]:
            raise SceneError("electrode.expression: required when electrode.type = 'expression'")
        import numpy as np

        from . import electrode
        xs, ys = np.meshgrid(np.linspace(xmin, xmax, 41), np.linspace(ymin, ymax, 41))
        try:
            vals = electrode.level_set_from_expression(e["expression"], xs, ys)
        except (ValueError, ZeroDivisionError, FloatingPointError) as err:
            raise SceneError(f"electrode.expression: {err}") from None
        if not np.isfinite(vals).all():
            raise SceneError("electrode.expression: not finite everywhere on the domain")
        if (vals <= 0).all():
            raise SceneError("electrode.expression: the electrode (phi > 0) does not meet the "
                             "design domain")
    for i, bc in enumerate(data["bc"]):
        if bc["where"] == "point":
            inside(bc["at"], f"bc[{i}].at")
        if bc["type"] == "fixed":
            if not bc["components"]:
                raise SceneError(f"bc[{i}].components: type = 'fixed' needs components")
            allowed = ("r", "r_x", "r_y", "r_z") if plate["variant"] == "ancf" else ("r", "r_z")
            for c in bc["components"]:
                f, _, comp = c.partition(".")
                if f not in allowed or comp not in ("x", "y", "z"):
                    raise SceneError(f"bc[{i}].components: expected entries like 'r.z' with "
                                     f"fields {list(allowed)}, got {c!r}")
        if bc["type"] == "symmetry" and bc["where"] in ("boundary", "point"):
            raise SceneError(f"bc[{i}].where: a symmetry condition needs an edge "
                             "(left, right, bottom, top)")
    for i, ld in enumerate(data["load"]):
        if ld["type"] == "point":
            inside(ld["at"], f"load[{i}].at")
    names = [p["name"] for p in data["probe"]]
    if len(set(names)) != len(names):
        raise SceneError(f"probe.name: duplicate probe names in {names}")
    for i, p in enumerate(data["probe"]):
        inside(p["at"], f"probe[{i}].at")
    if data["prestretch"]["mode"] != "none" and data["prestretch"]["stretch"] == 1.0:
        raise SceneError("prestretch.stretch: a prestretch mode needs a stretch != 1")
    if data["scene"]["analysis"] in ("dynamic", "optimize_dynamic"):
        v = data["voltage"]
        if v["program"] == "table" and (len(v["table_time"]) < 2
                                        or len(v["table_time"]) != len(v["table_value"])):
            raise SceneError("voltage.table_time: a table needs >= 2 times and as many values")
        d = data["dynamics"]
        if d["t_start"] >= d["t_end"]:
            raise SceneError(f"dynamics.t_start: expected a start before t_end = {d['t_end']}")
        if d["dt"] > d["t_end"] - d["t_start"]:
            raise SceneError(f"dynamics.dt: expected a step below t_end - t_start = "
                             f"{d['t_end'] - d['t_start']}")
        n_out = round((d["t_end"] - d["t_start"]) / d["dt"])
        e = data["esl"]
        if data["scene"]["analysis"] != "optimize_dynamic":
            e = {"steps": [], "weights": "uniform", "values": []}  # [esl] is not used
        for s_ in e["steps"]:
            if not isinstance(s_, int) or not 0 <= s_ <= n_out:
                raise SceneError(f"esl.steps: expected output step indices in [0, {n_out}], "
                                 f"got {e['steps']}")
        n_cases = len(e["steps"]) or n_out
        if e["weights"] in ("given", "whitening") and len(e["values"]) != n_cases:
            raise SceneError(f"esl.values: expected {n_cases} values for weights = "
                             f"'{e['weights']}', got {len(e['values'])}")
    if data["scene"]["analysis"] in ("optimize", "optimize_dynamic"):
        o = data["optimization"]
        need = 1 if o["objective"] == "probe_displacement" else 2
        if len(o["probes"]) != need or not all(isinstance(p, str) for p in o["probes"]):
            raise SceneError(f"optimization.probes: expected {need} probe name(s) for "
                             f"'{o['objective']}', got {o['probes']}")
        for p in o["probes"]:
            if p not in names:
                raise SceneError(f"optimization.probes: no probe named '{p}' (probes: {names})")
        if data["electrode"]["type"] == "expression":
            raise SceneError("electrode.type: an optimization starts from shapes or holes, "
                             "not an expression")
        if data["levelset"]["initial"] == "electrode" and data["electrode"]["type"] != "shapes":
            raise SceneError("levelset.initial: 'electrode' needs electrode.type = 'shapes'")
        if data["voltage"]["value"] == 0.0:
            raise SceneError("voltage.value: an electrode optimization needs a voltage")
    if "mechanism" in data["output"]["figures"] and (
            data["mechanism"]["type"] == "none"
            or data["scene"]["analysis"] not in ("dynamic", "optimize_dynamic")):
        raise SceneError("output.figures: 'mechanism' needs a [mechanism] and a dynamic "
                         "analysis (dynamic or optimize_dynamic)")
    if data["mechanism"]["type"] != "none":
        if data["bc"]:
            raise SceneError("bc: a mechanism's coupler is held by its joints only; remove the "
                             "[[bc]] tables (or set mechanism.type = 'none')")
        _check_mechanism(data, inside)
    elif not data["bc"]:
        raise SceneError("bc: at least one boundary condition is needed to remove rigid motions")
    return mesh_path


def mechanism_joints(data: dict):
    """The :class:`multibody.Joints` of a scene's [mechanism] (type 'rssr'); ValueError if
    the links are inconsistent."""
    import numpy as np

    from . import multibody

    m = data["mechanism"]

    def unit(v):
        v = np.asarray(v, float)
        return v / np.linalg.norm(v)

    def normal_part(ref, axis):
        r = np.asarray(ref, float) - (np.asarray(ref, float) @ axis) * axis
        if np.linalg.norm(r) < 1e-9:
            raise ValueError("a reference direction is parallel to its axis")
        return r / np.linalg.norm(r)

    a1, a2 = unit(m["crank_axis"]), unit(m["rocker_axis"])
    XA, XB = np.asarray(m["joint_A"], float), np.asarray(m["joint_B"], float)
    rssr = multibody.RSSR(
        A0=m["crank_pivot"], a1=a1, e1=normal_part(m["crank_reference"], a1),
        l1=m["crank_length"], B0=m["rocker_pivot"], a2=a2,
        e3=normal_part(m["rocker_reference"], a2), l3=m["rocker_length"],
        l2=float(np.linalg.norm(XB - XA)), theta10=m["crank_angle"], omega=m["crank_speed"],
        ramp_time=m["ramp_time"], branch=m["branch"])
    return multibody.Joints(rssr, tuple(XA), tuple(XB), tuple(m["centre"]),
                            m["rocker_inertia"], m["crank_inertia"])


def _check_mechanism(data: dict, inside) -> None:
    import numpy as np

    m = data["mechanism"]
    for key in ("crank_axis", "rocker_axis"):
        if np.linalg.norm(m[key]) == 0:
            raise SceneError(f"mechanism.{key}: expected a non-zero vector")
    for key in ("joint_A", "joint_B", "centre"):
        inside(m[key], f"mechanism.{key}")
    if data["plate"]["variant"] != "ancf":
        raise SceneError("plate.variant: the mechanism's spin condition acts on the ANCF "
                         "gradient r_y; use 'ancf'")
    if data["prestretch"]["mode"] == "stage":
        raise SceneError("prestretch.mode: a coupler held by two spherical joints cannot keep "
                         "an equibiaxial prestretch; use 'reference' (the stretched film as "
                         "the stress-free plate) or 'none'")
    if data["scene"]["analysis"] == "optimize":
        raise SceneError("scene.analysis: a mechanism is optimized over its motion: use "
                         "'optimize_dynamic' (or 'static' / 'dynamic' to analyse it)")
    try:
        joints = mechanism_joints(data)
    except ValueError as err:
        raise SceneError(f"mechanism: {err}") from None
    d = data["dynamics"]
    t0 = d["t_start"]
    t1 = d["t_end"] if data["scene"]["analysis"] in ("dynamic", "optimize_dynamic") else t0
    times = np.linspace(t0, t1, 201)
    margin = joints.rssr.transmission_margin(times)
    if not margin > 0.02:
        raise SceneError(f"mechanism: the rigid linkage reaches a singular (or unassemblable) "
                         f"position between t = {t0} and {t1} s (margin {margin:.3g}); change "
                         "the link lengths, pivots or the analysis window")


def key_table() -> str:
    """Markdown table of every scene key: section, key, unit, default, meaning."""
    rows = ["| key | unit | default | meaning |", "|---|---|---|---|"]

    def add(prefix, keys):
        for k in keys:
            default = "required" if k.default is REQUIRED else repr(k.default)
            doc = k.doc + (f" One of {', '.join(map(str, k.choices))}." if k.choices else "")
            rows.append(f"| `{prefix}.{k.name}` | {k.unit} | `{default}` | {doc} |")

    for section, keys in SECTIONS.items():
        add(section, keys)
    add("electrode.shape[]", ARRAYS["shape"])
    for arr in _TOP_ARRAYS:
        add(f"{arr}[]", ARRAYS[arr])
    return "\n".join(rows)
