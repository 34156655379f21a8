"""Ensembles: members, averaging on a common grid, resuming, MPI sub-communicators."""

import json
import os
import shutil
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from samples import tiny_sample

from ferrofem import ensemble


def tiny():
    return tiny_sample()


def test_members_and_their_scenes():
    ms = ensemble.members(["free", "unmag"], [(0, 2, 0)], seeds=(1, 2))
    assert [m.name for m in ms] == ["free_B0,2,0_s1", "free_B0,2,0_s2", "unmag_B0,2,0_s1",
                                    "unmag_B0,2,0_s2"]
    sc = ms[1].scene(tiny())
    assert sc.magnetics.coupling == "free" and sc.magnetics.field == (0.0, 2.0, 0.0)
    assert sc.chains.seed == 2
    assert ms[2].scene(tiny()).magnetics.field == (0.0, 0.0, 0.0)  # unmag: no field
    with pytest.raises(ValueError, match="unknown system"):
        ensemble.Member("magnetic").scene(tiny())


def _write_steps(d, eps, F, phases):
    d.mkdir(parents=True)
    with open(d / "steps.csv", "w") as f:
        f.write("step,cycle,phase,strain,force\n")
        for i, (e, x, p) in enumerate(zip(eps, F, phases, strict=True)):
            f.write(f"{i},1,{p},{e},{x}\n")


def test_average_of_identical_members_is_the_member(tmp_path):
    """Two copies of one run average to it (zero spread); a shorter run counts where it got."""
    eps = [0.0, 0.1, 0.2, 0.1, 0.0]
    F = [0.0, 1.0, 1.5, 0.8, 0.0]
    ph = ["equilibrate", "load", "load", "unload", "unload"]
    for name in ("a", "b"):
        _write_steps(tmp_path / name, eps, F, ph)
    _write_steps(tmp_path / "short", [0.0, 0.1], [0.0, 3.0], ph[:2])
    grid = np.array([0.0, 0.05, 0.1, 0.15, 0.2])
    lo, un = ensemble.average([tmp_path / "a", tmp_path / "b"], "force", grid)
    assert np.allclose(lo.mean, [0, 0.5, 1.0, 1.25, 1.5]) and np.all(lo.std == 0)
    assert np.allclose(un.mean, [0, 0.4, 0.8, 1.15, 1.5]) and np.all(un.count == 2)
    lo3, _ = ensemble.average([tmp_path / n for n in ("a", "b", "short")], "force", grid)
    assert list(lo3.count) == [3, 3, 3, 2, 2]
    assert lo3.mean[2] == pytest.approx((1 + 1 + 3) / 3)
    assert lo3.std[2] == pytest.approx(np.std([1, 1, 3]))
    assert lo3.mean[4] == pytest.approx(1.5)


def test_branch_difference_names_the_particle_whose_branches_part(tmp_path):
    """Saved states: particle 1 turned about z by +20° loading and −25° unloading at 0.1.

    The relative rotation is 45° about z (exact for a common axis); its translation differs
    by (0, 0.3, 0.4), 0.5 R. A run whose branches agree reports 0°; a run without unloading
    states reports None.
    """
    eps = [0.0, 0.1, 0.2, 0.1, 0.0]
    ph = ["equilibrate", "load", "load", "unload", "unload"]
    run = tmp_path / "run"
    _write_steps(run, eps, [0.0] * 5, ph)
    (run / "states").mkdir()
    zero = np.zeros((3, 3))
    turn = {1: 20.0, 3: -25.0}
    for i in range(5):
        rot, U = zero.copy(), zero.copy()
        if i in turn:
            rot[1, 2] = np.radians(turn[i])
            rot[0] = [0.1, -0.2, 0.05]          # a common rotation of particle 0 on both
            U[1] = [0.0, 0.3, 0.4] if i == 3 else 0.0
        np.savez(run / "states" / f"step_{i:05d}.npz", strain=eps[i], centers=zero, U=U,
                 rot=rot, moments=zero, F=zero, T=zero)
    d = ensemble.branch_difference(run)
    assert (d.particle, d.pairs, d.particles) == (1, 2, 1)
    assert d.strain == pytest.approx(0.1) and d.angle == pytest.approx(45.0, abs=1e-9)
    assert d.displacement == pytest.approx(0.5, abs=1e-12)
    assert d.rot_load[2] == pytest.approx(20.0) and d.rot_unload[2] == pytest.approx(-25.0)
    assert "particle 1 turned 45.0° apart" in d.describe()
    for i in (1, 3):                                     # the same state on both branches
        np.savez(run / "states" / f"step_{i:05d}.npz", strain=eps[i], centers=zero, U=zero,
                 rot=zero, moments=zero, F=zero, T=zero)
    same = ensemble.branch_difference(run)
    assert same.angle == pytest.approx(0.0, abs=1e-6) and "agree" in same.describe()
    _write_steps(tmp_path / "loading_only", eps[:3], [0.0] * 3, ph[:3])
    assert ensemble.branch_difference(tmp_path / "loading_only") is None


def test_resumed_ensemble_skips_finished_members(tmp_path):
    """Second call: finished members are reused (files untouched); a deleted one is rerun."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("serial")
    ms = ensemble.members(["unmag", "cov-aligned"])
    st = ensemble.run_members(tiny(), ms, tmp_path)
    assert set(st.values()) == {"completed"}
    stamp = (tmp_path / ms[0].name / "summary.json").stat().st_mtime_ns
    shutil.rmtree(tmp_path / ms[1].name)
    st2 = ensemble.run_members(tiny(), ms, tmp_path)
    assert st2 == {ms[0].name: "completed (reused)", ms[1].name: "completed"}
    assert (tmp_path / ms[0].name / "summary.json").stat().st_mtime_ns == stamp
    # another scene (a longer stretch) is not a finished member of this ensemble
    assert not ensemble.is_done(tmp_path / ms[0].name,
                                ms[0].scene(tiny().replace(load={"kind": "stretch",
                                                                 "max_strain": 0.06,
                                                                 "step": 0.02})))


def test_task_split_covers_every_member_once(tmp_path, monkeypatch):
    """Slurm-array shares: tasks 0..T-1 together run each member exactly once."""
    ran = []
    monkeypatch.setattr("ferrofem.protocol.run_stretch",
                        lambda sc, d, comm, **kw: ran.append(d.name) or {"status": "completed"})
    ms = ensemble.members(["free", "cov-aligned", "unmag"], seeds=(1, 2))
    for task in range(4):
        ensemble.run_members(tiny(), ms, tmp_path, MPI.COMM_SELF, task=task, tasks=4)
    assert sorted(ran) == sorted(m.name for m in ms)
    with pytest.raises(ValueError, match="task"):
        ensemble.run_members(tiny(), ms, tmp_path, MPI.COMM_SELF, task=4, tasks=4)


def _completed_run(d, scene_hash, eps, phases):
    """A run directory as run_stretch leaves it: steps, a state per step, summary."""
    _write_steps(d, eps, [float(i) for i in range(len(eps))], phases)
    (d / "states").mkdir()
    rng = np.random.default_rng(3)
    for i, e in enumerate(eps):
        np.savez(d / "states" / f"step_{i:05d}.npz", strain=e, U=rng.normal(size=(2, 3)),
                 rot=rng.normal(size=(2, 3)))
    (d / "summary.json").write_text(json.dumps({"status": "completed",
                                                "scene_hash": scene_hash}))
    (d / "checkpoint").mkdir()
    (d / "matrix_series.h5").write_bytes(b"x" * 1000)


def test_archive_keeps_the_compact_results_and_is_reused(tmp_path, monkeypatch):
    """An archived member: its steps, summary and the states every 5 % only, bit-equal.

    The strains 0.07 and 0.02 are off the 5 % grid, so their states are left out; the matrix
    series and checkpoints are not copied. run_members then skips the member (nothing runs),
    a second archive call copies nothing, and an incomplete run is refused by name.
    """
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("serial")
    ms = ensemble.members(["unmag", "free"])
    runs, arch = tmp_path / "runs", tmp_path / "archive"
    eps = [0.0, 0.05, 0.07, 0.1, 0.05, 0.02, 0.0]
    ph = ["equilibrate", "load", "load", "load", "unload", "unload", "unload"]
    _completed_run(runs / ms[0].name, ms[0].scene(tiny()).scene_hash(), eps, ph)
    _write_steps(runs / ms[1].name, eps[:2], [0.0, 1.0], ph[:2])      # still running
    done = ensemble.archive(runs, arch)
    assert list(done) == [ms[0].name]
    a = arch / ms[0].name
    kept = sorted(f.name for f in (a / "states").iterdir())
    assert kept == [f"step_{i:05d}.npz" for i in (0, 1, 3, 4, 6)]
    with np.load(a / "states" / "step_00003.npz") as z, \
            np.load(runs / ms[0].name / "states" / "step_00003.npz") as y:
        assert np.array_equal(z["rot"], y["rot"]) and np.array_equal(z["U"], y["U"])
    assert (a / "steps.csv").read_bytes() == (runs / ms[0].name / "steps.csv").read_bytes()
    assert not (a / "checkpoint").exists() and not (a / "matrix_series.h5").exists()
    assert ensemble.archive(runs, arch) == {}
    with pytest.raises(ValueError, match="not a completed run"):
        ensemble.archive_member(runs / ms[1].name, arch / ms[1].name)
    # the figures find it: the archive when the ensemble directory lacks the member, the
    # ensemble's run in progress over nothing
    shutil.rmtree(runs / ms[0].name)
    assert ensemble.locate(ms[0].name, [runs, arch]) == a
    assert ensemble.locate(ms[1].name, [runs, arch]) == runs / ms[1].name
    assert ensemble.locate("other", [runs, arch]) == runs / "other"
    ran = []
    monkeypatch.setattr("ferrofem.protocol.run_stretch",
                        lambda sc, d, comm, **kw: ran.append(d.name) or {"status": "completed"})
    st = ensemble.run_members(tiny(), ms, runs, MPI.COMM_SELF, archives=(arch,))
    assert st == {ms[0].name: "completed (archived)", ms[1].name: "completed"}
    assert ran == [ms[1].name]


def test_progress_reads_each_state_from_the_files(tmp_path):
    """`progress` on constructed run directories: every state, the fraction of the path.

    The tiny sample stretches to 4 % and back (one cycle): a path of 8 % strain. A run at
    2 % on unloading has walked 6 % of it.
    """
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("serial")
    base = tiny()
    free, cova, covl, unmag = ensemble.members(ensemble.SYSTEMS)
    free2, unmag2 = ensemble.Member("free", seed=2), ensemble.Member("unmag", seed=2)
    runs, arch = tmp_path / "runs", tmp_path / "archive"
    eps, ph = [0.0, 0.02, 0.04, 0.02], ["equilibrate", "load", "load", "unload"]

    def summary(d, status, m):
        (d / "summary.json").write_text(json.dumps({"status": status,
                                                    "scene_hash": m.scene(base).scene_hash()}))

    def checkpoint(d):
        (d / "checkpoint").mkdir()
        (d / "checkpoint" / "meta.json").write_text("{}")

    _completed_run(arch / unmag.name, unmag.scene(base).scene_hash(), eps + [0.0], ph + ["unload"])
    _write_steps(runs / free.name, eps, [0.0] * 4, ph)              # running, no summary
    checkpoint(runs / free.name)
    _write_steps(runs / cova.name, eps[:3], [0.0] * 3, ph[:3])      # stopped on a failure
    checkpoint(runs / cova.name)
    summary(runs / cova.name, "stopped: line search failed", cova)
    os.utime(runs / cova.name / "steps.csv", (1e9, 1e9))
    _write_steps(runs / covl.name, eps, [0.0] * 4, ph)              # done, but another scene
    (runs / covl.name / "summary.json").write_text(json.dumps(
        {"status": "completed", "scene_hash": "0123"}))
    os.utime(runs / covl.name / "steps.csv", (1e9, 1e9))
    _write_steps(runs / unmag2.name, eps[:2], [0.0] * 2, ph[:2])    # stopped, then resumed:
    summary(runs / unmag2.name, "stopped: diverged", unmag2)        # steps newer than summary
    os.utime(runs / unmag2.name / "summary.json", (1e9, 1e9))

    rows = {m.name: ensemble.progress(m, base, [runs, arch])
            for m in (unmag, free, cova, covl, unmag2, free2)}
    r = rows[unmag.name]
    assert (r.state, r.where, r.done, r.finished) == ("completed (archived)",
                                                     arch / unmag.name, 1.0, True)
    r = rows[free.name]
    assert r.state == "in progress or interrupted (resumable)" and not r.finished
    assert (r.step, r.cycle, r.phase, r.strain) == (3, 1, "unload", 0.02)
    assert r.done == pytest.approx(0.06 / 0.08)
    r = rows[cova.name]
    assert r.state == "stopped: line search failed (resumable)"
    assert r.done == pytest.approx(0.04 / 0.08)
    assert rows[covl.name].state == "will run again: another scene (0123)"
    assert rows[unmag2.name].state == "in progress or interrupted"
    r = rows[free2.name]
    assert (r.state, r.where, r.done) == ("not started", None, 0.0)
    table = ensemble.progress_table(list(rows.values()))
    assert table.splitlines()[-1] == ("1 of 6 members completed, 4 started and not completed, "
                                      "1 not started")
    assert len(table.splitlines()) == 8

@pytest.mark.mpi
def test_members_on_sub_communicators_match_serial(tmp_path_factory):
    """Two ranks, one per member: two members at once, each equal to a serial run."""
    world = MPI.COMM_WORLD
    if world.size != 2:
        pytest.skip("needs mpirun -n 2")
    base = Path(world.bcast(str(tmp_path_factory.mktemp("ens")) if world.rank == 0 else None))
    ms = ensemble.members(["unmag", "cov-aligned"])
    st = ensemble.run_members(tiny(), ms, base / "par", world, ranks_per_member=1)
    assert set(st.values()) == {"completed"}
    # each rank reruns "the other" member alone, serially, and compares
    m = ms[1 - world.rank]
    from ferrofem.protocol import run_stretch

    run_stretch(m.scene(tiny()), base / f"ser{world.rank}", MPI.COMM_SELF)
    a = ensemble.read_steps(base / "par" / m.name)
    b = ensemble.read_steps(base / f"ser{world.rank}")
    assert len(a) == len(b) > 2
    for ra, rb in zip(a, b, strict=True):
        assert float(ra["force"]) == pytest.approx(float(rb["force"]), rel=1e-8, abs=1e-10)
    world.barrier()


def test_read_steps_leaves_out_a_row_being_written(tmp_path):
    """A last row without its line end, or with fields missing, is not read (a run under way)."""
    (tmp_path / "steps.csv").write_text("step,cycle,phase,strain,force\n"
                                        "0,1,equilibrate,0.0,0.0\n1,1,load,0.02,1.5\n2,1,lo")
    rows = ensemble.read_steps(tmp_path)
    assert [r["step"] for r in rows] == ["0", "1"]
    (tmp_path / "steps.csv").write_text("step,cycle,phase,strain,force\n"
                                        "0,1,equilibrate,0.0,0.0\n1,1,load\n")
    assert [r["step"] for r in ensemble.read_steps(tmp_path)] == ["0"]
