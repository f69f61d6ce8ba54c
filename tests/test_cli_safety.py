"""What ``dea-fenicsx run`` may touch on disk, and how it stops.

Through the command line (subprocesses), with the files on disk compared before and
after: dangerous ``--out`` directories refused; a result directory is replaced by its
manifest only (the user's files kept); ``scene.name`` never leads out of ``results/``;
a locked output directory refused; ``--resume`` refusing the checkpoint of another
problem; SIGINT / SIGTERM stopping at a safe point with the checkpoint kept and a
``--resume`` that ends where an uninterrupted run does; stopped dynamic runs writing
their results up to the last converged instant; no traceback anywhere.
"""

import fcntl
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from test_cli import ROOT, _strict_json, _write_scene, cantilever, cli, mpi_cli  # noqa: F401

from dea_fenicsx.face import outdir


def run_in(cwd: Path, *args, env=None):
    """``dea-fenicsx`` (this checkout's) with the working directory ``cwd``."""
    path = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    return subprocess.run([sys.executable, "-m", "dea_fenicsx.face.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=600,
                          env={**os.environ, "CI": "true", "PYTHONPATH": path, **(env or {})})


def snapshot(root: Path) -> dict:
    """Every path below ``root`` with its content (files) or None (directories)."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def no_traceback(proc) -> None:
    assert "Traceback" not in proc.stderr and "PETSC ERROR" not in proc.stderr, proc.stderr




def optimize_scene(path: Path, iterations: int, **changes) -> Path:
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [6, 6]
    raw["levelset"].update(knots=[6, 6], holes=[2, 2], hole_radius=4e-3)
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["voltage"]["steps"] = 4
    raw["optimization"].update(max_iterations=iterations, tolerance=1e-12)
    raw["output"] = {"figures": [], "fields": False}
    for key, value in changes.items():
        section, name = key.split("__")
        raw[section][name] = value
    return _write_scene(path, raw)


# A run that sends itself a signal right after its k-th checkpoint (deterministic: the
# handler only sets a flag, the next safe point stops the run).
SELF_SIGNAL = """
import os, signal, sys
from dea_fenicsx.face import cli
from dea_fenicsx.design import optimizer
k, sig = int(sys.argv[1]), getattr(signal, sys.argv[2])
save, count = optimizer.Optimizer.save, [0]
def patched(self, path):
    save(self, path)
    count[0] += 1
    if count[0] == k:
        os.kill(os.getpid(), sig)
optimizer.Optimizer.save = patched
sys.exit(cli.main(sys.argv[3:]))
"""

# A static run signalled from inside its third Newton solve.
SELF_SIGNAL_STATIC = """
import os, signal, sys
import dolfinx_solver
from dea_fenicsx.face import cli
from dea_fenicsx.solve import newton
solve, count = newton.NewtonSolver.solve, [0]
def patched(self):
    count[0] += 1
    if count[0] == 3:
        os.kill(os.getpid(), signal.SIGINT)
    return solve(self)
newton.NewtonSolver.solve = patched
sys.exit(cli.main(sys.argv[1:]))
"""


def self_signal(script: str, *args):
    return subprocess.run([sys.executable, "-c", script, *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=600,
                          env={**os.environ, "CI": "true"})


# -- item 1: dangerous --out ------------------------------------------------------------
def test_out_dot_dotdot_cwd_ancestors_root_and_home_are_refused(cantilever, tmp_path):
    d = tmp_path / "d"
    (d / "mydata").mkdir(parents=True)
    (d / "results.json").write_text("{}")
    (d / "precious.txt").write_text("mine")
    (d / "mydata" / "x.csv").write_text("1,2")
    home = tmp_path / "home"
    home.mkdir()
    before = snapshot(tmp_path)
    for out, why in ((".", "working directory"), ("..", "working directory"),
                     (d, "working directory"), (tmp_path, "working directory"),
                     ("/", "root"), (home, "home directory")):
        proc = run_in(d, "run", cantilever, "--out", out, env={"HOME": str(home)})
        assert proc.returncode == 2, (out, proc.stdout + proc.stderr)
        assert why in proc.stderr and "refusing" in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
        no_traceback(proc)
    assert snapshot(tmp_path) == before  # nothing touched, not even a lock file


def test_directory_without_manifest_is_never_touched(cantilever, tmp_path):
    out = tmp_path / "old"
    (out / "mydata").mkdir(parents=True)
    (out / "results.json").write_text("{}")  # a bare results.json is not "ours"
    (out / "precious.txt").write_text("mine")
    before = snapshot(tmp_path)
    proc = cli("run", cantilever, "--out", out, code=2)
    assert "was not written by dea-fenicsx" in proc.stderr and outdir.MANIFEST in proc.stderr
    assert snapshot(tmp_path) == before
    file_out = tmp_path / "plain.txt"
    file_out.write_text("x")
    proc = cli("run", cantilever, "--out", file_out, code=2)
    assert "not a directory" in proc.stderr and file_out.read_text() == "x"


def test_rerun_replaces_only_the_manifest_entries(cantilever, tmp_path):
    out = tmp_path / "res"
    cli("run", cantilever, "--out", out, code=0)
    manifest = json.loads((out / outdir.MANIFEST).read_text())
    assert manifest["format"] == "dea-fenicsx-output"
    assert manifest["entries"] == ["fields.bp", "fields.npz", "results.json"]
    (out / "notes.txt").write_text("my notes")
    (out / "mine").mkdir()
    (out / "mine" / "data.csv").write_text("1,2,3")
    first = (out / "results.json").read_text()
    raw = tomllib.loads(cantilever.read_text())
    raw["output"]["fields"] = False  # the second result has no fields: theirs go
    cli("run", _write_scene(tmp_path / "nofields.toml", raw), "--out", out, code=0)
    assert (out / "notes.txt").read_text() == "my notes"
    assert (out / "mine" / "data.csv").read_text() == "1,2,3"
    assert not (out / "fields.npz").exists() and not (out / "fields.bp").exists()
    assert (out / "results.json").read_text() != first
    assert json.loads((out / outdir.MANIFEST).read_text())["entries"] == ["results.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cantilever.toml", "nofields.toml",
                                                          "res"]  # no lock, no temporaries
    # a user file with the name of a new entry: nothing replaced, the user's file kept
    (out / "fields.npz").write_text("not an npz: the user's")
    proc = cli("run", cantilever, "--out", out, code=2)
    assert "fields.npz" in proc.stderr and "not in" in proc.stderr
    assert (out / "fields.npz").read_text() == "not an npz: the user's"
    assert (out / "notes.txt").read_text() == "my notes" and (out / "results.json").is_file()
    assert not list(tmp_path.glob(".res.*"))


def test_empty_existing_directory_is_used(cantilever, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    cli("run", cantilever, "--out", out, code=0)
    assert (out / "results.json").is_file() and (out / outdir.MANIFEST).is_file()


# -- item 2: scene.name ------------------------------------------------------------------
@pytest.mark.parametrize("name", ["/abs/escape", "../../escape", "..", "a/b"])
def test_scene_name_never_leads_out_of_results(cantilever, tmp_path, name):
    work = tmp_path / "w" / "x"
    work.mkdir(parents=True)
    raw = tomllib.loads(cantilever.read_text())
    raw["scene"]["name"] = name
    sc = _write_scene(tmp_path / "s.toml", raw)
    proc = run_in(work, "run", sc)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "scene.name" in proc.stderr
    no_traceback(proc)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["cantilever.toml", "s.toml", "w",
                                                            "x"]
    assert not Path("/abs").exists()


def test_default_out():
    assert outdir.default_out("beam_1") == Path("results/beam_1")
    for bad in ("", ".", "..", ".hidden", "a/b", "/abs", "../x", "a\\b"):
        with pytest.raises(outdir.OutDirError, match="scene.name"):
            outdir.default_out(bad)


# -- item 3: the lock --------------------------------------------------------------------
def test_second_run_on_a_locked_out_refuses_and_keeps_the_checkpoint(tmp_path):
    sc = optimize_scene(tmp_path / "o.toml", 3)
    out = tmp_path / "opt"
    work = tmp_path / ".opt.partial"  # the first run's checkpoint folder
    work.mkdir()
    (work / outdir.WORK_MARKER).write_text("{}")
    (work / "checkpoint.0.npz").write_bytes(b"first run's state")
    lock = tmp_path / ".opt.lock"
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)  # "the first run"
        f.write("4242\n")
        f.flush()
        before = snapshot(tmp_path)
        for extra in ((), ("--resume",)):
            proc = cli("run", sc, "--out", out, *extra, code=2)
            assert "another run is writing to" in proc.stderr and "pid 4242" in proc.stderr
            no_traceback(proc)
            assert snapshot(tmp_path) == before
    cli("run", sc, "--out", out, code=0)  # released: runs, and cleans up after itself
    assert (out / "results.json").is_file() and not work.exists() and not lock.exists()


def test_lock_is_exclusive_and_removed(tmp_path):
    out = tmp_path / "sub" / "deeper" / "r"
    a = outdir.Lock(out).acquire()
    assert a.path.read_text().strip() == str(os.getpid())
    with pytest.raises(outdir.OutDirError, match=f"pid {os.getpid()}"):
        outdir.Lock(out).acquire()
    a.release()
    assert not (tmp_path / "sub").exists()  # the parents it created, removed again
    outdir.Lock(out).acquire().release()


# -- item 8 and --resume ------------------------------------------------------------------
def test_sigint_keeps_checkpoint_and_resume_ends_where_uninterrupted_run_does(tmp_path):
    sc = optimize_scene(tmp_path / "o.toml", 6)
    cli("run", sc, "--out", tmp_path / "straight", code=0)
    out = tmp_path / "opt"
    proc = self_signal(SELF_SIGNAL, 3, "SIGINT", "run", sc, "--out", out)
    assert proc.returncode == 130, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "interrupted by SIGINT" in lines[0], proc.stderr
    assert f"dea-fenicsx run {sc} --out {out} --resume" in lines[0]
    work = tmp_path / ".opt.partial"
    assert (work / "checkpoint.0.npz").is_file() and not out.exists()
    assert not list(tmp_path.glob(".opt.partial-*"))
    cli("run", sc, "--out", out, "--resume", code=0)
    a = _strict_json(tmp_path / "straight/results.json")["optimization"]
    b = _strict_json(out / "results.json")["optimization"]
    assert b["iterations"] == a["iterations"] == 6
    assert b["final_objective"] == pytest.approx(a["final_objective"], rel=1e-9)
    assert b["history"]["objective"] == pytest.approx(a["history"]["objective"], rel=1e-9)
    assert not work.exists()


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_external_signal_stops_cleanly(tmp_path, sig, code):
    """A real signal from outside while the optimization iterates: one line, the exit
    code, the checkpoint kept, no PETSc traceback."""
    sc = optimize_scene(tmp_path / "o.toml", 400)
    out = tmp_path / "opt"
    ck = tmp_path / ".opt.partial" / "checkpoint.0.npz"
    proc = subprocess.Popen([sys.executable, "-m", "dea_fenicsx.face.cli", "run", str(sc), "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, env={**os.environ, "CI": "true"})
    try:
        deadline = time.monotonic() + 300
        while not ck.is_file() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert ck.is_file(), "no checkpoint appeared"
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stdout + stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "--resume" in lines[0] and signal.Signals(sig).name in lines[0]
    assert "Traceback" not in stderr and "PETSC" not in stderr
    assert ck.is_file() and not out.exists() and not list(tmp_path.glob(".opt.partial-*"))
    assert not (tmp_path / ".opt.lock").exists()


def test_interrupted_static_run_leaves_nothing(cantilever, tmp_path):
    out = tmp_path / "res"
    cli("run", cantilever, "--out", out, code=0)
    before = snapshot(tmp_path)
    proc = self_signal(SELF_SIGNAL_STATIC, "run", cantilever, "--out", out)
    assert proc.returncode == 130, proc.stdout + proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"interrupted by SIGINT: no result written ({out} unchanged)"]
    assert snapshot(tmp_path) == before


def test_resume_refuses_a_checkpoint_of_another_problem(tmp_path):
    sc = optimize_scene(tmp_path / "o.toml", 6)
    out = tmp_path / "opt"
    proc = self_signal(SELF_SIGNAL, 2, "SIGTERM", "run", sc, "--out", out)
    assert proc.returncode == 143, proc.stdout + proc.stderr
    work = tmp_path / ".opt.partial"
    before = snapshot(work)
    other_mesh = optimize_scene(tmp_path / "m.toml", 6, geometry__divisions=[4, 4])
    proc = cli("run", other_mesh, "--out", out, "--resume", code=2)
    assert "the mesh differs" in proc.stderr and "[geometry]" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    no_traceback(proc)
    other_voltage = optimize_scene(tmp_path / "v.toml", 6, voltage__value=4000.0)
    proc = cli("run", other_voltage, "--out", out, "--resume", code=2)
    assert "[voltage]" in proc.stderr and "mesh" not in proc.stderr, proc.stderr
    longer = optimize_scene(tmp_path / "l.toml", 8)  # a longer run is the same problem
    assert snapshot(work) == before and not out.exists()
    cli("run", longer, "--out", out, "--resume", code=0)
    assert _strict_json(out / "results.json")["optimization"]["iterations"] == 8


@pytest.mark.mpi
def test_resume_with_another_number_of_processes_is_refused(tmp_path):
    sc = optimize_scene(tmp_path / "o.toml", 6)
    out = tmp_path / "opt"
    assert self_signal(SELF_SIGNAL, 2, "SIGINT", "run", sc, "--out", out).returncode == 130
    proc = mpi_cli("run", sc, "--out", out, "--resume", code=2)
    assert "written by 1 processes, this run has 2" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert (tmp_path / ".opt.partial" / "checkpoint.0.npz").is_file()


# -- item 6: a failing optimization, and OS errors ----------------------------------------
def test_optimization_whose_state_solve_fails_stops_cleanly(tmp_path):
    sc = optimize_scene(tmp_path / "o.toml", 3, voltage__value=30000.0)  # beyond pull-in
    out = tmp_path / "opt"
    proc = cli("run", sc, "--out", out)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    no_traceback(proc)
    assert "stopped" in proc.stderr
    assert not list(tmp_path.glob(".opt.*"))  # no empty checkpoint folder, no temporaries
    if out.exists():  # a result is written only with its stop status
        assert _strict_json(out / "results.json")["status"] != "converged"


def test_os_error_is_one_line_exit_1(cantilever, tmp_path):
    (tmp_path / "file").write_text("x")
    proc = cli("run", cantilever, "--out", tmp_path / "file" / "sub", code=1)
    assert proc.stderr.startswith("error: cannot write the result")
    assert len(proc.stderr.strip().splitlines()) == 1
    no_traceback(proc)
    assert (tmp_path / "file").read_text() == "x"


# -- item 7: stopped dynamic runs write their results --------------------------------------
def test_stopped_dynamic_run_writes_results_up_to_the_last_converged_instant(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea_dynamic.toml").read_text())
    raw["geometry"]["divisions"] = [8, 8]
    raw["electrode"]["heaviside_width"] = 5e-3
    raw["electrode"]["shape"] = [{"type": "rectangle", "lower": [-0.02, -0.02],
                                  "upper": [0.02, 0.02]}]
    raw["voltage"].update(program="ramp", value=60000.0, ramp_time=1.0)  # far past pull-in
    raw["dynamics"].update(t_end=1.0, dt=0.1, max_cuts=0)
    raw["output"] = {"figures": [], "fields": True}
    out = tmp_path / "dyn"
    proc = cli("run", _write_scene(tmp_path / "d.toml", raw), "--out", out, code=3)
    no_traceback(proc)
    assert "stopped: time step failed" in proc.stderr
    res = _strict_json(out / "results.json")
    assert res["status"] in ("diverged", "electromechanical_instability")
    assert "time step failed" in res["message"]
    t = res["history"]["t"]
    assert 2 <= len(t) < 11 and t[-1] < 1.0
    assert len(res["history"]["voltage"]) == len(res["history"]["probes"]["O"]) == len(t)
    assert res["last_converged_voltage"] == pytest.approx(res["history"]["voltage"][-1])
    assert res["probes"]["O"]["displacement"] == res["history"]["probes"]["O"][-1]
    assert (out / "fields.npz").is_file() and (out / outdir.MANIFEST).is_file()
    assert not list(tmp_path.glob(".dyn.*"))


def test_stopped_mechanism_run_writes_results_from_the_rigid_linkage(tmp_path):
    """A mechanism whose voltage ramps far beyond the coupler's pull-in: exit 3, the
    results up to the last converged instant, probe displacements from the rigid
    linkage (mm, not the crank's cm), joint residuals."""
    raw = tomllib.loads((ROOT / "demos/scenes/rssr_dynamic.toml").read_text())
    raw["geometry"]["divisions"] = [12, 6]
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["dynamics"].update(t_end=0.3, max_cuts=0)
    raw["voltage"].update(program="table", table_time=[0.1, 0.3], table_value=[0.0, 150000.0])
    raw["output"] = {"fields": False, "figures": []}
    out = tmp_path / "mech"
    proc = cli("run", _write_scene(tmp_path / "m.toml", raw), "--out", out, code=3)
    no_traceback(proc)
    res = _strict_json(out / "results.json")
    assert res["status"] in ("diverged", "electromechanical_instability")
    t = res["history"]["t"]
    assert 2 <= len(t) < 11 and len(res["history"]["mechanism"]["theta3"]) == len(t)
    assert res["mechanism"]["max_joint_residual"] < 1e-10
    # elastic displacements from the rigid linkage: millimetres (2.1 mm at the last instant
    # since a failed time step is solved again from two half steps instead of stopping the
    # run); the crank's own motion over these 0.3 s is about 50 mm
    for p in res["probes"].values():
        assert max(abs(u) for u in p["displacement"]) < 5e-3


def test_esl_optimization_interrupted_and_resumed(tmp_path):
    raw = tomllib.loads((ROOT / "demos/scenes/planar_dea_dynamic_optimize.toml").read_text())
    raw["geometry"]["divisions"] = [6, 6]
    raw["levelset"].update(knots=[6, 6], holes=[2, 2], hole_radius=4e-3)
    raw["electrode"]["heaviside_width"] = 6e-3
    raw["dynamics"].update(t_end=1.0, dt=0.25)
    raw["esl"].update(steps=[1, 2, 3, 4], inner_iterations=2, max_outer=3,
                      design_tolerance=1e-12)
    raw["output"] = {"figures": [], "fields": False}
    sc = _write_scene(tmp_path / "e.toml", raw)
    cli("run", sc, "--out", tmp_path / "straight", code=0)
    out = tmp_path / "esl"
    proc = self_signal(SELF_SIGNAL, 2, "SIGTERM", "run", sc, "--out", out)  # after cycle 1
    assert proc.returncode == 143, proc.stdout + proc.stderr
    assert "--resume" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert (tmp_path / ".esl.partial" / "esl_history.json").is_file() and not out.exists()
    cli("run", sc, "--out", out, "--resume", code=0)
    a = _strict_json(tmp_path / "straight/results.json")["optimization"]["esl"]
    b = _strict_json(out / "results.json")["optimization"]["esl"]
    assert b["outer"] == a["outer"] == [0, 1, 2]
    assert b["dynamic_objective"] == pytest.approx(a["dynamic_objective"], rel=1e-8)
    assert not (tmp_path / ".esl.partial").exists()
