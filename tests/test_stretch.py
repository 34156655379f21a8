"""The stretch protocol: reversibility without magnetism, energy–force consistency, restart."""

import csv
import json
import logging
import re
import shutil
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from samples import tiny_sample

from ferrofem import meshing, protocol
from ferrofem.options import SolverOptions
from ferrofem.protocol import STEP_COLUMNS, run_stretch
from ferrofem.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def small_stretch(**load):
    sc = load_scene(SCENES / "two_chains.toml")
    return sc.replace(mesh={"size": 0.5, "far_size": 1.0},
                      load={"kind": "stretch", "max_strain": 0.1, "step": 0.025, "cycles": 1,
                            **load})


def read_steps(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == list(STEP_COLUMNS)
    return rows


def column(rows, name):
    return np.array([float(r[name]) for r in rows])


def run(tmp_path, name, sc, comm=MPI.COMM_WORLD, **opts):
    out = tmp_path / name
    return run_stretch(sc, out, comm, **opts), out


def test_unmag_cycle_is_reversible_and_force_is_the_energy_slope(tmp_path):
    """unmag: loading and unloading coincide; F = dE/dΔL; the initial slope is positive.

    Without magnetism the equilibrium is unique, so unloading retraces loading to the solver
    tolerance (1e-7 relative). The clamp force is the derivative of the total energy with
    respect to the clamp separation ΔL = εL0, checked through the work of the clamps (the
    central difference of the energy against Simpson's rule of the force: 5e-4 allowed).
    """
    summary, out = run(tmp_path, "u", small_stretch())
    assert summary["status"] == "completed"
    rows = read_steps(out / "steps.csv")
    phase = [r["phase"] for r in rows]
    eps, F, E = column(rows, "strain"), column(rows, "force"), column(rows, "energy_total")
    assert phase[0] == "equilibrate" and phase.count("load") == 4 and phase.count("unload") == 4
    assert np.allclose(eps, [0, 0.025, 0.05, 0.075, 0.1, 0.075, 0.05, 0.025, 0.0])
    assert np.all(column(rows, "stable") == 1)
    load, unload = F[1:5], F[[7, 6, 5, 4]]  # both at strains 0.025, 0.05, 0.075, 0.1
    assert np.allclose(load, unload, rtol=1e-7)
    assert F[1] > 0 and np.all(np.diff(F[:5]) > 0)
    # work of the clamps: E(ε+h) − E(ε−h) = ∫F dΔL over ΔL = εL0, by Simpson's rule from the
    # recorded forces (error O(h⁵)); a wrong sign or factor, or a force that is not the
    # reaction of the energy, shows at O(1); a first-order slip at O(h)
    L0 = summary["L0"]
    h = 0.025 * L0
    work = E[2:5] - E[0:3]
    simpson = (F[0:3] + 4 * F[1:4] + F[2:5]) / 6 * 2 * h
    assert np.allclose(work, simpson, rtol=5e-4), (work, simpson)  # measured 2e-5
    # the run leaves its outputs
    assert (out / "states" / "step_00008.npz").exists()
    assert (out / "particles.pvd").exists() and (out / "matrix_series.xdmf").exists()
    # ... and the final state as a relax run's: the last step's particles
    assert summary["final"]["step"] == 8 and summary["final"]["strain"] == 0.0
    with np.load(out / "states" / "step_00008.npz") as z:
        table = np.loadtxt(out / "particles.csv", delimiter=",", skiprows=1)
        assert np.allclose(table[:, 4:7], z["U"], rtol=1e-9, atol=1e-12)
    assert (out / "particles.vtk").exists() and (out / "matrix.xdmf").exists()


def _same_rows(ra, rb):
    for k in STEP_COLUMNS:
        if k == "wall_s":
            continue
        if k == "phase":
            assert ra[k] == rb[k]
        else:
            assert float(rb[k]) == pytest.approx(float(ra[k]), rel=1e-12, abs=1e-14), k


def test_resume_reproduces_an_uninterrupted_run(tmp_path, monkeypatch):
    """Stopped after 3 steps (checkpoints every 2) and resumed: the same steps.csv.

    The resume recomputes step 3: its first row goes to steps_superseded.csv.

    Everything but the wall time agrees to 1e-12 relative (same operations in the same order:
    bit-identical in practice). With every step counted hard (`keep_hard_newton` = -1), each
    step keeps the checkpoint before it in hard_steps/; resumed from such a copy, as
    benchmarks/replay.py does, the step is the uninterrupted run's again. The run and each
    copy hold the mesh file the checkpoints were written on (mesh/, the cache's bytes), and
    the copy resumes on it with an empty mesh cache: it reads no cache and builds no mesh.
    """
    sc = small_stretch()
    full, out_full = run(tmp_path, "full", sc, checkpoint_every=2,
                         options=SolverOptions.from_scene(sc, keep_hard_newton=-1))
    kept = sorted(p.name for p in (out_full / "hard_steps").iterdir())
    assert kept == [f"step_{k:05d}" for k in range(1, 9)]
    why = json.loads((out_full / "hard_steps" / "step_00003" / "why.json").read_text())
    assert why["checkpoint_step"] == 2 and why["step"] == 3  # checkpoints at 0, 2, 4, ...
    name = f"ferrogel-{sc.geometry_hash()}"
    cached = meshing.mesh_file(sc).read_bytes()
    for d in (out_full, out_full / "hard_steps" / "step_00003"):
        assert sorted(p.name for p in (d / "mesh").iterdir()) == [f"{name}.json", f"{name}.msh"]
        assert (d / "mesh" / f"{name}.msh").read_bytes() == cached
    copy = tmp_path / "copy"
    shutil.copytree(out_full / "hard_steps" / "step_00003", copy)
    with monkeypatch.context() as m:
        m.setenv("FERROFEM_MESH_DIR", str(tmp_path / "empty_cache"))
        replayed = run_stretch(sc, copy, MPI.COMM_WORLD, resume=True, stop_after=3,
                               keep_hard=False)
    assert not (tmp_path / "empty_cache").exists()
    assert replayed["status"].startswith("interrupted")
    a = read_steps(out_full / "steps.csv")
    b = read_steps(copy / "steps.csv")
    assert len(b) == 4 and not (copy / "hard_steps").exists()
    _same_rows(a[3], b[3])
    part, out = run(tmp_path, "part", sc, checkpoint_every=2, stop_after=3)
    assert part["status"].startswith("interrupted")
    assert len(read_steps(out / "steps.csv")) == 4  # steps 0..3 written before the stop
    again, _ = run(tmp_path, "part", sc, checkpoint_every=2, resume=True)
    assert again["status"] == "completed"
    assert part["superseded_steps"] == 0 and again["superseded_steps"] == 1
    assert again["superseded_attempts"] == 0
    a, b = read_steps(out_full / "steps.csv"), read_steps(out / "steps.csv")
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        _same_rows(ra, rb)
    # the row of step 3, recomputed from the checkpoint of step 2, is set aside, not lost
    with open(out / "steps_superseded.csv") as f:
        gone = list(csv.DictReader(f))
    assert [r["step"] for r in gone] == ["3"] and gone[0]["resumed_at"]
    _same_rows(a[3], gone[0])


def test_a_row_torn_by_a_crash_is_set_aside_on_resume(tmp_path, caplog):
    """A crash while steps.csv's row was written leaves a torn last row, no line end.

    The resume sets it aside in steps_superseded.csv with the rows after the checkpoint, so
    that its own rows do not continue the torn line: steps.csv ends as the uninterrupted
    run's (checked on every column but the wall time).
    """
    sc = small_stretch()
    full, out_full = run(tmp_path, "full", sc)
    _, out = run(tmp_path, "part", sc, checkpoint_every=2, stop_after=3)
    with open(out / "steps.csv", "a") as f:
        f.write("4,1,load,0.1,12.3")  # step 4's row, cut by the crash
    with caplog.at_level(logging.WARNING, logger="ferrofem.records"):
        again, _ = run(tmp_path, "part", sc, checkpoint_every=2, resume=True)
    assert again["status"] == "completed"
    assert any("torn row" in r.getMessage() for r in caplog.records)
    a, b = read_steps(out_full / "steps.csv"), read_steps(out / "steps.csv")
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        _same_rows(ra, rb)
    with open(out / "steps_superseded.csv") as f:
        gone = [line.split(",")[:2] for line in f.read().splitlines()[1:]]
    assert gone == [["3", "1"], ["4", "1"]]


def test_drop_beyond_sets_aside_a_torn_prefix_that_reads_as_an_early_step(tmp_path):
    """Step 12's row cut after its "1" reads as step 1, before the checkpoint at 10.

    By its step number it would be kept; by its width it is set aside, padded so that the
    resume's time stays in its column, and the attempts' total still counts it (its cost
    unknown). A torn header alone is removed (the resumed run writes it anew).
    """
    from ferrofem.records import ATTEMPT_COLUMNS, RunRecords

    rec = RunRecords(tmp_path, MPI.COMM_SELF)
    steps = "".join(f"{k}," + ",".join(["0"] * (len(STEP_COLUMNS) - 1)) + "\n"
                    for k in range(12))
    (tmp_path / "steps.csv").write_text(",".join(STEP_COLUMNS) + "\n" + steps + "1")
    (tmp_path / "attempts.csv").write_text(",".join(ATTEMPT_COLUMNS) + "\r\n"
                                           + "11,1,load,0.1,0.11,0.01,2.5,3,1,x\r\n4,1,lo")
    rec.drop_beyond(10)
    kept = read_steps(tmp_path / "steps.csv")
    assert [r["step"] for r in kept] == [str(k) for k in range(11)]
    with open(tmp_path / "steps_superseded.csv", newline="") as f:
        gone = list(csv.DictReader(f))
    assert [r["step"] for r in gone] == ["11", "1"]
    assert gone[1]["resumed_at"] and gone[1]["force"] == ""
    assert rec.attempts_total("attempts_superseded.csv") == (2, 2.5)
    assert rec.rows("attempts.csv") == 0
    (tmp_path / "face_reactions.csv").write_text("step,x0_fx")  # torn header
    rec.drop_beyond(0)
    assert not (tmp_path / "face_reactions.csv").exists()


def test_slow_steps_are_checkpointed_by_wall_time(tmp_path):
    """`checkpoint_minutes`: a checkpoint after the first step that long after the last.

    With `checkpoint_every` = 100 a run stopped after 3 steps has its checkpoint at step 0
    by steps alone; with `checkpoint_minutes` = 0 (every step is late) at step 3, and its
    resume recomputes nothing and ends with the uninterrupted run's steps.
    """
    sc = small_stretch()
    full, out_full = run(tmp_path, "full", sc)

    def checkpoint_step(out):
        meta = json.loads((out / "checkpoint" / "meta.json").read_text())
        return meta["progress"]["step"]

    _, out = run(tmp_path, "steps", sc, checkpoint_every=100, checkpoint_minutes=None,
                 stop_after=3)
    assert checkpoint_step(out) == 0
    part, out = run(tmp_path, "timed", sc, checkpoint_every=100, checkpoint_minutes=0.0,
                    stop_after=3)
    assert part["status"].startswith("interrupted") and checkpoint_step(out) == 3
    again, _ = run(tmp_path, "timed", sc, checkpoint_every=100, checkpoint_minutes=0.0,
                   resume=True)
    assert again["status"] == "completed" and again["superseded_steps"] == 0
    a, b = read_steps(out_full / "steps.csv"), read_steps(out / "steps.csv")
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        _same_rows(ra, rb)


def _setup_case(kind):
    """A stretch of one step whose set-up makes several checkpoints (`kind`: ramp or fire)."""
    sc = small_stretch(max_strain=0.025, step=0.025)
    if kind == "ramp":
        sc = sc.replace(magnetics={"coupling": "free", "moment": 10.0,
                                   "field": [0.0, 20.0, 0.0]})
        return sc, SolverOptions.from_scene(sc, ramp_descent=False, ramp_stage_it=2)
    sc = sc.replace(magnetics={"coupling": "cov-aligned", "moment": 3.0,
                               "field": [0.0, 3.0, 0.0], "apply_field": "fire"})
    return sc, SolverOptions.from_scene(sc, switch_fire_rtol=1e-3, fire_save_every=200)


def _set_up_path(caplog) -> list[str]:
    """The set-up's accepted ramp stages and FIRE's end, as logged (then cleared)."""
    lines = [r.getMessage() for r in caplog.records if r.name == "ferrofem.continuation"
             and (re.match(r"(moment|field) fraction", r.getMessage())
                  or r.getMessage().startswith("field switched on"))]
    caplog.clear()
    return lines


@pytest.mark.parametrize("kind,stops", [("ramp", (1, 3, 5)), ("fire", (4,))])
def test_a_run_stopped_in_its_set_up_resumes_to_the_same_steps(tmp_path, kind, stops, caplog):
    """Stopped at checkpoints of the set-up and resumed: the uninterrupted run's steps.csv.

    The set-up saves a checkpoint (phase "setup") after each accepted ramp stage short of
    the end, before the prescriptions, before the field, and every ``fire_save_every`` FIRE
    steps; a resume goes on from it. "ramp": free moments, m = 10, B = 20 B0 ∥ y, Newton
    capped at 2 iterations per stage so that both ramps take several stages (measured: the
    moments at 1/2, the field at 1/16, 3/16, 7/16, 15/16); stops 1, 3, 5 are the moment
    ramp's stage, before the field, and the field ramp's second stage. "fire": cov⇉, m = 3,
    B = 3 B0 ∥ y switched on at once, FIRE to 1e-3 relative (1631 steps), saved every 200;
    stop 4 is FIRE's step 400. Required: the stopped run has no row and says where it
    stopped; the resumed run's rows equal the uninterrupted run's to 1e-10 of each column's
    scale (the same operations from the same state: a ramp goes on from its accepted stage,
    FIRE from its saved velocity and scalars; measured: equal but for the step-0 clamp
    forces, zero to 2e-10 F0, which differ by 1e-14), Newton iterations and counts aside (they
    count this process's solves: fewer residuals than the whole set-up, the proof that it
    went on rather than started again), and nothing is superseded. The path too: the
    resumed set-up's accepted ramp stages (fraction, iterations) are the last ones of the
    uninterrupted run's, and FIRE ends after the same number of steps (a ramp restarted
    at its full step, or FIRE with its velocity lost, would end in the same minimum by
    another path).
    """
    caplog.set_level(logging.INFO, logger="ferrofem.continuation")
    sc, opts = _setup_case(kind)
    full, out_full = run(tmp_path, "full", sc, options=opts)
    assert full["status"] == "completed"
    ref = read_steps(out_full / "steps.csv")
    path_full = _set_up_path(caplog)
    assert len(path_full) >= (6 if kind == "ramp" else 1), path_full
    for k in stops:
        part, out = run(tmp_path, f"stop{k}", sc, options=opts, stop_in_setup=k)
        _set_up_path(caplog)
        assert part["status"].startswith("interrupted in the set-up"), part["status"]
        assert not (out / "steps.csv").exists() or not read_steps(out / "steps.csv")
        meta = json.loads((out / "checkpoint" / "meta.json").read_text())
        assert meta["progress"]["phase"] == "setup"
        again, _ = run(tmp_path, f"stop{k}", sc, options=opts, resume=True)
        assert again["status"] == "completed" and again["superseded_steps"] == 0
        path = _set_up_path(caplog)
        assert path and path == path_full[-len(path):], (k, path, path_full)
        if kind == "ramp":
            assert len(path) < len(path_full)
        rows = read_steps(out / "steps.csv")
        assert len(rows) == len(ref)
        # it went on from the checkpoint: fewer residuals than the whole set-up took
        assert int(rows[0]["residuals"]) < int(ref[0]["residuals"]), (rows[0], ref[0])
        assert [r["phase"] for r in rows] == [r["phase"] for r in ref]
        for col in STEP_COLUMNS:
            if col in ("phase", "wall_s", "newton_its", "residuals", "jacobians"):
                continue
            x, y = column(ref, col), column(rows, col)
            # relative to the column's scale: the forces are 0 at step 0 up to round-off
            assert np.abs(x - y).max() <= 1e-10 * max(np.abs(x).max(), 1e-3), (col, x, y)


def test_a_relax_stopped_in_its_set_up_resumes_to_the_same_state(tmp_path):
    """A relax run's set-up is checkpointed as a stretch's: stopped, resumed, the same state.

    The "ramp" case above as one equilibrium (the scene's 1 % clamp displacement), stopped
    at its fifth checkpoint (in the field ramp) and resumed: the energies and
    every particle's state equal the uninterrupted run's to 1e-10 of their scale, with
    fewer solves in the resumed process.
    """
    from ferrofem.run import run_relax

    sc, opts = _setup_case("ramp")
    sc = load_scene(SCENES / "two_chains.toml").replace(
        mesh={"size": 0.5, "far_size": 1.0}, magnetics=sc.magnetics)
    full = run_relax(sc, tmp_path / "full", MPI.COMM_WORLD, options=opts)
    part = run_relax(sc, tmp_path / "part", MPI.COMM_WORLD, options=opts, stop_in_setup=5)
    assert part["status"].startswith("interrupted in the set-up (field: fraction"), part["status"]
    again = run_relax(sc, tmp_path / "part", MPI.COMM_WORLD, options=opts, resume=True)
    assert again["status"] == full["status"] == "converged"
    for k in ("energy_total", "energy_elastic", "energy_dipole", "energy_zeeman"):
        assert again[k] == pytest.approx(full[k], rel=1e-10, abs=1e-10 * abs(full["energy_total"]))
    assert len(again["convergence"]) < len(full["convergence"])

    def particles(d):
        with open(d / "particles.csv") as f:
            return np.array([[float(v) for v in r.values()] for r in csv.DictReader(f)])

    a, b = particles(tmp_path / "full"), particles(tmp_path / "part")
    assert np.abs(a - b).max() <= 1e-10 * max(np.abs(a).max(), 1.0)


def test_a_resume_restores_the_prescribed_face_values(tmp_path):
    """A face displacement (not in z: `relax` ramps it) survives a resume.

    A cov particle in a block stretched by 2 % through its x1 face, then turned by a field:
    stopped before the field (its second set-up checkpoint, after the face is prescribed)
    and resumed, the state must be the uninterrupted run's (energy to 1e-10). Resumed with
    the face back at 0 (as before the face values were saved), the energy is −0.0102
    against 0.0172.
    """
    from ferrofem.run import run_relax
    from ferrofem.scene import scene_from_dict

    L = 5.0
    sc = scene_from_dict({
        "matrix": {"size": [L, L, L], "poisson_ratio": 0.3},
        "particle": [{"center": [L / 2] * 3}],
        "magnetics": {"coupling": "cov-aligned", "moment": 1.0, "field": [0.0, 0.5, 0.0]},
        "mesh": {"size": 0.6, "far_size": 1.2},
        "load": {"face": [{"face": "x0", "ux": 0.0}, {"face": "y0", "uy": 0.0},
                          {"face": "z0", "uz": 0.0}, {"face": "x1", "ux": 0.02 * L}]}})
    full = run_relax(sc, tmp_path / "full", MPI.COMM_WORLD)
    part = run_relax(sc, tmp_path / "part", MPI.COMM_WORLD, stop_in_setup=2)
    assert part["status"] == "interrupted in the set-up (before field)", part["status"]
    again = run_relax(sc, tmp_path / "part", MPI.COMM_WORLD, resume=True)
    assert again["status"] == "converged"
    assert again["energy_total"] == pytest.approx(full["energy_total"], rel=1e-10)
    assert again["face_reactions"]["x1"][0] == pytest.approx(full["face_reactions"]["x1"][0],
                                                            rel=1e-8)


def test_resume_refuses_another_scene_by_its_keys_before_meshing(tmp_path, monkeypatch):
    """A resume with another scene names the changed keys, and builds no mesh first.

    (A changed far_size is another geometry: its mesh would have been built and cached
    before the refusal.) The run's scene.toml stays the original's.
    """
    cache = tmp_path / "cache"
    monkeypatch.setenv("FERROFEM_MESH_DIR", str(cache))
    sc = small_stretch()
    run(tmp_path, "x", sc, stop_after=1)
    meshes = sorted(cache.glob("*.msh"))
    other = small_stretch(max_strain=0.2).replace(mesh={"size": 0.5, "far_size": 1.5})
    with pytest.raises(RuntimeError, match="scene differs") as err:
        run_stretch(other, tmp_path / "x", MPI.COMM_WORLD, resume=True)
    assert "load.max_strain: 0.1 -> 0.2" in str(err.value)
    assert "mesh.far_size: 1.0 -> 1.5" in str(err.value)
    assert sorted(cache.glob("*.msh")) == meshes
    assert (tmp_path / "x" / "scene.toml").read_text() == sc.to_toml()


@pytest.mark.parametrize("damage", ["meta.json", "z_rank0.npy"])
def test_resume_names_a_broken_checkpoint_file(tmp_path, damage):
    """A checkpoint file cut short (a full disk, a copy interrupted): a ResumeError naming it."""
    from ferrofem.checkpoints import ResumeError

    sc = small_stretch()
    run(tmp_path, "x", sc, stop_after=1)
    f = tmp_path / "x" / "checkpoint" / damage
    f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])
    with pytest.raises(ResumeError, match=f"{damage} is unreadable"):
        run_stretch(sc, tmp_path / "x", MPI.COMM_WORLD, resume=True)


def test_resume_refuses_a_checkpoint_of_another_mesh(tmp_path):
    """A checkpoint records its mesh (cells, vertices, worst quality); another one is named.

    Here the record is altered (a rebuilt HXT mesh differs in such numbers); without it the
    resume would go on with the checkpoint's unknowns on the wrong mesh, or fail later with
    a mismatched vector size.
    """
    sc = small_stretch()
    run(tmp_path, "x", sc, stop_after=1)
    meta_path = tmp_path / "x" / "checkpoint" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["mesh"]["cells"] += 1
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(RuntimeError, match="another mesh"):
        run_stretch(sc, tmp_path / "x", MPI.COMM_WORLD, resume=True)


BASE = """[matrix]
size = [12.5, 6.4, 5.2]
[[particle]]
center = [3.0, 3.0, 2.6]
[[particle]]
center = [6.0, 3.0, 2.6]
"""
STRETCH = '[load]\nkind = "stretch"\n'


@pytest.mark.parametrize("text, words", [
    (BASE.replace("6.0, 3.0", "4.0, 3.0"), ["overlap"]),
    (BASE.replace("6.0, 3.0, 2.6", "12.0, 3.0, 2.6"), ["outside the box"]),
    (BASE.replace("3.0, 3.0, 2.6", "1.05, 3.0, 2.6"), ["too close to wall"]),
    ("[matrix]\nsize = [10.0, 5.0, 5.0]\n[chains]\ncount = 12\nlength = 8\n", ["x extent"]),
    (BASE.replace("[matrix]\n", "[matrix]\npoisson_ratio = 0.5\n"),
     ["poisson_ratio = 0.5", "mesh.formulation"]),
    (BASE.replace("[matrix]\n", "[matrix]\npoisson_ratio = 0.6\n"), ["poisson_ratio", "<= 0.5"]),
    (BASE.replace("[matrix]\n", "[matrix]\nyoungs_modulus = 0.0\n"), ["youngs_modulus"]),
    (BASE + STRETCH + "max_strain = 0.0\n", ["load.max_strain", "> 0"]),
    (BASE + STRETCH + "step = 0.0\n", ["load.step", "> 0"]),
    (BASE + STRETCH + "max_strain = 0.5\nstep = 0.6\n", ["load.step", "max_strain"]),
    (BASE + "[mesh]\nsize = 1.0\n", ["mesh.size", "radius"]),
    (BASE + '[magnetics]\ncoupling = "foo"\n', ["magnetics.coupling", "one of"]),
    (BASE + "[magnetics]\nfield = [1.0, 0.0]\n", ["magnetics.field", "3 numbers"]),
    (BASE + STRETCH + "kinds = 1\n", ["load.kinds", "unknown key"]),
    (BASE.split("[[particle]]")[0] + STRETCH, ["needs particles in both"]),
])
def test_bad_stretch_input_is_named_before_any_work(text, words):
    """Issue 4's list of bad inputs: each one fails in the scene loader, naming the problem."""
    from ferrofem.scene import SceneError, load_scene_string

    with pytest.raises(SceneError) as err:
        load_scene_string(text)
    for w in words:
        assert w in str(err.value), (w, str(err.value))


def _finite_rows(out):
    rows = read_steps(out / "steps.csv")
    for r in rows:
        for k in STEP_COLUMNS:
            if k != "phase":
                assert np.isfinite(float(r[k])), (k, r)
    return rows


def test_extreme_strain_completes_or_stops_cleanly(tmp_path):
    """200 % on a coarse P1 mesh: cells near the clamps invert first (measured: at ≈ 44 %).

    The run must then stop with a message naming the inverted cells, keep every accepted
    step (all finite, all with det F > 0 and verified stable), leave a checkpoint, and be
    resumable; it must never accept a state with inverted cells or NaN.
    """
    sc = small_stretch(max_strain=2.0, step=0.25)
    s, out = run(tmp_path, "x", sc)
    rows = _finite_rows(out)
    assert s["status"] == "completed" or (s["status"].startswith("stopped")
                                          and "inverted cells" in s["status"])
    assert all(float(r["min_J"]) > 0 for r in rows)
    assert all(r["stable"] == "1" for r in rows)
    assert (out / "checkpoint" / "meta.json").exists()


def test_magnetised_chain_shows_detachment_drops(tmp_path):
    """cov-aligned chain, m = 10 (scenes/detachment.toml): the clamp force falls on loading.

    The moments pre-compress both gaps (0.5R → 0.06R) alike. Stretching first works against
    the attraction (steep rise), then one gap detaches while the other closes and the force
    falls while the strain grows. Measured on 10 fresh HXT builds of the scene's mesh (P1,
    size 0.15): the peak, 18.9–20.5 F0, at 8 or 10 % strain; at 20 % the force is 0.65–0.78
    of it, one gap 0.78–0.79R and the other 0.12–0.16R; unloading retraces loading to
    4e-9 F0 (the detachment is continuous on this mesh). Required: the peak within 4–14 %,
    the force at 20 % below 0.85 of it, the gaps equal to 0.01R at the first step (the
    symmetric, compressed chain) and at 20 % one above 0.6R and the other below 0.25R (one
    gap detached, not both opening), unloading within 1e-6 of the peak of loading (the
    forces converge to 1e-8 relative), and every accepted state a verified minimum with
    det F > 0. At m = 4 the curve rises monotonically (no detachment) and this test fails.
    """
    sc = load_scene(SCENES / "detachment.toml")
    sc = sc.replace(load={"kind": "stretch", "max_strain": 0.3, "step": 0.02, "cycles": 1})
    s, out = run(tmp_path, "d", sc)
    rows = _finite_rows(out)
    assert s["status"] == "completed"
    assert all(r["stable"] == "1" and r["negative_eigs"] == "0" for r in rows)
    assert all(float(r["min_J"]) > 0 for r in rows)
    load = [i for i, r in enumerate(rows) if r["phase"] in ("equilibrate", "load")]
    unload = [i for i, r in enumerate(rows) if r["phase"] == "unload"]
    eps, F = column(rows, "strain"), column(rows, "force")
    assert np.all(np.diff(eps[load]) > 0)
    peak = load[int(np.argmax(F[load]))]
    assert 0.04 <= eps[peak] <= 0.14, eps[peak]
    at20 = load[int(np.argmin(abs(eps[load] - 0.2)))]
    assert abs(eps[at20] - 0.2) < 0.011  # the nearest state to 20 % (steps of 2 %, or less)
    assert F[at20] < 0.85 * F[peak], (F[at20], F[peak])

    def gaps(i):
        st = np.load(out / "states" / f"step_{i:05d}.npz")
        x = (st["centers"] + st["U"])[:, 0]
        return np.diff(np.sort(x)) - 2.0

    g1, g20 = gaps(load[1]), gaps(at20)
    assert abs(g1[0] - g1[1]) < 0.01, g1
    assert g20.max() > 0.6 and g20.min() < 0.25, g20
    on_load = {round(e, 9): f for e, f in zip(eps[load], F[load], strict=True)}
    common = [i for i in unload if round(eps[i], 9) in on_load]
    assert len(common) >= len(unload) // 2, "the branches share too few strains"
    assert max(abs(F[i] - on_load[round(eps[i], 9)]) for i in common) < 1e-6 * F[peak]


@pytest.mark.slow
def test_strong_perpendicular_field_free_saddle_escaped(tmp_path):
    """Free moments, m = 10, B = 20 B0 ∥ y: a saddle at the equilibration is escaped.

    Measured: two negative eigenvalues, escaped with the energy going from −1210 to −1612;
    every accepted state is then stable. The saddle lies on the path of uncapped ramp
    stages (the field in one stage); with the default cap (`ramp_stage_it`) the ramp is
    halved and ends in a minimum directly, so the cap is lifted, and Newton solves the
    stages (not the descent, `ramp_descent`, which only goes downhill), to test the escape.
    """
    sc = small_stretch(max_strain=0.2, step=0.1).replace(
        magnetics={"coupling": "free", "moment": 10.0, "field": [0.0, 20.0, 0.0]})
    # the saddle lies on Newton's path
    s, out = run(tmp_path, "f", sc, options=SolverOptions.from_scene(
        sc, ramp_stage_it=1000, ramp_descent=False))
    rows = _finite_rows(out)
    assert s["status"] == "completed"
    assert all(r["stable"] == "1" for r in rows)
    # the saddle is escaped with the clamps free, so the unstretched state carries no clamp
    # force (escaping after fixing the clamps left 11 F0 there in a quick-sample run)
    if int(rows[0]["negative_eigs"]) == 0:  # seen once in 9 runs (HXT meshes differ)
        pytest.skip("this mesh's ramp reached a minimum without the saddle")
    assert int(rows[0]["escaped"]) == 1
    F = column(rows, "force")
    assert abs(F[0]) <= 1e-6 * np.abs(F).max(), F[:3]


def test_near_incompressible_limit_converges_stable(tmp_path):
    """ν = 0.4999 (λ/μ = 5000): each step converges to a verified minimum, never NaN.

    The P1 forces there are locked (measured: ~20× those at ν = 0.495 at 10 %; docs/accuracy.md
    says to use P2 near the limit). This checks that the numerics survive, not the modulus.
    Reversibility is not asserted: on one of the (not bit-reproducible) HXT meshes, unloading
    to 5 % ended in another stable P1 state (747 F0 against 512 F0 on loading). That is a
    locking artefact of P1 at this ν, noted for the mesh/degree study.
    """
    sc = small_stretch(max_strain=0.1, step=0.05)
    sc = sc.replace(matrix={"size": list(sc.matrix.size), "poisson_ratio": 0.4999})
    s, out = run(tmp_path, "nu", sc)
    rows = _finite_rows(out)
    assert s["status"] == "completed"
    assert all(r["stable"] == "1" for r in rows)
    assert all(0.0 < float(r["min_J"]) for r in rows)
    assert column(rows, "force")[2] > 0


def _kill_after(cmd, out, lines: int) -> None:
    """Start `cmd`; SIGKILL it once out/steps.csv has `lines` lines (header included).

    Asserts that it was still running when killed: a real interruption.
    """
    import signal
    import subprocess
    import time

    proc = subprocess.Popen(cmd)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        p = out / "steps.csv"
        if p.exists() and len(p.read_text().splitlines()) >= lines:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_steps(tmp_path):
    """A real interruption: `ferrofem run` killed (SIGKILL) mid-run, then --resume."""
    import subprocess
    import sys

    sc = small_stretch(max_strain=0.1, step=0.0125)
    scene = tmp_path / "s.toml"
    scene.write_text(sc.to_toml())
    full, out_full = run(tmp_path, "full", sc, checkpoint_every=2)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "ferrofem.cli", "run", str(scene), "--out", str(out),
           "--quiet", "--checkpoint-every", "2"]
    _kill_after(cmd, out, 8)
    assert len(read_steps(out / "steps.csv")) < len(read_steps(out_full / "steps.csv"))
    assert subprocess.run(cmd + ["--resume"]).returncode == 0
    a, b = read_steps(out_full / "steps.csv"), read_steps(out / "steps.csv")
    assert [r["strain"] for r in a] == [r["strain"] for r in b]
    for k in ("force", "energy_total", "S_r", "min_J"):
        assert np.allclose(column(a, k), column(b, k), rtol=1e-12, atol=1e-14), k


def test_inverted_cells_refused_unless_allowed(tmp_path):
    """cov⇉ chains turned by B_y = 8 B0 on a coarse mesh: gap cells invert in the field ramp.

    By default that state is refused (the run stops and names the cells, nothing accepted
    with det F ≤ 0); with `solver.allow_inverted` (the paper's practice) the run completes,
    counts the inverted cells per step and stays finite. Measured on four meshes: refused at
    16–30 % of the field ramp (B = 2.4 B0 at most, so B = 8 is far from the threshold;
    B = 2 and 5 were not: some meshes got through), 55–68 inverted cells when allowed.
    """
    sc = tiny_sample(max_strain=0.06, step=0.03, coupling="cov-aligned",
                     field=[0.0, 8.0, 0.0]).replace(solver={"allow_inverted": False})
    s, out = run(tmp_path, "refused", sc)
    assert s["status"].startswith("stopped") and "inverted cells" in s["status"]
    assert all(float(r["min_J"]) > 0 for r in read_steps(out / "steps.csv")) if (
        out / "steps.csv").exists() else True
    s, out = run(tmp_path, "allowed", sc.replace(solver={"allow_inverted": True}))
    assert s["status"] == "completed"
    rows = _finite_rows(out)
    assert max(int(r["inverted_cells"]) for r in rows) > 0
    assert min(float(r["min_J"]) for r in rows) <= 0


def test_chord_iterations_reach_newtons_equilibrium(tmp_path):
    """Chord iterations (kept or refreshed factorisations) give Newton's states, cheaper.

    A magnetised tiny sample (cov-aligned, m = 10) stretched in 2 % steps four ways: Newton
    only (chord_max_it = 0), the default chord iterations, chord_max_it = 2 (too few to
    converge: Newton finishes), these three without L-BFGS (lbfgs_max_it = 0), and
    chord_max_it = 2 followed by L-BFGS (the default lbfgs_max_it), which finishes instead of
    Newton. All stop at the same residual tolerance (atol 1e-10 F0), so forces, energies
    and order parameters agree to 1e-6 relative (1e4 times the tolerance-level difference).
    Newton assembles one Jacobian per iteration plus the stability check's; a step the chord
    iterations finish alone assembles the stability check's plus one per refresh, and over
    the run fewer than 60 % of Newton's.
    """
    CHORD_REFRESHES = SolverOptions().chord_refreshes

    base = tiny_sample(max_strain=0.06, step=0.02, coupling="cov-aligned")
    rows = {}
    for name, n, qn in (("newton", 0, 0), ("chord", 50, 0), ("short", 2, 0), ("qn", 2, None)):
        sc = base.replace(solver={**base.to_dict()["solver"], "chord_max_it": n,
                                  "lbfgs_max_it": qn})
        summary, out = run(tmp_path, name, sc, check_stability=True)
        assert summary["status"] == "completed", summary["status"]
        rows[name] = read_steps(out / "steps.csv")
    for name in ("chord", "short", "qn"):
        assert len(rows[name]) == len(rows["newton"])
        for key in ("force", "energy_total", "S_m", "S_r", "energy_dipole"):
            a, b = column(rows["newton"], key), column(rows[name], key)
            assert np.allclose(b, a, rtol=1e-6, atol=1e-9), (name, key, a, b)
    newton, chord, short = (rows[k][1:] for k in ("newton", "chord", "short"))
    assert all(int(r["chord_its"]) == 0 and int(r["newton_its"]) >= 2 for r in newton)
    assert all(int(r["jacobians"]) == int(r["newton_its"]) + 1 for r in newton[1:])
    alone = [r for r in chord if int(r["newton_its"]) == 0]
    info = [(r["newton_its"], r["chord_its"], r["jacobians"]) for r in chord]
    assert len(alone) >= len(chord) // 2, info
    assert all(int(r["chord_its"]) > 0 and 1 <= int(r["jacobians"]) <= 1 + CHORD_REFRESHES
               for r in alone), info
    assert any(int(r["jacobians"]) == 1 for r in alone), info
    jac = {k: column(v, "jacobians").sum() for k, v in (("newton", newton), ("chord", chord))}
    assert jac["chord"] < 0.6 * jac["newton"], (jac, info)
    assert all(int(r["chord_its"]) <= 2 and int(r["newton_its"]) >= 1 for r in short)
    # L-BFGS after the 2 chord iterations (H₀ the kept factorisation) finishes every step
    # without Newton: the stability check's Jacobian only (measured: 8 L-BFGS iterations each)
    qn = rows["qn"][1:]
    info = [(r["newton_its"], r["chord_its"], r["jacobians"]) for r in qn]
    assert all(int(r["newton_its"]) == 0 and int(r["jacobians"]) == 1
               and int(r["chord_its"]) > 2 for r in qn), info



def test_lbfgs_extension_projects_the_goal_from_the_recent_rate():
    """At its limit L-BFGS gets lbfgs_extend more iterations iff its rate reaches the goal.

    Geometric histories: at 0.7 per iteration and 3 × the goal, ln 3 / ln(1/0.7) = 3.1
    iterations are needed (granted); at 0.98 and 1e3 × the goal, 342 (refused); a residual
    that stalls or grows, or a single iteration, is refused.
    """
    from ferrofem.quasinewton import Lbfgs

    def geometric(rate, n, end):
        return [end / rate ** (n - k) for k in range(n + 1)]

    opts = SolverOptions()
    ext = Lbfgs(None, opts).extension
    assert ext(geometric(0.7, 40, 3e-9), 1e-9) == opts.lbfgs_extend > 0
    assert ext(geometric(0.98, 40, 1e-6), 1e-9) == 0
    assert ext(geometric(1.0, 40, 1e-6), 1e-9) == 0
    assert ext(geometric(1.1, 40, 1e-6), 1e-9) == 0
    assert ext([1.0, 0.1], 1e-2) == 0
    # fewer iterations than the window: the rate of all of them
    assert ext(geometric(0.5, 3, 4e-9), 1e-9) == opts.lbfgs_extend
    # the window is the recent rate: fast at first, then at 0.98 per iteration
    slow_tail = geometric(0.1, 30, 1e-3)[:-1] + geometric(0.98, 10, 1e-4)
    assert ext(slow_tail, 1e-9) == 0


def _cut_lbfgs_runs(tmp_path, lbfgs_max_it, knob, variants, caplog=None, **fixed):
    """Runs with L-BFGS cut at `lbfgs_max_it`, one per (name, value) of the option `knob`.

    The magnetised tiny sample of the chord test, 2 chord iterations, then L-BFGS; `fixed`
    sets further options. Returns {name: rows after the equilibration}; all variants reach
    the same states to the solver's tolerance (asserted). With `caplog`, also {name: per step
    after the equilibration, whether L-BFGS was granted its extension (`Lbfgs.extension`'s
    message)}.
    """
    base = tiny_sample(max_strain=0.06, step=0.02, coupling="cov-aligned")
    sc = base.replace(solver={**base.to_dict()["solver"], "chord_max_it": 2,
                              "lbfgs_max_it": lbfgs_max_it})
    rows, granted = {}, {}
    if caplog is not None:
        caplog.set_level(logging.INFO, logger="ferrofem")
    for name, value in variants:
        if caplog is not None:
            caplog.clear()
        summary, out = run(tmp_path, name, sc, check_stability=True,
                           options=SolverOptions.from_scene(sc, **{knob: value}, **fixed))
        assert summary["status"] == "completed", summary["status"]
        rows[name] = read_steps(out / "steps.csv")
        if caplog is not None:  # the solver's messages of a step come before its line
            flags, now = [], False
            for rec in caplog.records:
                msg = rec.getMessage()
                if rec.name == "ferrofem.quasinewton" and "more (the goal" in msg:
                    now = True
                elif rec.name == "ferrofem.protocol" and re.match(r"step +\d+ cycle", msg):
                    flags.append(now)
                    now = False
            assert len(flags) == len(rows[name]), (flags, len(rows[name]))
            granted[name] = flags[1:]
    first, *others = rows.values()
    for other in others:
        assert len(other) == len(first) >= 4
        for key in ("force", "energy_total", "S_m"):
            a, b = column(first, key), column(other, key)
            assert np.allclose(b, a, rtol=1e-6, atol=1e-9), (key, a, b)
    rows = {name: r[1:] for name, r in rows.items()}
    return rows if caplog is None else (rows, granted)


def test_lbfgs_near_the_goal_finishes_instead_of_newton(tmp_path, caplog):
    """L-BFGS cut at 4 iterations: extended, it finishes the steps without Newton.

    2 chord iterations, then L-BFGS limited to 4 iterations (it needs about 8), no restarts.
    Without the extension each step ends with a Newton iteration (its Jacobian, 2 a step
    with the stability check's). With it, every step whose residual's rate projects the goal
    within lbfgs_extend is granted the extension and needs no Newton (the stability check's
    Jacobian only); the states are the same to the solver's tolerance. Whether a step is
    granted depends on the mesh build: on one build of 15 the load reversal's L-BFGS was at
    ‖r‖ = 4e-2 after its 4 iterations, too far for the rate to project the goal, and Newton
    finished it in both runs. So the test asks for the extension on most steps (≥ 4 of 6),
    no Newton wherever it was granted, and Newton wherever it was not.
    """
    rows, granted = _cut_lbfgs_runs(tmp_path, 4, "lbfgs_extend",
                                    (("cut", 0), ("extended", SolverOptions().lbfgs_extend)),
                                    caplog, lbfgs_restarts=0)
    info = {k: [(r["newton_its"], r["jacobians"], r["chord_its"]) for r in v]
            for k, v in rows.items()}
    info["granted"] = granted["extended"]
    assert not any(granted["cut"]), info
    assert all(int(r["newton_its"]) >= 1 and int(r["jacobians"]) >= 2
               for r in rows["cut"]), info
    assert sum(granted["extended"]) >= 4, info
    for r, g in zip(rows["extended"], granted["extended"], strict=True):
        if g:
            assert int(r["newton_its"]) == 0 and int(r["jacobians"]) == 1 \
                and int(r["chord_its"]) > 2 + 4, info
        else:
            assert int(r["newton_its"]) >= 1, info


def test_lbfgs_stopped_far_from_the_goal_restarts_from_a_fresh_h0(tmp_path):
    """L-BFGS cut at 2 iterations (no extension): restarted from K_z, it finishes the steps.

    With lbfgs_restarts = 0 each step ends with Newton; with 2 restarts L-BFGS from
    H₀ = K_z⁻¹ at the state it reached finishes without Newton. Each restart assembles one
    Jacobian (a step then makes 1 + its restarts, the stability check's included), and the
    states are the same to the solver's tolerance.
    """
    rows = _cut_lbfgs_runs(tmp_path, 2, "lbfgs_restarts", (("newton", 0), ("restarted", 2)),
                           lbfgs_extend=0)
    assert all(int(r["newton_its"]) >= 1 for r in rows["newton"])
    info = [(r["newton_its"], r["chord_its"], r["jacobians"]) for r in rows["restarted"]]
    assert all(int(r["newton_its"]) == 0 and 2 <= int(r["jacobians"]) <= 3
               and int(r["chord_its"]) > 2 + 2 for r in rows["restarted"]), info


@pytest.mark.parametrize("rule", ["third failure", "smallest step", "early descent fails"])
def test_step_past_a_fold_is_re_minimised_by_descent(tmp_path, monkeypatch, rule):
    """A load step that keeps failing is re-minimised by descent, and the run carries on.

    A fold of the load path is imitated: every solving `step_load` beyond 2.5 % strain fails
    (as Newton's line search does past a limit point) until a descent's predictor has been
    set. By default (`fold_descent_after` = 3) the third failure in a row, at 2.5/4 %, is
    re-minimised by L-BFGS from the shifted Hessian; with it set to 0 ("smallest step") only
    the failure at the smallest step, 2.5/64 %, is; if the early descent fails, the step
    halves on to the smallest and the descent is tried there again (once per row of
    failures). The state found must be a verified minimum on the undisturbed run's curve:
    this scene has one equilibrium per strain, so it is Newton's. The curve is interpolated
    by the parabola through the reference's 0, 2.5 and 5 % points; its error is the cubic
    term, below 1e-4 of the force over these 2.5 % (the force's curvature relative to its
    slope is O(1) at these strains), against the 1e-3 allowed. Without the descent the run
    stops with "step size below".
    """
    from ferrofem.continuation import Continuation
    from ferrofem.errors import SolveError
    from ferrofem.ferrogel import Ferrogel

    sc = small_stretch(max_strain=0.05)
    opts = SolverOptions.from_scene(sc, fold_descent_after=0 if rule == "smallest step" else 3)
    ref, out_ref = run(tmp_path, "ref", sc)
    assert ref["status"] == "completed", ref["status"]
    real_step, real_values = Ferrogel.step_load, protocol.StretchRun.clamp_values
    real_descend = Continuation.descend_past_fold
    seen = {"target": 0.0, "failed": 0, "armed": True, "descents": 0}

    def clamp_values(self, fg, prog, strain):
        seen["target"] = strain
        return real_values(self, fg, prog, strain)

    def folding(self, dir_values, d, solve=True):
        if solve and seen["armed"] and seen["target"] > 0.025 + 1e-12:
            seen["failed"] += 1
            raise SolveError("imitated fold", PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH,
                             1)
        return real_step(self, dir_values, d, solve)

    def descend(self, what, target, err):
        seen["descents"] += 1
        if rule == "early descent fails" and seen["descents"] == 1:
            return None
        seen["armed"] = False  # past the fold
        return real_descend(self, what, target, err)

    monkeypatch.setattr(protocol.StretchRun, "clamp_values", clamp_values)
    monkeypatch.setattr(Ferrogel, "step_load", folding)
    monkeypatch.setattr(Continuation, "descend_past_fold", descend)
    summary, out = run(tmp_path, "fold", sc, options=opts)
    assert summary["status"] == "completed", summary["status"]
    n_failed = 3 if rule == "third failure" else 7  # 2.5 % halved to 2.5/4 or 2.5/64 %
    assert seen["failed"] == n_failed and not seen["armed"]
    assert seen["descents"] == (2 if rule == "early descent fails" else 1)
    rows = [r for r in read_steps(out / "steps.csv") if r["phase"] == "load"]
    past = [r for r in rows if 0.025 < float(r["strain"]) < 0.05]
    assert past and float(past[0]["strain"]) == pytest.approx(
        0.025 * (1 + 1 / 2**(n_failed - 1)))
    assert past[0]["stable"] == "1"
    ref_rows = [r for r in read_steps(out_ref / "steps.csv")
                if r["phase"] == "load" or r["step"] == "0"]
    e, f = column(ref_rows, "strain"), column(ref_rows, "force")
    assert e == pytest.approx([0, 0.025, 0.05])  # the equilibrated state and two steps
    want = np.polyval(np.polyfit(e, f, 2), float(past[0]["strain"]))
    assert float(past[0]["force"]) == pytest.approx(want, rel=1e-3)
    assert float(rows[-1]["force"]) == pytest.approx(f[-1], rel=1e-6)  # back on the branch
    # every failed solve is in attempts.csv, the one the descent passed included; the
    # accepted step's row counts the descent's evaluations only
    with open(out / "attempts.csv") as fh:
        attempts = list(csv.DictReader(fh))
    assert [float(a["step_size"]) for a in attempts] == pytest.approx(
        [0.025 / 2**k for k in range(n_failed)])
    assert [a["reason"].endswith("(then passed by descent)") for a in attempts] == \
        [False] * (n_failed - 1) + [True]
    assert all(float(a["wall_s_lost"]) >= 0 for a in attempts)
    assert summary["failed_attempts"] == n_failed
    assert int(past[0]["residuals"]) > 0


def test_a_load_step_whose_newton_needs_more_than_its_budget_is_halved(tmp_path):
    """`step_newton_it` caps a load step's Newton; beyond it the step fails, halves.

    With chord and L-BFGS iterations off, each 2.5 % step of the small stretch is Newton's
    alone, 3 iterations. With a budget of 2 the first full step must fail (a row of
    attempts.csv) and be halved (its halves took 2 each when written); the loading forces
    at the strains both runs reach must be the unlimited run's (the same minima: 1e-6
    relative, the solver tolerance's order).
    """
    sc = small_stretch(max_strain=0.05)
    d = sc.to_dict()
    sc = sc.replace(solver={**d["solver"], "chord_max_it": 0, "lbfgs_max_it": 0})
    ref, out_ref = run(tmp_path, "ref", sc)
    cut, out_cut = run(tmp_path, "cut", sc,
                       options=SolverOptions.from_scene(sc, step_newton_it=2))
    assert ref["status"] == cut["status"] == "completed"
    assert ref["failed_attempts"] == 0 and cut["failed_attempts"] >= 1
    loading = {}
    for name, out in (("ref", out_ref), ("cut", out_cut)):
        rows = [r for r in read_steps(out / "steps.csv") if r["phase"] == "load"]
        loading[name] = {round(float(r["strain"]), 6): float(r["force"]) for r in rows}
    assert len(loading["cut"]) > len(loading["ref"])  # halved steps
    for e, F in loading["ref"].items():
        assert abs(loading["cut"][e] - F) <= 1e-6 * abs(F), (e, F, loading["cut"][e])


def _series_frames(out):
    """{step: displacement array} of every frame matrix_series.xdmf names, read with h5py.

    Each DataItem of the index must resolve to a dataset of the right shape (the ParaView
    reader follows the same references).
    """
    import xml.etree.ElementTree as ET

    import h5py

    frames = {}
    for grid in ET.parse(out / "matrix_series.xdmf").getroot().iter("Grid"):
        if grid.get("GridType") != "Uniform":
            continue
        data = {}
        for tag in ("Topology", "Geometry", "Attribute"):
            item = grid.find(tag).find("DataItem")
            file, dataset = item.text.strip().split(":", 1)
            with h5py.File(out / file, "r") as f:
                data[tag] = f[dataset][...]
            assert data[tag].shape == tuple(int(n) for n in item.get("Dimensions").split())
        assert data["Attribute"].shape == data["Geometry"].shape
        assert data["Topology"].max() < len(data["Geometry"])
        step = int(float(grid.find("Time").get("Value")))
        assert step not in frames
        frames[step] = data["Attribute"]
    return frames


def test_killed_run_keeps_its_matrix_series_and_resume_continues_it(tmp_path):
    """SIGKILL mid-stretch: every frame the index names is readable; --resume continues it.

    The frames up to the last checkpoint are kept as they were; the ones after it are
    recomputed by the resumed run (which reproduces the run) and equal the killed run's
    frames; the series ends with one frame per accepted step, 0 … the last.
    """
    import subprocess
    import sys

    sc = small_stretch(max_strain=0.1, step=0.0125)
    scene = tmp_path / "s.toml"
    scene.write_text(sc.to_toml())
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "ferrofem.cli", "run", str(scene), "--out", str(out),
           "--quiet", "--checkpoint-every", "3", "--matrix-every", "1"]
    _kill_after(cmd, out, 9)
    before = _series_frames(out)
    assert len(before) >= 7 and sorted(before) == list(range(len(before)))
    assert subprocess.run(cmd + ["--resume"]).returncode == 0
    after = _series_frames(out)
    steps = read_steps(out / "steps.csv")
    assert sorted(after) == [int(r["step"]) for r in steps]
    for k, u in before.items():
        assert np.allclose(after[k], u, rtol=1e-9, atol=1e-12), k


def test_a_stretch_records_the_reactions_of_held_faces(tmp_path):
    """With outer = "fixed", face_reactions.csv has each step's force on each face.

    Zero at the unstretched start, pulled by the clamps on loading, the same on unloading at
    the same strain (unmag is reversible, 1e-7), and a resume sets the rows after its
    checkpoint aside with the other records.
    """
    sc = small_stretch(max_strain=0.05, step=0.025)
    d = sc.to_dict()
    d["matrix"]["outer"] = "fixed"
    sc = sc.replace(matrix=d["matrix"])
    s, out = run(tmp_path, "held", sc, checkpoint_every=2)
    assert s["status"] == "completed" and sorted(s["final"]["face_reactions"]) == sorted(
        ["x0", "x1", "y0", "y1", "z0", "z1"])
    with open(out / "face_reactions.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [0, 1, 2, 3, 4]
    R = np.array([[float(v) for k, v in r.items() if k != "step"] for r in rows])
    assert R.shape == (5, 18)
    assert np.abs(R[0]).max() < 1e-9 and np.abs(R[1]).max() > 1e-3
    assert np.allclose(R[1], R[3], rtol=1e-7, atol=1e-9 * np.abs(R[1]).max())
    part, out2 = run(tmp_path, "part", sc, checkpoint_every=2, stop_after=3)
    assert part["status"].startswith("interrupted")
    again, _ = run(tmp_path, "part", sc, checkpoint_every=2, resume=True)
    assert again["status"] == "completed"
    with open(out2 / "face_reactions.csv") as f:
        R2 = np.array([[float(v) for k, v in r.items() if k != "step"]
                       for r in csv.DictReader(f)])
    assert R2.shape == R.shape and np.allclose(R2, R, rtol=1e-10, atol=1e-14)
    assert (out2 / "face_reactions_superseded.csv").exists()


def test_a_state_unfit_to_record_stops_the_run_at_the_one_before(tmp_path, monkeypatch):
    """A step whose observables are not finite is not recorded, nor left as the final state.

    min_det_F is made NaN at the third accepted state: the run stops with the reason, its
    records end with step 1, and the final particles are step 1's.
    """
    from ferrofem.outputs import StateOutputs

    real, calls = StateOutputs.min_det_F, {"n": 0}

    def flaky(self):
        calls["n"] += 1
        return float("nan") if calls["n"] == 3 else real(self)

    monkeypatch.setattr(StateOutputs, "min_det_F", flaky)
    s, out = run(tmp_path, "nan", small_stretch(), check_stability=False)
    assert s["status"].startswith("stopped") and "non-finite observable" in s["status"]
    assert [r["step"] for r in read_steps(out / "steps.csv")] == ["0", "1"]
    assert s["final"]["step"] == 1
    with np.load(out / "states" / "step_00001.npz") as z:
        table = np.loadtxt(out / "particles.csv", delimiter=",", skiprows=1)
        assert np.allclose(table[:, 4:7], z["U"], rtol=1e-9, atol=1e-12)
