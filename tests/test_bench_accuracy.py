"""The 3D solid of demos/bench_accuracy.py against the ANCF plate on the same mesh."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "demos"))
import bench_accuracy  # noqa: E402


def test_solid_agrees_with_the_plate_on_a_coarse_mesh():
    """Planar DEA on 8x8 elements: the Q2 hexahedral solid (two layers) and the ANCF plate
    model the same film with the same energy, so their u_X(O) agree to the plate's
    modelling and discretisation error (measured 1.0 %, 0.4803 against 0.4852 mm; 3 %
    allowed), and the actuation is of the expected size (the 80x80 ANCF value is
    0.487 mm).  (On 4x4 the solid, 0.424 mm, and the plate of thickness_strain = 'linear',
    0.417 mm, agreed to 1.7 % while both were too stiff; the default 'enhanced' plate
    gives 0.457 mm there, closer to the converged value: docs/model.md.)"""
    u_solid, _, n_solid, _ = bench_accuracy.solid_run(8, log=lambda _m: None)
    u_plate, _, _, _ = bench_accuracy.plate_run(8, {"variant": "ancf"})
    assert n_solid == 3 * 17 * 17 * 5
    assert u_plate == pytest.approx(0.485e-3, rel=0.01)
    assert u_solid == pytest.approx(u_plate, rel=0.03)
