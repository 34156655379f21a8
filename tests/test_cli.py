"""The command line: outputs of `ferrofem run` and early, clear failures on bad scenes."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from ferrofem import io
from ferrofem.cli import main

ROOT = Path(__file__).resolve().parents[1]

PUSHED = """
[matrix]
size = [8.0, 8.0, 8.0]
poisson_ratio = 0.3
outer = "fixed"
[[particle]]
center = [4.0, 4.0, 4.0]
[mesh]
size = 0.5
far_size = 1.2
[[load.particle]]
index = 0
displacement = [0.01, 0.0, 0.0]
"""


def test_run_writes_outputs(tmp_path):
    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    for name in ("scene.toml", "particles.csv", "summary.json", "matrix.xdmf", "particles.vtk"):
        assert (out / name).exists(), name
    header = (out / "particles.csv").read_text().splitlines()[0]
    assert header == ",".join(io.PARTICLE_COLUMNS)
    cols = io.read_particles_csv(out / "particles.csv")
    # a sphere pushed by +U along x needs a force along +x (docs/outputs.md), of the size
    # 24πμa(1−ν)U/(5−6ν) stiffened by the small box (between 1 and 2 times)
    mu = 1 / (2 * 1.3)
    f_inf = 24 * np.pi * mu * 0.7 * 0.01 / (5 - 1.8)
    assert 1.0 < cols["fx"][0] / f_inf < 2.0
    assert cols["ux"][0] == pytest.approx(0.01, abs=1e-14)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "converged" and s["dofs"]["reduced"] > 0
    assert s["convergence"][-1]["reason"].startswith("CONVERGED")
    assert s["min_J"] > 0.9


@pytest.mark.parametrize("change, words", [
    ("poisson_ratio = 0.3", ["poisson_ratio", "0.5"]),
    ("center = [4.0, 4.0, 4.0]", ["outside", "particle"]),
    ("size = 0.5", ["mesh.size"]),
])
def test_bad_scene_fails_before_meshing(tmp_path, capsys, change, words):
    bad = {"poisson_ratio = 0.3": "poisson_ratio = 0.5",
           "center = [4.0, 4.0, 4.0]": "center = [7.5, 4.0, 4.0]",
           "size = 0.5": "size = 1.5"}[change]
    scene = tmp_path / "bad.toml"
    scene.write_text(PUSHED.replace(change, bad))
    cache = Path(os.environ["FERROFEM_MESH_DIR"])
    before = sorted(cache.glob("*.msh")) if cache.exists() else []
    t0 = time.perf_counter()
    assert main(["run", str(scene), "--out", str(tmp_path / "out")]) == 2
    assert time.perf_counter() - t0 < 5.0
    err = capsys.readouterr().err
    assert any(w in err for w in words), err
    assert not (tmp_path / "out").exists()
    assert (sorted(cache.glob("*.msh")) if cache.exists() else []) == before  # nothing meshed


def test_magnetic_run_reports_moments_and_energies(tmp_path):
    """particles.csv moments and summary.json energies agree with the dipole model."""
    from ferrofem import magnetics

    scene = tmp_path / "pair.toml"
    scene.write_text(PUSHED.split("[[load.particle]]")[0].replace(
        "center = [4.0, 4.0, 4.0]", "center = [2.6, 4.0, 4.0]\n[[particle]]\n"
        "center = [5.4, 4.0, 4.0]") + '[magnetics]\ncoupling = "free"\nmoment = 2.0\n'
        "field = [0.0, 0.5, 0.0]\n")
    out = tmp_path / "out"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    cols = io.read_particles_csv(out / "particles.csv")
    m = np.stack([cols["mx"], cols["my"], cols["mz"]], axis=1)
    x = np.stack([cols[k] + cols["u" + k] for k in "xyz"], axis=1)
    assert np.allclose(np.linalg.norm(m, axis=1), 2.0, rtol=1e-12)
    assert np.all(m[:, 1] > 0)  # turned towards the field
    s = json.loads((out / "summary.json").read_text())
    # csv holds 17 significant digits: the energies recomputed from it agree to ~1e-12
    assert s["energy_dipole"] == pytest.approx(magnetics.dipole_energy(x, m), rel=1e-9)
    assert s["energy_zeeman"] == pytest.approx(-np.sum(m @ [0.0, 0.5, 0.0]), rel=1e-9)
    assert s["energy_wca"] == 0.0  # gap 0.8 R: outside the WCA range
    total = s["energy_elastic"] + s["energy_dipole"] + s["energy_zeeman"] + s["energy_wca"]
    assert s["energy_total"] == pytest.approx(total, rel=1e-12)


STRETCH = PUSHED.split("[[load.particle]]")[0].replace(
    "center = [4.0, 4.0, 4.0]", "center = [2.6, 4.0, 4.0]\n[[particle]]\n"
    "center = [5.4, 4.0, 4.0]").replace('outer = "fixed"', 'outer = "free"') + (
    '[load]\nkind = "stretch"\nmax_strain = 0.02\nstep = 0.01\n')


def test_stretch_from_the_command_line(tmp_path, capsys):
    """A tiny stretch: exit 0 and its files; --resume of an empty directory: exit 2, named.

    --resume with a relax scene into the stretch's directory is refused before it touches
    the directory: the checkpoint is of another scene.
    """
    scene = tmp_path / "stretch.toml"
    scene.write_text(STRETCH)
    out = tmp_path / "out"
    log = tmp_path / "run.log"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--log", str(log)]) == 0
    rows = (out / "steps.csv").read_text().splitlines()
    assert rows[0].startswith("step,cycle,phase,strain,force,") and len(rows) == 1 + 5
    # --quiet keeps the terminal quiet, not the log: one progress line per accepted step
    progress = [line for line in log.read_text().splitlines() if "ETA" in line]
    assert len(progress) == 5, log.read_text()[-2000:]
    # no rate before the first load step: a dash, never "nan"
    assert "nan" not in log.read_text() and progress[0].rstrip().endswith("ETA      -")
    assert main(["run", str(scene), "--out", str(tmp_path / "empty"), "--resume",
                 "--quiet"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    relax = tmp_path / "relax.toml"
    relax.write_text(PUSHED)
    before = sorted(p.name for p in out.iterdir())
    assert main(["run", str(relax), "--out", str(out), "--resume", "--quiet"]) == 2
    assert "the scene differs" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before


SPHERE = PUSHED.split("[[load.particle]]")[0]  # the box, the sphere and the mesh
FLIPPED = SPHERE + """[magnetics]
coupling = "cov-aligned"
moment = 1.0
field = [{B}, 0.0, 0.0]
[load]
kind = "relax"
"""
TURNED = SPHERE + """[load]
kind = "relax"
[[load.particle]]
index = 0
rotation = [0.0, 0.0, 0.01]
"""


def test_relax_verifies_the_minimum_and_escapes_a_saddle(tmp_path, capsys):
    """A sphere whose anchored moment points against the field: stable iff m B < k.

    By symmetry the antiparallel state is an equilibrium at every field, and Newton stays on
    it (no torque). Its reduced Hessian along a rotation about y or z is k − m B, with k the
    sphere's rotational stiffness in this box, measured here as T/θ for a prescribed 0.01 rad
    (the linear 8πμR³ stiffened by the box). At B = 0.9 k/m the state is a verified minimum,
    untouched. At B = 1.05 k/m it is a saddle: `ferrofem run` escapes it, the particle turns
    away from the antiparallel state, the energy drops below the saddle's m B, and the torque
    the matrix exerts balances the field's, m × B (the reported reaction).
    """
    rot = tmp_path / "rot.toml"
    rot.write_text(TURNED)
    assert main(["run", str(rot), "--out", str(tmp_path / "rot"), "--quiet"]) == 0
    k = io.read_particles_csv(tmp_path / "rot" / "particles.csv")["tz"][0] / 0.01
    mu = 1 / (2 * 1.3)
    assert 1.0 < k / (8 * np.pi * mu) < 1.5  # the box stiffens the infinite-medium value

    for factor, saddle in ((0.9, False), (1.05, True)):
        B = -factor * k
        scene = tmp_path / f"flip{factor}.toml"
        scene.write_text(FLIPPED.format(B=B))
        out = tmp_path / f"flip{factor}"
        assert main(["run", str(scene), "--out", str(out)]) == 0
        s = json.loads((out / "summary.json").read_text())
        st = s["stability"]
        assert s["status"] == "converged" and st["stable"]
        assert "a verified minimum" in capsys.readouterr().out
        cols = io.read_particles_csv(out / "particles.csv")
        m = np.array([cols[c][0] for c in ("mx", "my", "mz")])
        T = np.array([cols[c][0] for c in ("tx", "ty", "tz")])
        if not saddle:
            assert st["negative_before"] == 0 and st["tries"] == 0
            assert np.allclose(m, [1, 0, 0], atol=1e-12)
            assert s["energy_total"] == pytest.approx(abs(B), rel=1e-12)
            continue
        assert st["negative_before"] >= 1 and st["tries"] >= 1
        assert st["energy_saddle"] == pytest.approx(abs(B), rel=1e-12)
        assert s["energy_total"] < abs(B) - 1e-3
        assert m[0] < 0.99  # turned away from the antiparallel state
        assert np.allclose(T, np.cross(m, [B, 0.0, 0.0]), atol=1e-6 * abs(B))


@pytest.mark.parametrize("case", ["out is a file", "out below a file", "resume without checkpoint",
                                  "log not writable", "out holds a run"])
def test_bad_output_paths_stop_before_any_work(tmp_path, capsys, case):
    """An unusable --out or --log, or --resume without a checkpoint: exit 2, one line, nothing made.

    The check runs before the scene is meshed: no mesh appears in the (empty) mesh cache, and
    a --resume into a missing directory does not create it.
    """
    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    out, extra = tmp_path / "out", []
    if case == "out is a file":
        out.write_text("not a directory")
    elif case == "out below a file":
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "out"
    elif case == "resume without checkpoint":
        extra = ["--resume"]
    elif case == "out holds a run":
        out.mkdir()
        (out / "summary.json").write_text('{"status": "converged"}')
    else:
        extra = ["--log", str(tmp_path / "missing" / "run.log")]
    cache = Path(os.environ["FERROFEM_MESH_DIR"])
    before = sorted(cache.glob("*.msh")) if cache.exists() else []
    assert main(["run", str(scene), "--out", str(out), "--quiet", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ferrofem: "), err
    word = {"out is a file": "is a file", "out below a file": "is a file",
            "resume without checkpoint": "no checkpoint", "log not writable": "--log",
            "out holds a run": "holds an earlier run (summary.json)"}[case]
    assert word in err[0], err
    assert (sorted(cache.glob("*.msh")) if cache.exists() else []) == before
    if case == "resume without checkpoint":
        assert not out.exists()
    if case == "out holds a run":  # untouched
        assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


HOLDER = """
import sys, time
from ferrofem.rundir import RunLock
assert RunLock(sys.argv[1]).acquire() is None
print("held", flush=True)
time.sleep(600)
"""


def test_a_directory_another_run_holds_is_refused_until_that_run_dies(tmp_path, capsys):
    """Two runs never write one directory: the second stops before writing, naming the first.

    A process holds the run lock of `out` (as a run does while it writes). `ferrofem run`
    into it, with or without --resume, exits 2 naming the holder's pid, and a direct
    `run_relax` (the path past the command line's check, where two jobs race) raises
    RunDirInUse; `out` keeps only the lock file. Once the holder is killed (SIGKILL, as at a
    wall-time limit: no clean-up) the kernel drops its lock and the run goes on.
    """
    from ferrofem.run import run_relax
    from ferrofem.rundir import LOCK_NAME, RunDirInUse
    from ferrofem.scene import load_scene_string

    path = tmp_path / "pushed.toml"
    path.write_text(PUSHED)
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], stdout=subprocess.PIPE,
                              text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert holder.stdout.readline().strip() == "held"
        for extra in ([], ["--resume"]):
            assert main(["run", str(path), "--out", str(out), "--quiet", *extra]) == 2
            err = capsys.readouterr().err
            assert f"in use by host {os.uname().nodename} pid {holder.pid} " in err, err
        with pytest.raises(RunDirInUse, match=f"pid {holder.pid} "):
            run_relax(load_scene_string(PUSHED), out, MPI.COMM_SELF)
        assert [p.name for p in out.iterdir()] == [LOCK_NAME]
    finally:
        holder.kill()
        holder.wait()
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "summary.json").read_text())["status"] == "converged"
    assert f"pid {os.getpid()} " in (out / LOCK_NAME).read_text()  # its last holder
    # a resume into a missing directory (past the command line's check) makes nothing
    from ferrofem.checkpoints import ResumeError

    with pytest.raises(ResumeError):
        run_relax(load_scene_string(PUSHED), tmp_path / "missing", MPI.COMM_SELF, resume=True)
    assert not (tmp_path / "missing").exists()


def test_the_lock_probe_writes_nothing_and_keeps_a_held_lock(tmp_path):
    """`lock_holder` from another process names the holder and leaves its file as it is.

    Inside the holding process it answers without opening the file (closing a descriptor
    would drop the process's POSIX lock), and a second lock there is refused.
    """
    from ferrofem.rundir import LOCK_NAME, RunLock, lock_holder

    def probe():
        return subprocess.run(
            [sys.executable, "-c", "import sys\nfrom ferrofem.rundir import lock_holder\n"
             "print(lock_holder(sys.argv[1]))", str(tmp_path)], capture_output=True,
            text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True).stdout

    def text():  # (read in another process: closing a descriptor here drops the lock)
        return subprocess.run(["cat", str(tmp_path / LOCK_NAME)], capture_output=True,
                              text=True, check=True).stdout

    lock = RunLock(tmp_path)
    assert lock.acquire() is None
    before = text()
    assert lock_holder(tmp_path) == f"this process (pid {os.getpid()})"
    assert RunLock(tmp_path).acquire() == f"this process (pid {os.getpid()})"
    assert f"pid {os.getpid()} " in probe()  # still held against the others
    assert text() == before
    lock.release()
    assert probe().strip() == "None"


def test_overwrite_replaces_an_earlier_run_entirely(tmp_path, capsys):
    """--overwrite: the earlier run's files go (also those the new run would not write).

    A stale steps_superseded.csv, hard_steps/ and matrix series of another scene are not
    kept beside the new run's outputs, and files that are not a run's (notes.txt) stay.
    """
    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    out = tmp_path / "out"
    (out / "hard_steps" / "step_00003").mkdir(parents=True)
    for name in ("steps.csv", "steps_superseded.csv", "summary.json", "matrix_series.xdmf",
                 "notes.txt"):
        (out / name).write_text("stale")
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--overwrite"]) == 0
    names = sorted(p.name for p in out.iterdir())
    # (mesh/: the mesh the set-up's checkpoints were written on, linked; the checkpoint
    # itself is gone once the relax ended in a verified minimum)
    assert names == sorted(["scene.toml", "summary.json", "particles.csv", "particles.vtk",
                            "matrix.xdmf", "matrix.h5", "mesh", "notes.txt",
                            ".ferrofem.lock"]), names
    assert json.loads((out / "summary.json").read_text())["status"] == "converged"
    assert main(["run", str(scene), "--out", str(out), "--resume", "--overwrite"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    # a run without a checkpoint (a relax run): the advice is --overwrite, not --resume
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and "--resume" not in err, err
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--resume"]) == 2
    assert "start it again with --overwrite" in capsys.readouterr().err


def test_a_bad_scene_names_its_path_once(tmp_path, capsys):
    """An invalid scene, a missing one and one not in UTF-8: one line, the path named once."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[matrix]\npoisson_ratio = 0.7\n")
    latin = tmp_path / "latin1.toml"
    latin.write_bytes("# Größe\n[matrix]\npoisson_ratio = 0.3\n".encode("latin-1"))
    for path, word in ((bad, "matrix.poisson_ratio"), (tmp_path / "none.toml", "No such file"),
                       (latin, "not UTF-8")):
        assert main(["check", str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count(str(path)) == 1 and word in err, err


def test_an_existing_log_file_is_appended_to():
    """--log naming an existing file (a resumed run's log) passes; a directory does not."""
    import tempfile

    from ferrofem.cli import _output_problem

    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "run.log"
        log.write_text("earlier lines\n")
        assert _output_problem(Path(tmp) / "out", False, str(log)) is None
        assert "--log" in _output_problem(Path(tmp) / "out", False, tmp)


@pytest.mark.parametrize("option", ["--checkpoint-every", "--matrix-every"])
def test_step_counts_below_one_are_refused(tmp_path, capsys, option):
    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    with pytest.raises(SystemExit) as exc:
        main(["run", str(scene), "--out", str(tmp_path / "out"), option, "0"])
    assert exc.value.code == 2
    assert "must be >= 1" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["-1", "nan"])
def test_negative_checkpoint_minutes_are_refused(tmp_path, capsys, value):
    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    with pytest.raises(SystemExit) as exc:
        main(["run", str(scene), "--out", str(tmp_path / "out"), "--checkpoint-minutes",
              value])
    assert exc.value.code == 2
    assert "--checkpoint-minutes: must be >= 0" in capsys.readouterr().err


def test_an_empty_scene_is_refused_by_check(tmp_path, capsys):
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    assert main(["check", str(empty)]) == 2
    assert "nothing to simulate" in capsys.readouterr().err


@pytest.mark.mpi
@pytest.mark.parametrize("case, words", [
    ("out is a file", "is a file, not a directory"),
    ("out holds a run", "holds an earlier run"),
    ("empty scene", "nothing to simulate"),
    ("out in use", "in use by host"),
    ("resume of another scene", "the scene differs")])
def test_a_bad_output_path_ends_every_rank(tmp_path, case, words):
    """`mpirun -n 2 ferrofem run …` with a problem rank 0 finds exits 2 at once, no hang.

    Every rank learns it before any collective work and stops; the message is printed once.
    A timeout of 120 s (a start takes a few seconds) turns a hang into a failure.
    """
    mpirun = shutil.which("mpirun")
    if mpirun is None or MPI.COMM_WORLD.size > 1:
        pytest.skip("needs mpirun and a serial pytest")
    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    out = tmp_path / "out"
    extra = []
    if case == "out is a file":
        out.write_text("not a directory")
    elif case == "out holds a run":
        out.mkdir()
        (out / "summary.json").write_text("{}")
    elif case == "empty scene":
        scene.write_text("")
    elif case == "out in use":  # another run holds its lock (killed at the end)
        holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(out)], text=True,
                                  stdout=subprocess.PIPE, env={**os.environ,
                                                               "PYTHONPATH": str(ROOT)})
        assert holder.stdout.readline().strip() == "held"
    else:  # a checkpoint of another scene: refused before meshing, on both ranks
        stretch = STRETCH.replace("max_strain = 0.02", "max_strain = 0.04")
        scene.write_text(STRETCH)
        (out / "checkpoint").mkdir(parents=True)
        (out / "checkpoint" / "meta.json").write_text(json.dumps(
            {"ranks": 2, "scene_hash": "0" * 16}))
        (out / "scene.toml").write_text(stretch)
        extra = ["--resume"]
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(repo),
                                                      os.environ.get("PYTHONPATH", "")]))
    cmd = [mpirun, "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable, "-m",
           "ferrofem", "run", str(scene), "--out", str(out), *extra]
    t0 = time.perf_counter()
    try:
        run = subprocess.run(cmd, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                             text=True, timeout=120)
    finally:
        if case == "out in use":
            holder.kill()
            holder.wait()
    assert run.returncode == 2, run.stderr[-3000:]
    assert run.stderr.count(words) == 1, run.stderr[-3000:]
    assert time.perf_counter() - t0 < 60


def test_an_unused_petsc_option_is_named(tmp_path, capsys):
    """A misspelt PETSc option on the command line is named after the run; a used one not."""
    import ctypes

    from petsc4py import PETSc

    try:
        ctypes.CDLL("libpetsc_real.so.3.18")
    except OSError:
        pytest.skip("the check reads Debian's libpetsc_real.so.3.18 (another PETSc build)")

    scene = tmp_path / "pushed.toml"
    scene.write_text(PUSHED)
    try:
        assert main(["run", str(scene), "--out", str(tmp_path / "out"), "--quiet",
                     "-ferrofem_snes_monitr", "-ferrofem_snes_max_it", "30"]) == 0
    finally:  # the options stay in PETSc's database: later tests must not see them
        for name in ("ferrofem_snes_monitr", "ferrofem_snes_max_it"):
            PETSc.Options().delValue(name)
    err = capsys.readouterr().err
    assert "-ferrofem_snes_monitr were not used" in err, err
    assert "snes_max_it" not in err


def test_the_advice_after_a_stop_does_not_send_the_user_round_in_circles():
    """After a solver stop a resume repeats the step: the advice says to change options."""
    from ferrofem.cli import _after_a_stop

    stop = _after_a_stop("stopped: step size below 0.000625 at strain 0.4 (load): ...")
    assert "repeats the failing step" in stop and "replay.py" in stop
    assert _after_a_stop("interrupted after step 3 (stop_after)") == "continue with --resume"


def test_compiler_commands_stay_off_the_terminal(capsys):
    """The form compiler's gcc lines (root logger, INFO) go to --log only; warnings show."""
    import logging

    from ferrofem.cli import _configure_logging

    root = logging.getLogger()
    saved = root.handlers[:], root.level
    try:
        _configure_logging(False, None)
        root.info("x86_64-linux-gnu-gcc -shared ./libffcx_forms.o")
        logging.getLogger("ferrofem.model").info("ferrogel: 2 particles")
        root.warning("a root warning")
    finally:
        root.handlers[:] = saved[0]
        root.setLevel(saved[1])
    err = capsys.readouterr().err
    assert "gcc" not in err and "ferrogel: 2 particles" in err and "a root warning" in err


@pytest.mark.parametrize("where", ["scene", "command line"])
def test_a_petsc_option_petsc_refuses_stops_before_meshing(tmp_path, capsys, where):
    """An unknown KSP type in [solver.petsc] or on the command line: exit 2, PETSc's reason.

    Before any mesh is built, with no second message about unused options.
    """
    scene = tmp_path / "pushed.toml"
    extra = []
    if where == "scene":
        scene.write_text(PUSHED + '[solver.petsc]\nksp_type = "cgg"\n')
    else:
        scene.write_text(PUSHED)
        extra = ["-ferrofem_ksp_type", "cgg"]
    cache = Path(os.environ["FERROFEM_MESH_DIR"])
    before = sorted(cache.glob("*.msh")) if cache.exists() else []
    try:
        code = main(["run", str(scene), "--out", str(tmp_path / "out"), "--quiet", *extra])
    finally:
        from petsc4py import PETSc

        PETSc.Options().delValue("ferrofem_ksp_type")
    assert code == 2
    err = capsys.readouterr().err
    assert "Unable to find requested KSP type cgg" in err, err
    assert "were not used" not in err  # one message: no solver ran
    assert (sorted(cache.glob("*.msh")) if cache.exists() else []) == before


@pytest.mark.parametrize("scene", sorted((Path(__file__).resolve().parents[1] / "scenes")
                                         .glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_scene_validates(scene, capsys):
    """`ferrofem check` accepts each scene in scenes/ (a broken key or value exits 2)."""
    assert main(["check", str(scene)]) == 0
    assert "# ferrofem scene, resolved" in capsys.readouterr().out
