# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # The membrane kinematics: plane stress with a condensed thickness stretch
#
# This demo illustrates how to:
#
# - choose `plate.variant = "membrane"` in a scene, for in-plane actuation only,
# - check it against the closed form of an ideal (incompressible) dielectric elastomer,
# - compare it with the ANCF plate on the planar DEA, and read which unknowns were solved
#   for (the in-plane subspace of a planar scene).
#
# ## The model
#
# The membrane carries only the mid-surface $r_0$ (vector Q2 here).  With
# $a_\alpha = \partial_\alpha r_0$, the area stretch $j = |a_1\times a_2|$ and the unit
# normal $n$, the deformation gradient is $F = [a_1, a_2, \lambda_3 n]$, so
# $I_1 = \operatorname{tr} a + \lambda_3^2$ and $J = \lambda_3 j$; the electrostatic
# enthalpy is $-\frac{\varepsilon}{2}(\Phi/H)^2 j/\lambda_3$.  The faces are free, so the
# thickness stretch follows from plane stress, $\partial\Omega/\partial\lambda_3 = 0$:
#
# * incompressible (`material.law = "incompressible"`): $\lambda_3 = 1/j$;
# * logJ / penalty: the root of that scalar equation, by three Newton steps in
#   $s = \ln\lambda_3$ unrolled in UFL from $s_0 = -\ln j$ (each squares the error, which
#   starts at O(stress / bulk modulus)), so the energy is one UFL expression and the
#   residual and tangent are its `ufl.derivative`.
#
# Equibiaxially, $a = \lambda^2 I$, the incompressible membrane's enthalpy is
# $\frac{\mu}{2}(2\lambda^2 + \lambda^{-4} - 3) - \frac{\varepsilon}{2}(\Phi/H)^2\lambda^4$,
# stationary on $\bar e^2 = \lambda^{-2} - \lambda^{-8}$ ($\bar e = (\Phi/H)
# \sqrt{\varepsilon/\mu}$), with the pull-in at $\bar e_c = 0.6874$.

# +
import argparse
import tomllib
from pathlib import Path

import dolfinx_solver  # noqa: F401

import numpy as np

from dea_fenicsx.base import scene
from dea_fenicsx.face import figures
from dea_fenicsx.solve import problem

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="out_demo_membrane")
args, _ = parser.parse_known_args()

here = Path(__file__).resolve().parent
raw = tomllib.loads((here / "scenes/equibiaxial.toml").read_text())
raw["plate"].update(variant="membrane", degree=2)
raw["material"]["law"] = "incompressible"
raw["output"] = {"figures": [], "fields": False}
mu, H = raw["material"]["shear_modulus"], raw["plate"]["thickness"]
eps = raw["material"]["relative_permittivity"] * scene.EPS0
phi_scale = H * np.sqrt(mu / eps)  # V: ebar = Phi / phi_scale
a = raw["geometry"]["size"][0]
# -

# ## The actuation curve: exact up to round-off
#
# Ramp to $\bar e = 0.68$ in 10 steps; the corner of the quarter gives
# $\lambda = 1 + u_x/a$.  Unlike the compressible plate (which follows the curve to
# $O(\mu/\kappa)$), the incompressible membrane lies *on* it.

raw["voltage"].update(value=0.68 * phi_scale, steps=10)
setup = problem.build(scene.validate(raw))
out = problem.solve(setup)
ebar = np.array(out.history["voltage"]) / phi_scale
lam = 1 + np.array(out.history["probes"]["corner"])[:, 0] / a
closed = np.sqrt(lam**-2 - lam**-8)
for e, lam_e, c in zip(ebar, lam, closed, strict=True):
    print(f"ebar = {e:.4f}  lambda = {lam_e:.9f}  closed form ebar(lambda) = {c:.9f}")
print("solved on the", setup.space.subspace, "subspace (the scene is planar)")
assert np.abs(closed - ebar).max() < 1e-11

# ## Pull-in
#
# Above $\bar e_c$ there is no equilibrium: the voltage stage stops at the limit point
# with the status `electromechanical_instability` and the last converged voltage.

raw["voltage"].update(value=0.70 * phi_scale, steps=6)
above = problem.solve(problem.build(scene.validate(raw)))
e_last = above.stage_results[-1].steps[-1].voltage / phi_scale
print(above.status, "-", above.message)
print(f"last converged ebar = {e_last:.5f} (closed-form pull-in 0.68737)")
assert above.status == "electromechanical_instability" and 0.6866 < e_last < 0.68737

# ## The planar DEA: membrane vs ANCF plate
#
# `scenes/planar_dea_membrane.toml` is `planar_dea.toml` with the membrane (logJ bulk law,
# $\lambda/\mu = 1000$, thickness stretch condensed with the electrostatic term).  On the
# same coarse 10 x 10 mesh the two kinematics agree to discretization level (docs/model.md
# lists finer meshes: 0.1 % at O).

probes = {}
for name in ("planar_dea", "planar_dea_membrane"):
    dea = tomllib.loads((here / f"scenes/{name}.toml").read_text())
    dea["geometry"]["divisions"] = [10, 10]
    dea["output"] = {"figures": [], "fields": False}
    res = problem.solve(problem.build(scene.validate(dea)))
    assert res.status == "converged", res.message
    probes[name] = np.array(res.probes["O"]["displacement"])
    print(f"{name:22s} u_O = {probes[name]}")
diff = np.linalg.norm(probes["planar_dea"] - probes["planar_dea_membrane"])
print(f"relative difference at O: {diff / np.linalg.norm(probes['planar_dea']):.2%}")
assert diff < 2e-2 * np.linalg.norm(probes["planar_dea"])

# A plot of the curve with the membrane's points on it.

lam_c = np.linspace(1.0, 1.6, 200)
path = figures.line_plot(Path(args.out) / "actuation_membrane.png",
                         [("closed form (incompressible)", np.sqrt(lam_c**-2 - lam_c**-8), lam_c),
                          ("membrane, incompressible, Q2", ebar, lam)],
                         xlabel="nominal field (Phi/H) sqrt(eps/mu)", ylabel="stretch lambda",
                         title="Equibiaxial actuation: the membrane")
print("wrote", path)
