"""The 3D solid of demos/bench_accuracy.py against the ANCF plate on the same mesh."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "demos"))
import bench_accuracy  # noqa: E402


def test_solid_agrees_with_the_plate_on_a_coarse_mesh():
    """Planar DEA on 4x4 elements: the Q2 hexahedral solid (two layers) and the ANCF plate
    model the same film with the same energy, so their u_X(O) agree to the plate's
    modelling and discretisation error (measured 1.7 %; 3 % allowed), and the actuation
    is of the expected size (0.4 mm: the 80x80 ANCF value is 0.487 mm)."""
    u_solid, _, n_solid, _ = bench_accuracy.solid_run(4, log=lambda _m: None)
    u_plate, _, _, _ = bench_accuracy.plate_run(4, {"variant": "ancf"})
    assert n_solid == 3 * 9 * 9 * 5
    assert u_plate == pytest.approx(0.417e-3, rel=0.01)
    assert u_solid == pytest.approx(u_plate, rel=0.03)
