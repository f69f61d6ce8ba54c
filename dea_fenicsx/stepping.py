"""Step-control policy shared by every solver of the project (no mechanics in here).

A stage that can cut its step no further is classified from Bergan's current stiffness
parameter of the electrostatic load (linear in :math:`\\Phi^2`),
:math:`S_k = (\\Delta\\Phi^2_k / \\|\\Delta q_k\\|) / (\\Delta\\Phi^2_1 / \\|\\Delta q_1\\|)`:
:math:`S \\to 0` at a limit point, where the response per load increment blows up along
the critical mode.  The FEniCSx solver and the reference solver both use it, so that
they report the same status for the same physics.
"""

from __future__ import annotations

STATUS_OK = "converged"
STATUS_EMI = "electromechanical_instability"
STATUS_DIVERGED = "diverged"
INSTABILITY_RATIO = 0.05


def classify_stop(rising: bool, stiffness: list[float], v_last: float, s: float, ds_min: float,
                  instability_ratio: float = INSTABILITY_RATIO) -> tuple[str, str, float | None]:
    """(status, message, S_last) of a stage that stopped at pseudo-time ``s``.

    ``stiffness`` holds :math:`\\Delta\\Phi^2/\\|\\Delta q\\|` of the accepted steps; with a
    rising voltage and :math:`S_{last} <` ``instability_ratio`` the stop is an
    electromechanical instability, otherwise a divergence.
    """
    ratio = None
    if rising and len(stiffness) >= 2:
        ratio = stiffness[-1] / stiffness[0]
        if ratio < instability_ratio:
            return (STATUS_EMI, f"electromechanical instability (limit point) above "
                    f"{v_last:.6g} V: the current stiffness parameter fell to {ratio:.2e}", ratio)
    return (STATUS_DIVERGED, f"Newton failed to converge beyond s = {s:.6g} "
            f"(voltage {v_last:.6g} V) with steps down to {ds_min:.2e}", ratio)
