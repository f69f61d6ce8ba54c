"""The dea-fenicsx command: results on disk, exit codes, no partial output, no NaN, and a
run does only what its scene asks for (no pyvista without figures; cached forms)."""

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent


def _write_scene(path: Path, raw: dict) -> Path:
    def val(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = []
    for sec, table in raw.items():
        if isinstance(table, list):
            for item in table:
                lines.append(f"[[{sec}]]")
                lines += [f"{k} = {val(v)}" for k, v in item.items()]
        else:
            lines.append(f"[{sec}]")
            lines += [f"{k} = {val(v)}" for k, v in table.items() if not isinstance(v, list)
                      or not v or not isinstance(v[0], dict)]
            for k, v in table.items():
                if isinstance(v, list) and v and isinstance(v[0], dict):
                    for item in v:
                        lines.append(f"[[{sec}.{k}]]")
                        lines += [f"{kk} = {val(vv)}" for kk, vv in item.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def cli(*args, env=None, code=None):
    proc = subprocess.run([sys.executable, "-m", "dea_fenicsx.face.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600,
                          env={**os.environ, "CI": "true", **(env or {})})
    if code is not None:
        assert proc.returncode == code, proc.stdout + proc.stderr
    return proc


def mpi_cli(*args, code=None):
    """``dea-fenicsx`` on 2 MPI ranks (the venv's mpiexec)."""
    mpiexec = Path(sys.executable).parent / "mpiexec"
    proc = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-m", "dea_fenicsx.face.cli",
                           *map(str, args)], capture_output=True, text=True, cwd=ROOT,
                          timeout=600, env={**os.environ, "CI": "true"})
    if code is not None:
        assert proc.returncode == code, proc.stdout + proc.stderr
    return proc


def _strict_json(path: Path) -> dict:
    def reject(c):
        raise ValueError(f"non-finite number {c} in {path}")
    return json.loads(path.read_text(), parse_constant=reject)


@pytest.fixture
def cantilever(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/cantilever.toml").read_text())
    raw["geometry"]["divisions"] = [8, 1]
    raw["output"] = {"figures": [], "fields": True}
    return _write_scene(tmp_path / "cantilever.toml", raw)


def test_run_writes_results_fields_and_vtx(cantilever, tmp_path):
    out = tmp_path / "res"
    cli("run", cantilever, "--out", out, code=0)
    res = _strict_json(out / "results.json")
    assert res["format"] == "dea-fenicsx-result" and res["version"] == 1
    assert res["status"] == "converged"
    assert len(res["history"]["s"]) == res["steps"] == 10
    assert res["newton_iterations"] > 10
    assert res["probes"]["tip"]["displacement"][2] > 5.0
    assert {"elastic", "electric", "external", "total"} <= set(res["energies"])
    assert (out / "fields.npz").is_file() and (out / "fields.bp").is_dir()
    assert not list(tmp_path.glob(".res.partial-*"))


def test_second_run_compiles_nothing(cantilever, tmp_path):
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    cli("run", cantilever, "--out", tmp_path / "a", env=env, code=0)
    files = sorted((tmp_path / "cache").rglob("*"))
    assert any(f.suffix == ".so" for f in files)
    cli("run", cantilever, "--out", tmp_path / "b", env=env, code=0)
    assert sorted((tmp_path / "cache").rglob("*")) == files
    first = _strict_json(tmp_path / "a/results.json")["timings"]["forms"]
    second = _strict_json(tmp_path / "b/results.json")["timings"]["forms"]
    assert second < 0.25 * first


def test_no_pyvista_without_figures(cantilever, tmp_path):
    code = (f"import sys; from dea_fenicsx.face import cli; "
            f"rc = cli.main(['run', r'{cantilever}', '--out', r'{tmp_path / 'o'}', '--quiet']); "
            f"print(rc, 'pyvista' in sys.modules, 'vtk' in sys.modules, "
            f"'dea_fenicsx.face.figures' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)
    assert proc.stdout.split()[-4:] == ["0", "False", "False", "False"], proc.stderr


def test_bad_scene_exits_2_and_writes_nothing(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/cantilever.toml").read_text())
    raw["plate"]["thickness"] = -0.1
    bad = _write_scene(tmp_path / "bad.toml", raw)
    out = tmp_path / "out"
    proc = cli("run", bad, "--out", out, code=2)
    assert "plate.thickness" in proc.stderr and "positive" in proc.stderr
    assert not out.exists()
    proc = cli("run", tmp_path / "missing.toml", code=2)
    assert "scene file not found" in proc.stderr


def test_point_load_not_at_vertex_exits_2(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/cantilever.toml").read_text())
    raw["geometry"]["divisions"] = [7, 1]
    raw["load"][0]["at"] = [5.0, 0.0]  # not a vertex of a 7 x 1 mesh
    proc = cli("run", _write_scene(tmp_path / "s.toml", raw), "--out", tmp_path / "o", code=2)
    assert "load[0].at" in proc.stderr and not (tmp_path / "o").exists()


def test_instability_exits_3_with_status_and_no_nan(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/equibiaxial.toml").read_text())
    raw["voltage"]["value"] = 0.75 * 49020.0  # above pull-in (0.6874 H sqrt(mu/eps))
    raw["geometry"]["divisions"] = [2, 2]
    raw["output"] = {"figures": [], "fields": True}
    out = tmp_path / "emi"
    proc = cli("run", _write_scene(tmp_path / "emi.toml", raw), "--out", out, code=3)
    assert "electromechanical instability" in proc.stderr
    res = _strict_json(out / "results.json")
    assert res["status"] == "electromechanical_instability"
    assert 0.68 * 49020 < res["last_converged_voltage"] < 0.6875 * 49020


def test_diverging_solve_reports_instead_of_nan(cantilever, tmp_path):
    raw = tomllib.loads(cantilever.read_text())
    raw["load"][0]["force"] = [0.0, 0.0, 2.0e8]  # absurd load, no cutting allowed
    raw["load"][1]["force"] = [0.0, 0.0, 2.0e8]
    raw["loads"]["steps"] = 1
    raw["solver"] = {"max_cuts": 1, "max_iterations": 5}
    out = tmp_path / "div"
    cli("run", _write_scene(tmp_path / "div.toml", raw), "--out", out, code=3)
    res = _strict_json(out / "results.json")
    assert res["status"] == "diverged"


@pytest.mark.parametrize("command", [[], ["run"], ["check"], ["keys"], ["crosscheck"]])
def test_help(command):
    proc = cli(*command, "--help", code=0)
    assert "usage: dea-fenicsx" in proc.stdout


def test_check_and_keys():
    proc = cli("check", "demos/scenes/planar_dea.toml", code=0)
    assert "valid scene" in proc.stdout
    proc = cli("keys", code=0)
    assert "`plate.thickness` | m |" in proc.stdout


@pytest.mark.mpi
def test_two_processes_agree_with_one(tmp_path):
    """Parallel correctness: the planar DEA (prestretch, partial electrode) on 2 MPI ranks
    gives the serial result to round-off, fields matched by coordinates."""
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea.toml").read_text())
    raw["geometry"]["divisions"] = [8, 8]
    raw["voltage"]["steps"] = 4
    raw["output"] = {"figures": [], "fields": True}
    sc = _write_scene(tmp_path / "p.toml", raw)
    cli("run", sc, "--out", tmp_path / "serial", code=0)
    mpi_cli("run", sc, "--out", tmp_path / "mpi", code=0)
    proc = cli("crosscheck", tmp_path / "serial", tmp_path / "mpi", "--rtol", "1e-10", code=0)
    assert "field.displacement" in proc.stdout


def test_optimization_run_writes_design_and_history(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [10, 10]
    raw["levelset"].update(knots=[10, 10], holes=[2, 2], hole_radius=4e-3)
    raw["electrode"]["heaviside_width"] = 4e-3
    raw["voltage"]["steps"] = 4
    raw["optimization"]["max_iterations"] = 3
    raw["output"] = {"figures": [], "fields": True}
    sc = _write_scene(tmp_path / "o.toml", raw)
    out = tmp_path / "opt"
    cli("run", sc, "--out", out, "--resume", code=0)  # nothing to resume: starts afresh
    res = _strict_json(out / "results.json")
    o = res["optimization"]
    assert o["iterations"] == 3 and len(o["history"]["objective"]) == 3
    assert o["history"]["objective"][-1] > o["history"]["objective"][0]
    assert res["probes"]["O"]["displacement"][0] > 0
    import numpy as np
    design = np.load(out / "design.npz")
    assert design["alpha"].shape == design["knots"][:, 0].shape
    assert not (tmp_path / ".opt.partial").exists()
    assert not list(out.glob("checkpoint*"))


def test_mechanism_scene_writes_joints_figures_and_stops_cleanly(tmp_path):
    """A coarse RSSR run: results carry the rocker angle, the joint residuals (< 1e-10 m)
    and the driver work, plus the mechanism figures; a voltage beyond the coupler's pull-in
    stops with exit 3, a message and no result directory."""
    raw = tomllib.loads((ROOT / "demos/scenes/rssr_dynamic.toml").read_text())
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["dynamics"]["t_end"] = 0.14
    raw["output"] = {"fields": False, "figures": ["mechanism"]}
    out = tmp_path / "out"
    cli("run", _write_scene(tmp_path / "rssr.toml", raw), "--out", out, code=0)
    res = _strict_json(out / "results.json")
    assert res["mechanism"]["max_joint_residual"] < 1e-10
    mech = res["history"]["mechanism"]
    assert len(mech["theta3"]) == len(res["history"]["t"]) == 3
    assert all(abs(a - b) < 0.05 for a, b in zip(mech["theta3"], mech["theta3_rigid"],
                                                      strict=True))
    assert (out / "mechanism.png").is_file() and (out / "mechanism.gif").is_file()
    raw["voltage"].update(program="constant", value=60000.0)  # ebar = 0.91 > 0.69
    raw["solver"]["max_cuts"] = 4
    bad = tmp_path / "bad"
    proc = cli("run", _write_scene(tmp_path / "bad.toml", raw), "--out", bad, code=3)
    assert "stopped" in proc.stderr and "Traceback" not in proc.stderr
    assert not bad.exists()


def test_mechanism_static_mpi_matches_serial(tmp_path):
    """The bordered mechanism solve is parallel-consistent: 2 MPI ranks give the serial
    rocker angle, probes and fields (static equilibrium of the RSSR at t_start)."""
    raw = tomllib.loads((ROOT / "demos/scenes/rssr_dynamic.toml").read_text())
    raw["scene"]["analysis"] = "static"
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["voltage"].update(value=8000.0, steps=2)
    raw["output"] = {"figures": [], "fields": True}
    # static solves to round-off (as tests/test_mechanism.py): with a factorization per
    # Newton iteration (the default) the default atol, 2.6e-9 N, leaves ~4e-8 of the
    # states in the enhanced plate's mu-stiff director length, on either rank count
    raw["solver"]["atol"] = 1e-11
    sc = _write_scene(tmp_path / "m.toml", raw)
    cli("run", sc, "--out", tmp_path / "serial", code=0)
    mpi_cli("run", sc, "--out", tmp_path / "mpi", code=0)
    a, b = (_strict_json(tmp_path / d / "results.json")["mechanism"] for d in ("serial", "mpi"))
    assert abs(a["theta3"] - b["theta3"]) < 1e-10 and b["joint_residual_B"] < 1e-10
    cli("crosscheck", tmp_path / "serial", tmp_path / "mpi", "--rtol", "1e-8", code=0)
