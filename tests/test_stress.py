"""The stress suite (``face/stress.py``, ``dea-fenicsx stress``): a coarse subset of its
cells, one or two per swept dimension, each a correct answer (a closed form met) or a
clean stop; and the judge itself, which must be able to fail."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dea_fenicsx.face import stress

ROOT = Path(__file__).resolve().parents[1]


def _cell(dimension: str, label: str) -> stress.Cell:
    full = {(c.dimension, c.label): c for c in stress.cells(full=True)}
    return full[(dimension, label)]


# one or two cells per dimension: closed forms where there is one
SUBSET = [
    ("steps", "1"),  # one step of 30 kV over a limit point at 12.45 kV
    ("bulk", "penalty 1e+05"),
    ("bulk", "logJ 1e+01"),
    ("mesh", "distortion 0.3"),  # beyond the scene key's range: a mesh file
    ("mesh", "aspect 1:50"),
    ("thickness", "H/L 1e-04"),  # full unknowns, bending 1e-8 of membrane stiffness
    ("prestretch", "6"),
    ("dynamics", "dt 1e-05 rho 1"),
    ("design", "seed 0"),
]


@pytest.mark.parametrize(("dimension", "label"), SUBSET)
def test_cell_is_correct_or_clean(dimension, label):
    cell = _cell(dimension, label)
    r = stress.run_cell(cell, timeout=120.0)
    assert r.verdict in ("correct", "clean"), (r.status, r.reason)
    if cell.expect:
        assert r.verdict == "correct"
    assert r.status in ("converged", "electromechanical_instability", "diverged")
    assert r.min_J is not None and r.min_J > 0
    for v in (r.min_J, r.seconds) + ((r.residual,) if r.residual is not None else ()):
        assert math.isfinite(v)
    if dimension != "dynamics":
        assert r.negative_pivots == r.expected_pivots == 0
        assert r.residual <= stress.RESIDUAL_TOL
    else:
        assert r.residual is not None and r.residual <= stress.RESIDUAL_TOL


def test_closed_forms():
    """The references: the dead-loaded film's limit point (12446.068 V, as in
    tests/test_stability.py), and the free membrane's homogeneous peak, which tends to the
    incompressible 0.687365 H sqrt(mu/eps) at lambda = 2^(1/3) as the bulk ratio grows, for
    both laws."""
    assert stress.film_limit_voltage() == pytest.approx(12446.068, abs=1e-2)
    scale = np.sqrt(stress.MU / stress.EPS)
    for law in ("logJ", "penalty"):
        lam, e = stress.homogeneous_peak(law, stress.MU, 1e5 * stress.MU, stress.EPS)
        assert e / scale == pytest.approx(0.687365, abs=2e-5)
        assert lam == pytest.approx(2 ** (1 / 3), abs=1e-3)
        # the incompressible curve e^2 eps/mu = l^-2 - l^-8 on the stable branch
        lam = stress.homogeneous_stretch(law, stress.MU, 1e5 * stress.MU, stress.EPS,
                                         0.5 * scale)
        assert (lam**-2 - lam**-8) == pytest.approx(0.25, rel=1e-4)


def test_the_judge_can_fail(tmp_path):
    """A wrong closed form is a FAIL naming it; a cell stopped by its timeout is a FAIL
    (not a hang) and leaves the next cell unaffected; the table and the heat map are
    written."""
    raw, exp = stress.membrane("penalty", 1e3)
    wrong = stress.run_cell(stress.Cell("bulk", "wrong", raw, {**exp, "stretch": 1.2}))
    assert wrong.verdict == "FAIL" and "closed form" in wrong.reason
    slow = stress.run_cell(stress.Cell("steps", "slow", stress.film(200)), timeout=0.05)
    assert slow.verdict == "FAIL" and slow.status == "timeout", slow
    again = stress.run_cell(stress.Cell("bulk", "ok", raw, exp))
    assert again.verdict == "correct", again.reason
    csv_path, md_path = stress.write_table([wrong, slow, again], tmp_path)
    assert csv_path.read_text().count("\n") == 4 and "| FAIL |" in md_path.read_text()
    assert stress.heatmap([wrong, slow, again], tmp_path / "h.png").stat().st_size > 1000


def test_distortion_beyond_the_key_range_is_a_checked_mesh():
    """geometry.distortion stays < 0.25 (convex by construction); 0.3 and 0.4 are
    generated, checked convex and run as mesh files (the cells above)."""
    from dea_fenicsx.base import scene
    from dea_fenicsx.base.mesh import cells_are_convex_ccw

    raw, _ = stress.membrane(geometry={"divisions": [4, 4], "distortion": 0.3})
    with pytest.raises(scene.SceneError, match="distortion"):
        scene.validate(raw)
    for d in (0.3, 0.4):
        m = stress.distorted_mesh(d, 4, seed=1)
        assert cells_are_convex_ccw(m.points, m.cells)


def test_stress_main_only_and_bad_arguments(tmp_path, capsys):
    """The command's library function: --only picks a dimension and writes exactly the
    three files; an unknown dimension or a non-positive timeout is exit 2, nothing
    written."""
    from argparse import Namespace

    out = tmp_path / "s"

    def args(**kw):
        return Namespace(**{"full": False, "only": None, "out": str(out), "timeout": 120.0,
                            "quiet": True, **kw})

    assert stress.main(args(only=["nonsense"])) == 2
    assert "unknown dimension" in capsys.readouterr().err
    assert stress.main(args(only=["design"], timeout=0.0)) == 2
    assert not out.exists()
    assert stress.main(args(only=["design"])) == 0
    assert sorted(p.name for p in out.iterdir()) == ["stress.csv", "stress.md", "stress.png"]
    rows = (out / "stress.csv").read_text().splitlines()
    assert len(rows) == 4 and all(",clean," in r for r in rows[1:])
    assert "3 clean, 0 FAIL" in capsys.readouterr().out


def test_ancf_planar_dea_at_bulk_ratio_1e5_reaches_5kV_like_lagrange():
    """The prestretched planar DEA (177 kPa of tension, Maxwell stress 4.7 kPa at 2.66 kV)
    has no physical instability below 5 kV; the Lagrange plate reaches it at kappa/mu =
    1e5.  The ANCF plate of plate.thickness_strain = 'linear' stopped at 2657 V (the
    reference solver too): the polluted pointwise pressure of its bilinear director (a
    spurious out-of-plane mode, docs/stability.md); the default 'enhanced' plate reaches
    5 kV."""
    raw = stress.planar_dea(2.0)
    raw["material"].update(law="logJ", bulk_ratio=1e5)
    r = stress.run_cell(stress.Cell("bulk", "ancf", raw))
    assert r.verdict == "clean" and r.status == "converged", r.reason


def test_cli_stress_interrupted_keeps_the_cells_done(tmp_path):
    """SIGINT during the suite: the cell under way stops at its next safe point, the
    table and the heat map of the cells done are written, exit 130, no traceback."""
    import signal
    import time

    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-u", "-m", "dea_fenicsx.face.cli", "stress",
                             "--only", "steps", "--full", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    first = proc.stdout.readline()  # the first cell is done
    assert first.startswith("[1/"), first + proc.stderr.read()
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr and "interrupted by SIGINT" in stderr
    rows = (out / "stress.csv").read_text().splitlines()
    assert 2 <= len(rows) < 14 and (out / "stress.png").exists()
