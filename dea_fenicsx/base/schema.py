"""The scene schema: every key of a scene file, its type, unit, default and meaning.

:data:`SECTIONS` (the ``[section]`` tables) and :data:`ARRAYS` (the ``[[array]]`` tables)
list the :class:`Key` of each; the checks of single values (positive, pairs, ranges, names)
and the limits (:data:`MAX_STEPS`, ...) are attached to them.  The schema is the single
source of the documentation: :func:`key_table` is what ``dea-fenicsx keys`` prints and the
key table of docs/scene-keys.md.  Filling and validating a scene: ``base.scene``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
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
    ok = isinstance(v, list) and len(v) == 2 and all(
        isinstance(a, int) and not isinstance(a, bool) and a > 0 for a in v)
    return None if ok else "a list of 2 positive integers"


def _int_range(lo, hi=None):
    """Check of an integer key: ``lo <= v`` (and ``v <= hi``)."""
    def check(v):
        if v >= lo and (hi is None or v <= hi):
            return None
        return f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"
    return check


def _is_number(a) -> bool:
    return isinstance(a, (int, float)) and not isinstance(a, bool)


def _numbers(v):
    return None if all(_is_number(a) for a in v) else "a list of numbers"


def _increasing(v):
    if not all(_is_number(a) for a in v):
        return "a list of numbers"
    bad = next((i for i in range(1, len(v)) if not v[i] > v[i - 1]), None)
    return None if bad is None else (f"strictly increasing times (entry {bad}, {v[bad]}, is not "
                                     f"after entry {bad - 1}, {v[bad - 1]})")


def _integers(v):
    return None if all(isinstance(a, int) and not isinstance(a, bool) for a in v) \
        else "a list of integers"


def _strings(v):
    return None if all(isinstance(a, str) for a in v) else "a list of strings"


_NAME_RULE = ("a file-name-safe name: 1 to 100 ASCII letters, digits, '-', '_' or '.', "
              "not starting with '.'")
_NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}")


def _file_name(v):
    return None if _NAME_RE.fullmatch(v) else _NAME_RULE


MAX_STEPS = 100_000
"""Largest initial number of load, voltage or prestretch steps."""
MAX_CUTS = 50
"""Largest number of consecutive step halvings (2^-50 ~ 1e-15 of a step)."""
MAX_TIME_STEPS = 1_000_000
"""Largest number of time steps (t_end - t_start) / dt of a dynamic analysis."""
STRETCH_RANGE = (0.1, 20.0)
"""Admissible equibiaxial prestretch (lower bound excluded): beyond any elastomer film."""
MIN_SPACING_RATIO = 1e-6
"""Smallest structured-grid spacing, as a fraction of the uniform spacing side / divisions."""


SECTIONS: dict[str, list[Key]] = {
    "scene": [
        Key("name", (str,), REQUIRED, "-",
            "Scene name, used in result files and as the default output directory "
            "results/<name>: 1 to 100 ASCII letters, digits, '-', '_' or '.', not starting "
            "with '.' (no '/', '\\', spaces; not '.' or '..').", check=_file_name),
        Key("description", (str,), "", "-", "Free text."),
        Key("analysis", (str,), "static", "-",
            "What to run: a static analysis, the static electrode optimization "
            "([optimization], [levelset]), a dynamic analysis ([dynamics]), or the dynamic "
            "electrode optimization by equivalent static loads ([esl]).",
            choices=("static", "optimize", "dynamic", "optimize_dynamic")),
    ],
    "geometry": [
        Key("type", (str,), "rectangle", "-",
            "Design domain: a generated rectangle, a gmsh mesh file, or a gmsh disc "
            "('center', 'radius', 'element_size'; bc where = 'boundary' is its rim).",
            choices=("rectangle", "mesh_file", "disc")),
        Key("lower", (list,), [0.0, 0.0], "m", "Rectangle: lower-left corner (x, y).", check=_pair),
        Key("size", (list,), [1.0, 1.0], "m", "Rectangle: side lengths (Lx, Ly).", check=_pos_pair),
        Key("mesh", (str,), "structured", "-",
            "Rectangle: structured grid or unstructured gmsh mesh.",
            choices=("structured", "gmsh")),
        Key("divisions", (list,), [10, 10], "-",
            "Structured: cells along x and y (the size of the problem is estimated from them "
            "at validation and refused if it cannot fit in the available memory).",
            check=_int_pair),
        Key("grading", (list,), [1.0, 1.0], "-",
            "Structured: exponent g of the node map s -> s^g per direction (1 = uniform); "
            "the smallest resulting spacing must be at least 1e-6 of the uniform one "
            "(size / divisions).", check=_pos_pair),
        Key("distortion", _num, 0.0, "-",
            "Structured: random interior node shift as a fraction of the spacing, in "
            "[0, 0.25) (every cell then stays convex).",
            check=lambda v: None if 0 <= v < 0.25 else "a number in [0, 0.25)"),
        Key("seed", (int,), 0, "-", "Random seed of the distortion and of gmsh."),
        Key("element_size", _num, 0.1, "m",
            "gmsh: target element size (below the domain's sides; the problem size is "
            "estimated from it at validation).", check=_positive),
        Key("cell_type", (str,), "quadrilateral", "-", "Cell shape.",
            choices=("quadrilateral", "triangle")),
        Key("file", (str,), "", "-",
            "mesh_file: path of a gmsh .msh file, relative to the scene file (or to the "
            "repository's meshes/ folder).  Read at validation: every cell must be "
            "non-degenerate and convex, and no cell may overlap its neighbours (cells "
            "listed clockwise are reordered)."),
        Key("center", (list,), [0.0, 0.0], "m", "Disc: centre (x, y) (a mesh vertex).",
            check=_pair),
        Key("radius", _num, 1.0, "m",
            "Disc: radius (unstructured gmsh mesh of target size element_size, the centre "
            "and interior probes / point loads embedded as vertices).", check=_positive),
    ],
    "plate": [
        Key("variant", (str,), "ancf", "-",
            "Kinematics: the 4-node ANCF plate (quadrilaterals), the Lagrange director plate, "
            "or a membrane (r0 only, plane stress, the thickness stretch condensed, no "
            "bending stiffness; static and 'optimize' analyses; docs/model.md).",
            choices=("ancf", "lagrange", "membrane")),
        Key("degree", (int,), 2, "-",
            "Lagrange variant: order of r0 (d has order - 1); membrane: order of r0.",
            check=lambda v: None if 2 <= v <= 4 else "an integer in [2, 4]"),
        Key("subspace", (str,), "auto", "-",
            "Unknowns solved for: 'auto' = the in-plane subspace if the scene is planar "
            "(in-plane loads, no out-of-plane prescribed displacement, no mechanism: the "
            "out-of-plane coordinates then stay 0 by symmetry and are held there, with the "
            "same answers as the full plate), else all; 'full' = always all; 'in_plane' = "
            "the subspace, refused for a non-planar scene.  The choice is logged and written "
            "to results.json (solver.subspace).",
            choices=("auto", "full", "in_plane")),
        Key("thickness", _num, REQUIRED, "m",
            "Thickness H of the reference (unstretched, unless prestretch.mode = "
            "'reference') film.",
            check=_positive),
        Key("quadrature_degree", (int,), 5, "-",
            "In-plane quadrature degree of every form (5 = 3x3 Gauss points on quads).",
            check=lambda v: None if 1 <= v <= 12 else "an integer in [1, 12]"),
        Key("thickness_points", (int,), 2, "-", "Gauss points through the thickness.",
            check=lambda v: None if 1 <= v <= 5 else "an integer in [1, 5]"),
        Key("thickness_strain", (str,), "enhanced", "-",
            "Transverse normal strain of the ancf and lagrange plates: 'enhanced' = the "
            "thickness stretch (1 + beta + z alpha) d, alpha and beta condensed at each "
            "in-plane point (beta, stabilized by mu beta^2 / 2, keeps the plane-stress "
            "condition pointwise: no pressure pollution at large bulk ratios); 'linear' = "
            "(1 + z alpha) d, alpha only (EAS of the 7-parameter shell: free of Poisson "
            "thickness locking in bending; the ANCF plate shows a spurious out-of-plane "
            "mode at large bulk ratios); 'constant' = the director alone (bends 11 % too "
            "stiff at nu = 0.3, 46 % at nu = 0.4995).  The membrane ignores it "
            "(docs/model.md).", choices=("enhanced", "linear", "constant")),
    ],
    "material": [
        Key("law", (str,), "logJ", "-",
            "Compressibility: 'logJ' (mu/2(I1-3) - mu lnJ + lam/2 ln^2 J) or 'penalty' "
            "(mu/2(J^-2/3 I1 - 3) + kappa/2 (J-1)^2), or 'incompressible' (mu/2(I1-3) with "
            "J = 1 exactly: membrane only).", choices=("logJ", "penalty", "incompressible")),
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
        Key("stretch", _num, 1.0, "-",
            "Equibiaxial prestretch lambda_p, in (0.1, 20].",
            check=lambda v: None if STRETCH_RANGE[0] < v <= STRETCH_RANGE[1]
            else f"a stretch in ({STRETCH_RANGE[0]}, {STRETCH_RANGE[1]}]"),
        Key("mode", (str,), "none", "-",
            "'stage': the film is stretched explicitly from its unstretched state (mesh given "
            "in frame coordinates, reference = mesh / lambda_p); 'reference': the stretched "
            "film is a stress-free reference (thickness H / lambda_p^2); 'none'.",
            choices=("none", "stage", "reference")),
        Key("steps", (int,), 1, "-",
            f"Load steps of the prestretch stage (it is homogeneous), 1 to {MAX_STEPS}.",
            check=_int_range(1, MAX_STEPS)),
    ],
    "electrode": [
        Key("type", (str,), "full", "-",
            "'full' (electrode everywhere), 'shapes' (union/difference of shapes), "
            "'expression' (level set phi(x, y) > 0 inside) or 'sharp' (the level set of "
            "'design', or else 'expression', on a mesh conforming to its outline, with a "
            "cell-wise 0/1 indicator; docs/device.md).",
            choices=("full", "shapes", "expression", "sharp")),
        Key("expression", (str,), "", "m", "Level set in x, y [m] (type = 'expression')."),
        Key("heaviside_width", _num, -1.0, "m",
            "Half-width Delta of the smoothed Heaviside; -1 = 1.5 x the mean element size."),
        Key("heaviside_floor", _num, 0.0, "-", "alpha_H: indicator value outside the electrode.",
            check=lambda v: None if 0 <= v < 1 else "a number in [0, 1)"),
        Key("design", (str,), "", "-",
            "type = 'sharp': a design.npz of an optimization (path relative to the scene "
            "file); '' = the level set of 'expression'."),
        Key("sharp_element_size", _num, -1.0, "m",
            "type = 'sharp': element size h of the conforming quadrilateral mesh (gmsh); "
            "-1 = the geometry's (element_size, or the structured spacing).",
            check=lambda v: None if v > 0 or v == -1 else "a positive number or -1"),
    ],
    "voltage": [
        Key("value", _num, 0.0, "V", "Final voltage Phi across the film (ramped from 0)."),
        Key("steps", (int,), 10, "-",
            f"Initial number of voltage steps (cut on divergence), 1 to {MAX_STEPS}.",
            check=_int_range(1, MAX_STEPS)),
        Key("program", (str,), "ramp", "-",
            "Dynamics: Phi(t) = value ('constant'), value * min(t/ramp_time, 1) ('ramp'), "
            "offset + value sin(2 pi frequency t) ('sine'), or interpolated ('table').",
            choices=("constant", "ramp", "sine", "table")),
        Key("frequency", _num, 1.0, "Hz", "Dynamics: frequency of the sine.", check=_positive),
        Key("offset", _num, 0.0, "V", "Dynamics: offset of the sine."),
        Key("ramp_time", _num, 1.0, "s", "Dynamics: duration of the ramp.", check=_positive),
        Key("table_time", (list,), [], "s",
            "Dynamics: times of the table (strictly increasing).", check=_increasing),
        Key("table_value", (list,), [], "V", "Dynamics: voltages of the table.",
            check=_numbers),
    ],
    "dynamics": [
        Key("t_start", _num, 0.0, "s",
            "Start of the analysis: its initial state is the static equilibrium at t_start "
            "(with a mechanism: the quasi-static state and velocity of the moving mechanism).",
            check=_nonneg),
        Key("t_end", _num, 1.0, "s", "End time of the analysis.", check=_positive),
        Key("dt", _num, 0.1, "s",
            "Time step (and output interval); cut on divergence.  At most "
            f"{MAX_TIME_STEPS} steps (t_end - t_start) / dt.", check=_positive),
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
        Key("max_cuts", (int,), 6, "-", f"Halvings of a failing time step, 0 to {MAX_CUTS}.",
            check=_int_range(0, MAX_CUTS)),
    ],
    "esl": [
        Key("steps", (list,), [], "-",
            "Output steps (indices, 0 = t = 0) used as ESL load cases; [] = all but t = 0.",
            check=_integers),
        Key("weights", (str,), "uniform", "-",
            "Time-step weights: uniform, given (values), whitening (regularized whitening "
            "values), response (|J_i|), response_linear (linear whitenization of |J_i|).",
            choices=("uniform", "given", "whitening", "response", "response_linear")),
        Key("values", (list,), [], "-", "Weights or whitening values, one per ESL step.",
            check=_numbers),
        Key("inner_iterations", (int,), 10, "-",
            "Static optimization iterations per outer cycle, 1 to 10000.",
            check=_int_range(1, 10_000)),
        Key("max_outer", (int,), 10, "-",
            "Outer cycles (dynamic analysis + ESL + inner loop), 1 to 10000.",
            check=_int_range(1, 10_000)),
        Key("design_tolerance", _num, 1e-3, "-",
            "Stop when the electrode indicator changes on less than this fraction of the film "
            "between outer cycles (mean |H_s new - H_s old| over the vertices).",
            check=_positive),
        Key("refine", (int,), 0, "-",
            "Hamilton-Jacobi iterations with the true dynamic gradient (the discrete adjoint "
            "of the time integrator) after the ESL loop, 0 to 1000; the best feasible design "
            "is kept (optimization.method = hamilton_jacobi).", check=_int_range(0, 1000)),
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
        Key("steps", (int,), 10, "-",
            f"Initial number of mechanical load steps, 1 to {MAX_STEPS}.",
            check=_int_range(1, MAX_STEPS)),
    ],
    "solver": [
        Key("rtol", _num, 1e-12, "-", "Newton relative residual tolerance.", check=_positive),
        Key("atol", _num, -1.0, "N",
            "Newton absolute tolerance; -1 = 1e-13 max(mu, bulk) H L (L the domain size)."),
        Key("max_iterations", (int,), 25, "-", "Newton iterations per step, 1 to 1000.",
            check=_int_range(1, 1000)),
        Key("linesearch", (str,), "basic", "-", "SNES line search.",
            choices=("basic", "bt", "l2", "cp")),
        Key("max_cuts", (int,), 14, "-",
            f"Consecutive step halvings before the stage stops, 0 to {MAX_CUTS}.",
            check=_int_range(0, MAX_CUTS)),
        Key("newton", (str,), "reuse", "-",
            "Newton's linear solves: 'reuse' = GMRES on the current tangent (matrix-free) "
            "preconditioned by a kept MUMPS factorization, factorized anew when the "
            "Krylov cost of a problem exceeds the running average of its cycle (load "
            "steps, designs, ESL cases, time steps; the mechanism always uses 'full'); "
            "'full' = a factorization per Newton iteration (PETSc SNES).",
            choices=("reuse", "full")),
        Key("blr_tolerance", _num, 0.0, "-",
            "MUMPS block low-rank (BLR) compression of the kept factorization "
            "(solver.newton = 'reuse' only; the full Newton's SNES factorizations stay "
            "exact): the dropping tolerance CNTL(7) with ICNTL(35) = 2; 0 = off (full "
            "rank). The compressed factorization only preconditions GMRES on the exact "
            "(matrix-free) tangent, so the converged state is that of the exact tangent to "
            "the Newton tolerance; the inertia of the acceptance test is that of the "
            "compressed factor, the same as the exact one unless an eigenvalue lies within "
            "about tolerance x ||K|| of zero.", check=_nonneg),
    ],
    "optimization": [
        Key("objective", (str,), "probe_displacement", "-",
            "Displacement of a probe along 'direction', or the distance between two probes.",
            choices=("probe_displacement", "probe_distance")),
        Key("probes", (list,), ["O"], "-", "Probe name(s) of the objective (1 or 2).",
            check=_strings),
        Key("direction", (list,), [1.0, 0.0, 0.0], "-",
            "Direction of the displacement: any non-zero vector, normalised to unit length "
            "at validation.", check=_triple),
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
        Key("max_iterations", (int,), 150, "-", "Optimization iterations, 1 to 100000.",
            check=_int_range(1, 100_000)),
        Key("step", _num, 0.5, "-", "HJ: initial time step tau in units of the knot spacing "
            "(halved on a setback, grown after a success up to max_step).",
            check=_positive),
        Key("step_growth", _num, 1.25, "-",
            "HJ: factor by which the step grows after an iteration that improved the "
            "objective (up to max_step; it is halved after one that made a feasible design "
            "worse); 1 = never grows back.", check=lambda v: None if v >= 1 else ">= 1"),
        Key("max_step", _num, 1.0, "-",
            "HJ: the largest step the growth may reach, in knot spacings: by default 1, "
            "the explicit scheme's CFL limit |V_n| dt <= h_knots for the normalised work "
            "velocity |V_n| <= 1 (the volume multiplier adds to it, and a step that makes "
            "the design worse is halved); -1 = 'step' (no growth beyond the initial step)."),
        Key("volume_step", _num, 0.02, "-",
            "HJ: largest change of the electrode fraction per iteration.", check=_positive),
        Key("mma_move", _num, 0.1, "-", "MMA: move limit (fraction of the variable range).",
            check=_positive),
        Key("tolerance", _num, 1e-4, "-",
            "Stop when the objective changed by less than this (relative) over 'window' "
            "iterations and the volume bound holds.", check=_positive),
        Key("window", (int,), 5, "-", "Iterations of the convergence test, 1 to 100000.",
            check=_int_range(1, 100_000)),
        Key("volume_tolerance", _num, 1e-3, "-", "Allowed excess of the electrode fraction.",
            check=_positive),
        Key("state_tolerance", _num, 1e-6, "-",
            "Relative accuracy eps of the objective that each state solve must reach: it "
            "stops once the dual-weighted residual |lambda^T R| (the last design's adjoint "
            "lambda: a first-order estimate of the objective's error) is below eps |J| and "
            "the residual below 1e5 times the solver's tolerance; 0 = always the solver's "
            "tolerance (solver.newton = 'reuse' only).  The default 1e-6 matches the "
            "adjoint's accuracy: measured on a coarse loop, the objective then within "
            "8.4e-8 and the gradient within 1.4e-6 of the full Newton's, the gradient "
            "error no larger than at 1e-8 (docs/performance.md).", check=_nonneg),
        Key("predictor", (bool,), True, "-",
            "Start each state solve with the first-order change of the state for the "
            "design change, dq = -K^-1 dR/dphi dphi (one back-solve with the kept "
            "factorization; solver.newton = 'reuse' only)."),
    ],
    "levelset": [
        Key("knots", (list,), [20, 20], "-",
            "MQ-RBF knot grid: intervals along x and y (the dense RBF matrices, (knots)^2 "
            "and vertices x knots, are estimated at validation and refused if they cannot "
            "fit in the available memory).", check=_int_pair),
        Key("shape_parameter", _num, -1.0, "m", "MQ shape parameter c; -1 = the knot spacing."),
        Key("initial", (str,), "holes", "-",
            "Initial design: a full electrode with a symmetric array of circular holes, or "
            "the [electrode] shapes.", choices=("holes", "electrode")),
        Key("holes", (list,), [4, 4], "-",
            "Holes along x and y (initial = 'holes'); at most the knot intervals along each "
            "direction (a hole must be resolved by the knot grid).", check=_int_pair),
        Key("hole_radius", _num, 1e-3, "m", "Radius of the initial holes.", check=_positive),
        Key("reinitialize_every", (int,), 0, "iterations",
            "HJ: re-fit the RBF coefficients to the signed distance to the current zero "
            "contour after every this many iterations (keeps phi well scaled: |grad phi| = 1 "
            "at the front, bounded coefficients); 0 = never.", check=_int_range(0)),
        Key("reinitialize_band", (list,), [0.0, 0.0], "-",
            "HJ: re-fit also whenever the mean |grad phi| over the zero contour leaves "
            "[a, b] (checked every iteration); [0, 0] (b <= a) = off.",
            check=lambda v: _pair(v) or (None if min(v) >= 0 else "a list of 2 numbers >= 0")),
        Key("reinitialize_slope", _num, 1.0, "-",
            "HJ: |grad phi| at the front after a re-fit (the target is this times the signed "
            "distance; the smoothed Heaviside's band is then heaviside_width / slope wide).",
            check=_positive),
        Key("rescale_band", (list,), [0.0, 1.0e8], "-",
            "HJ: after every update (and re-fit), if the mean |grad phi| over the zero "
            "contour is outside [a, b], multiply the RBF coefficients by the positive factor "
            "that puts it at the nearer end (phi -> c phi: the zero contour does not move; "
            "the smoothed Heaviside's band stays heaviside_width / b wide or wider); the "
            "default b = 1e8 is above what the default job reaches (1.75e7 in its 58 "
            "iterations) and bounds longer runs; a smaller b costs smoothed objective "
            "(docs/optimization.md); [0, 0] (b <= a) = off.",
            check=lambda v: _pair(v) or (None if min(v) >= 0 else "a list of 2 numbers >= 0")),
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
        Key("export", (list,), [], "-",
            "Device files of the electrode into the result directory: any of 'svg', 'dxf' "
            "(the electrode outline, closed polylines in mm, holes as inner loops) and 'msh' "
            "(the conforming quadrilateral mesh, tagged electrode / passive, in m); "
            "docs/device.md.",
            check=lambda v: None if all(f in ("svg", "dxf", "msh") for f in v)
            else "a list of 'svg', 'dxf', 'msh'"),
    ],
    "connectivity": [
        Key("type", (str,), "none", "-",
            "Electrode connectivity in an optimization: 'none', or 'virtual_conductor' (a "
            "virtual heat conduction through the electrode from the [[terminal]] regions, "
            "T = 0 there, source h_e on the electrode; its temperature p-norm g over the "
            "electrode is bounded by temperature_max: an island far from every terminal "
            "heats up; design.connectivity, docs/optimization.md).  The electrode's "
            "connected components are counted (results.json design.components) whatever "
            "the type.", choices=("none", "virtual_conductor")),
        Key("k_min", _num, 1e-3, "-",
            "Conductivity of the passive film relative to the electrode's: k(h_e) = k_min "
            "+ (1 - k_min) h_e^exponent, in (0, 1).",
            check=lambda v: None if 0 < v < 1 else "a number in (0, 1)"),
        Key("exponent", _num, 3.0, "-",
            "Exponent p of the conductivity interpolation, >= 1: p > 1 makes a gap "
            "narrower than the Heaviside band (grey, 0 < h_e < 1) conduct little, so that "
            "the conductor sees the gaps the component count sees (p = 1 lets an island "
            "within a band's width of the electrode pass as wired).",
            check=lambda v: None if v >= 1 else "a number >= 1"),
        Key("norm", _num, 8.0, "-",
            "Exponent q of the temperature norm g = (int h_e T^q dA / int h_e dA)^(1/q), "
            "in [2, 64] (large q: g tends to the largest temperature on the electrode).",
            check=lambda v: None if 2 <= v <= 64 else "a number in [2, 64]"),
        Key("temperature_max", _num, 2.5, "-",
            "Bound on g / g_full (g_full: the g of the full electrode, h_e = 1, with the same "
            "terminals).", check=_positive),
        Key("penalty", _num, 3.0, "-",
            "Augmented-Lagrangian penalty rho of the bound in the HJ update (the multiplier "
            "mu <- max(0, mu + rho c), c = 1 - temperature_max g_full / g, weights the "
            "normalised shape derivative of g in the normal velocity; MMA treats the bound "
            "as its own constraint).", check=_positive),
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
            "Lagrange: r, r_z).", check=_strings),
        Key("displacement", (list,), [0.0, 0.0, 0.0], "m",
            "Prescribed displacement of r, applied in the load stage.", check=_triple),
    ],
    "load": [
        Key("type", (str,), REQUIRED, "-",
            "'point' force at a vertex, 'edge' traction, 'moment' (conservative, about the "
            "fixed axis of 'moment', at a vertex or along an edge: see 'where'), or "
            "'pressure' (uniform follower pressure on the current mid-surface).",
            choices=("point", "edge", "moment", "pressure")),
        Key("at", (list,), [0.0, 0.0], "m", "Point load: vertex (x, y).", check=_pair),
        Key("edge", (str,), "right", "-", "Edge load: bounding-box edge.",
            choices=("left", "right", "bottom", "top")),
        Key("force", (list,), [0.0, 0.0, 0.0], "N (point) or N/m (edge)",
            "Force vector (fixed direction), reached at the end of the load stage.", check=_triple),
        Key("where", (str,), "edge", "-",
            "Moment: at the vertex 'at' (ANCF only) or distributed along the edge 'edge'.",
            choices=("edge", "point")),
        Key("moment", (list,), [0.0, 0.0, 0.0], "N m (point) or N m/m (edge)",
            "Moment vector M, reached at the end of the load stage: potential -|M| theta, "
            "theta the (unwrapped, multi-turn) rotation of the director frame about the "
            "fixed axis M/|M| (docs/model.md, Loads).  Static analyses, ANCF or Lagrange "
            "plate.", check=_triple),
        Key("pressure", _num, 0.0, "Pa",
            "Pressure: uniform follower pressure p on the current mid-surface (towards +z "
            "on the flat film), reached at the end of the load stage; potential -p V, V the "
            "volume enclosed with the reference plane.  The whole boundary must be held "
            "(clamped or pinned).  Static analyses."),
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
    "terminal": [
        Key("name", (str,), "", "-",
            "Terminal name (the log and results.json); '' = terminal<i>."),
        Key("type", (str,), REQUIRED, "-",
            "Where the electrode is wired: an 'edge' of the domain's bounding box (a "
            "segment of it with 'range') or a small circular 'patch' (center, radius).  "
            "It must hold at least one mesh vertex.", choices=("edge", "patch")),
        Key("edge", (str,), "left", "-", "Edge terminal: the bounding-box edge.",
            choices=("left", "right", "bottom", "top")),
        Key("range", (list,), [], "m",
            "Edge terminal: [from, to] along the edge (x for bottom/top, y for left/right), "
            "from < to; [] = the whole edge.",
            check=lambda v: None if v == [] or _pair(v) is None
            else "[] or a list of 2 numbers"),
        Key("center", (list,), [0.0, 0.0], "m", "Patch terminal: centre (x, y).", check=_pair),
        Key("radius", _num, 0.0, "m", "Patch terminal: radius (> 0).", check=_positive),
    ],
}
# Where the arrays of tables live: top-level [[bc]], [[load]], [[probe]], [[terminal]],
# [[electrode.shape]].
_TOP_ARRAYS = ("bc", "load", "probe", "terminal")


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
