"""Serial and parallel runs agree (run by tests/run.sh under `mpirun -n 2`).

Each rank solves the scene alone on COMM_SELF and together with the others on COMM_WORLD;
particle forces and torques must agree to 1e-8 relative. Both solves converge to a relative
residual of 1e-12, so their difference is set by the solver tolerance, not by the partition.
"""

import re
from pathlib import Path

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.mesh

import numpy as np
import pytest

from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import scene_from_dict

pytestmark = pytest.mark.mpi


def scene(degree, coupling="unmag", formulation="displacement", nu=0.45):
    return scene_from_dict({
        "magnetics": {"coupling": coupling, "moment": 1.0, "field": [0.0, 0.3, 0.0]},
        "matrix": {"size": [11.0, 7.6, 6.0], "poisson_ratio": nu},
        "particle": [{"center": [x, y, 3.0]} for y in (2.5, 5.1) for x in (3.0, 5.5, 8.0)],
        "mesh": {"size": 0.5, "far_size": 1.0, "degree": degree, "formulation": formulation},
        "load": {"clamped": True, "clamp_displacement": [-0.05, 0.08],
                 "particle": [{"index": 1, "torque": [0.05, 0.0, 0.02]},
                              {"index": 4, "force": [0.0, 0.01, -0.02]}]},
        # ν = 0.5: the augmented Lagrangian's round-off floor (~1.5e-13 here) lies above
        # 1e-13, so both solves stop at 1e-11 relative instead
        "solver": {"rtol": 1e-12, "atol": 1e-13} if nu < 0.5 else {"rtol": 1e-11, "atol": 1e-12},
    })


def solve(sc, comm):
    fg = Ferrogel(sc, comm)
    fg.equilibrate()
    F, T = fg.particle_reactions()
    U, rot = fg.particle_state()
    e = fg.energy()
    fg.destroy()
    return F, T, U, rot, e


@pytest.mark.parametrize("degree, coupling, formulation, nu", [
    (1, "unmag", "displacement", 0.45), (2, "unmag", "displacement", 0.45),
    (1, "cov-aligned", "displacement", 0.45), (1, "free", "displacement", 0.45),
    (1, "cov-alternating", "displacement", 0.45), (2, "free", "mixed", 0.45),
    (2, "cov-aligned", "mixed", 0.5)])
def test_serial_and_parallel_agree(degree, coupling, formulation, nu):
    """ν = 0.5: the cell pressures are updated on each rank's own cells (Uzawa)."""
    world = MPI.COMM_WORLD
    if world.size == 1:
        pytest.skip("needs mpirun -n 2 (tests/run.sh runs it)")
    sc = scene(degree, coupling, formulation, nu)
    par = solve(sc, world)
    ser = solve(sc, MPI.COMM_SELF)
    names = ("force", "torque", "translation", "rotation", "energy")
    for a, b, name in zip(par, ser, names, strict=True):
        a, b = np.atleast_1d(a), np.atleast_1d(b)
        scale = np.abs(b).max()
        assert np.abs(a - b).max() <= 1e-8 * scale, name


@pytest.mark.parametrize("chord", [None, 2])
def test_stretch_steps_agree_serial_and_parallel(tmp_path_factory, chord):
    """steps.csv of a small stretch: 2 ranks = serial to 1e-8 relative (not the wall time).

    chord = 2: too few chord iterations to converge, so L-BFGS finishes each step (its
    dot products and the moment rebasing are collective); its iteration counts must agree.
    """
    from pathlib import Path

    from ferrofem.protocol import run_stretch
    from ferrofem.scene import load_scene

    world = MPI.COMM_WORLD
    if world.size == 1:
        pytest.skip("needs mpirun -n 2 (tests/run.sh runs it)")
    base = world.bcast(str(tmp_path_factory.mktemp("stretch")) if world.rank == 0 else None)
    sc = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "two_chains.toml")
    sc = sc.replace(mesh={"size": 0.5, "far_size": 1.0},
                    magnetics={"coupling": "cov-aligned", "moment": 2.0},
                    load={"kind": "stretch", "max_strain": 0.05, "step": 0.025})
    if chord is not None:
        sc = sc.replace(solver={**sc.to_dict()["solver"], "chord_max_it": chord})
    run_stretch(sc, Path(base) / "par", world)
    if world.rank == 0:
        run_stretch(sc, Path(base) / "ser", MPI.COMM_SELF)
    world.barrier()

    a, b = _steps(Path(base) / "par"), _steps(Path(base) / "ser")
    # the matrix series of both: the frame of step 0 over every node of the mesh
    index = [(Path(base) / d / "matrix_series.xdmf").read_text() for d in ("par", "ser")]
    assert all("frame_00000.h5:/Function/displacement/0" in t for t in index)
    dims = [sorted(set(re.findall(r'Dimensions="(\d+) 3"', t))) for t in index]
    assert dims[0] == dims[1] and len(dims[0]) == 1, dims
    if chord is not None:  # L-BFGS did run (chord_its counts its iterations too)
        assert any(int(r["chord_its"]) > chord for r in a[1:]), [r["chord_its"] for r in a]
    _steps_agree(a, b, 5)


def _steps(out):
    import csv

    with open(out / "steps.csv") as f:
        return list(csv.DictReader(f))


def _steps_agree(a, b, n):
    """N rows each, the same phases, every other column but the wall time to 1e-8 relative."""
    from ferrofem.protocol import STEP_COLUMNS

    assert len(a) == len(b) == n
    assert [r["phase"] for r in a] == [r["phase"] for r in b]
    for k in STEP_COLUMNS:
        if k in ("wall_s", "phase"):
            continue
        x = np.array([float(r[k]) for r in a])
        y = np.array([float(r[k]) for r in b])
        # relative to the column's scale (forces are 0 at the equilibration, ~1e-14 there)
        assert np.abs(x - y).max() <= 1e-8 * max(np.abs(y).max(), 1e-12), (k, x, y)


def _two_chains_on_2_ranks(tmp_path_factory, name, **changes):
    """(world, a shared directory, the two-chains stretch scene with `changes`) on 2 ranks.

    Skips the test in a serial run (tests/run.sh runs it under mpirun -n 2).
    """
    from ferrofem.scene import load_scene

    world = MPI.COMM_WORLD
    if world.size == 1:
        pytest.skip("needs mpirun -n 2 (tests/run.sh runs it)")
    base = Path(world.bcast(str(tmp_path_factory.mktemp(name)) if world.rank == 0 else None))
    sc = load_scene(Path(__file__).resolve().parents[1] / "scenes" / "two_chains.toml")
    return world, base, sc.replace(mesh={"size": 0.5, "far_size": 1.0}, **changes)


def test_resume_on_2_ranks_reads_the_runs_own_mesh(tmp_path_factory, monkeypatch):
    """Stopped after 2 steps on 2 ranks, resumed with an empty mesh cache: the same rows.

    The resume reads the run's mesh/ copy (no cache, no mesh build: a rebuilt mesh would
    differ) and its steps agree with an uninterrupted 2-rank run to 1e-8 relative. The
    stopped run checkpoints by wall time (`checkpoint_minutes` = 0, rank 0's clock
    broadcast): both ranks write step 2's checkpoint together, and nothing is recomputed.
    """
    from ferrofem.protocol import run_stretch

    world, base, sc = _two_chains_on_2_ranks(
        tmp_path_factory, "resume", magnetics={"coupling": "cov-aligned", "moment": 2.0},
        load={"kind": "stretch", "max_strain": 0.05, "step": 0.025})
    run_stretch(sc, base / "full", world, checkpoint_every=1)
    part = run_stretch(sc, base / "part", world, checkpoint_every=100, checkpoint_minutes=0.0,
                       stop_after=2)
    assert part["status"].startswith("interrupted")
    monkeypatch.setenv("FERROFEM_MESH_DIR", str(base / "empty_cache"))
    again = run_stretch(sc, base / "part", world, checkpoint_every=1, resume=True)
    assert again["status"] == "completed"
    assert not (base / "part" / "steps_superseded.csv").exists()  # nothing recomputed
    assert not (base / "empty_cache").exists()
    _steps_agree(_steps(base / "full"), _steps(base / "part"), 5)


def test_a_fire_set_up_stopped_on_2_ranks_resumes_to_the_same_steps(tmp_path_factory):
    """A set-up's FIRE stopped at its second save on 2 ranks and resumed: the same rows.

    The field switched on at once (cov⇉, m = 3, B = 3 B0 ∥ y; FIRE to 1e-3 relative, saved
    every 200 steps with each rank's part of the velocity): stopped at FIRE's step 400 and
    resumed, the rows agree with an uninterrupted 2-rank run to 1e-8 relative (the counts
    of the set-up's solves aside: the resumed process made 400 FIRE steps fewer).
    """
    from ferrofem.options import SolverOptions
    from ferrofem.protocol import run_stretch

    world, base, sc = _two_chains_on_2_ranks(
        tmp_path_factory, "setup",
        magnetics={"coupling": "cov-aligned", "moment": 3.0, "field": [0.0, 3.0, 0.0],
                   "apply_field": "fire"},
        load={"kind": "stretch", "max_strain": 0.025, "step": 0.025})
    opts = SolverOptions.from_scene(sc, switch_fire_rtol=1e-3, fire_save_every=200)
    run_stretch(sc, base / "full", world, options=opts)
    part = run_stretch(sc, base / "part", world, options=opts, stop_in_setup=4)
    assert part["status"] == "interrupted in the set-up (field: FIRE step 400)", part["status"]
    again = run_stretch(sc, base / "part", world, options=opts, resume=True)
    assert again["status"] == "completed"
    a, b = _steps(base / "full"), _steps(base / "part")
    # the set-up's counts are this process's: it went on from FIRE's step 400
    assert int(b[0]["residuals"]) <= int(a[0]["residuals"]) - 400, (a[0], b[0])
    for col in ("residuals", "jacobians", "newton_its"):
        b[0][col] = a[0][col]
    _steps_agree(a, b, 3)


def test_a_checkpoint_failing_on_one_rank_stops_the_run_on_all(tmp_path_factory, monkeypatch):
    """A full disk on rank 1 alone: every rank raises `CheckpointError`, none waits for ever.

    Rank 1's state files cannot be written (its `write_rank_files` raises); the ranks agree on
    the failure before the next collective call, so both leave the run with the same error
    (a rank left in a barrier would hang the job), and rank 0 keeps no half checkpoint.
    """
    from ferrofem import checkpoints
    from ferrofem.protocol import run_stretch

    world, base, sc = _two_chains_on_2_ranks(
        tmp_path_factory, "full_disk",
        load={"kind": "stretch", "max_strain": 0.025, "step": 0.025})
    if world.rank == 1:
        def full(self, folder, arrays):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(checkpoints.Checkpoints, "write_rank_files", full)
    caught = None
    try:
        run_stretch(sc, base / "run", world)
    except checkpoints.CheckpointError as err:
        caught = str(err)
    monkeypatch.undo()
    got = world.allgather(caught)
    assert all(g is not None and "rank 1: [Errno 28] No space left" in g for g in got), got
    assert not (base / "run" / "checkpoint").exists()


def test_restriction_without_P_equals_P_transpose():
    """`DisplacementModel.restrict` (Pᵀ b from surface moments) = P's multTranspose, any rotation.

    Two clamped chains of three free particles, turned by rotations of up to 0.8 rad (the
    closed-form range of the exponential map's coefficients) and shifted: for a random
    full-space b, both restrictions agree to 1e-13 relative, serially and on 2 ranks.
    """
    from petsc4py import PETSc

    world = MPI.COMM_WORLD
    fg = Ferrogel(scene(1, "unmag"), world)
    try:
        rng = np.random.default_rng(7)
        z = fg.z.duplicate()
        w = world.bcast(rng.normal(scale=0.3, size=fg.n_w) if world.rank == 0 else None)
        arr = z.getArray()
        arr[:] = rng.normal(scale=0.01, size=arr.size)
        if world.rank == fg.owner and fg.n_w:
            arr[fg.n_free:] = w[:arr.size - fg.n_free]
        z.assemble()
        fg.set_state(z)
        assert np.abs(fg.q.reshape(-1, 6)[:, 3:]).max() > 0.2  # turned: J_i is not [a_i]×
        b = fg.b.duplicate()
        b.setArray(rng.normal(size=b.getLocalSize()))
        r1, r2 = z.duplicate(), z.duplicate()
        fg.restrict(b, r1)
        fg.current_P().multTranspose(b, r2)
        scale = r2.norm(PETSc.NormType.NORM_INFINITY)
        r1.axpy(-1.0, r2)
        assert r1.norm(PETSc.NormType.NORM_INFINITY) <= 1e-13 * scale
        for v in (z, b, r1, r2):
            v.destroy()
    finally:
        fg.destroy()


@pytest.mark.parametrize("writer", ["MatrixWriter", "MatrixSeries"])
def test_a_matrix_frame_failing_on_one_rank_stops_the_series_on_all(tmp_path_factory, writer):
    """A frame that fails on one rank only stops the matrix series on every rank.

    A curved cell whose nodes cannot be pulled back fails on its own rank: the ranks agree
    before the collective write, the series stops everywhere with a warning, and the next
    frames are skipped instead of hanging in HDF5. (Both writers: a relax run's matrix.xdmf,
    a stretch's series.)
    """
    from types import SimpleNamespace

    from ferrofem import io

    world = MPI.COMM_WORLD
    if world.size == 1:
        pytest.skip("needs mpirun -n 2 (tests/run.sh runs it)")
    path = world.bcast(str(tmp_path_factory.mktemp("xdmf")) if world.rank == 0 else None)
    mesh = dolfinx.mesh.create_unit_cube(world, 2, 2, 2)
    u = dolfinx.fem.Function(dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", 1)))
    w = (io.MatrixWriter(Path(path) / "m.xdmf", u) if writer == "MatrixWriter"
         else io.MatrixSeries(Path(path), u))
    w.write(0)
    assert not w.stopped

    def fail_on_last_rank(x, cells):
        if world.rank == world.size - 1:
            raise RuntimeError("Newton method failed to converge for non-affine geometry")

    w.frames._nodes = (np.zeros((1, 3)), np.zeros(1, dtype=np.int32))
    w.frames.u = SimpleNamespace(eval=fail_on_last_rank)
    w.write(1)
    assert w.stopped
    w.write(2)  # skipped on every rank
    if writer == "MatrixWriter":  # (the series keeps no file open between frames)
        w.close()
    if writer == "MatrixSeries" and world.rank == 0:  # frame 0 only
        assert [e["step"] for e in w.entries] == [0]


def test_a_run_lock_rank_0_cannot_take_stops_every_rank(tmp_path_factory):
    """Rank 0 cannot make the run directory (it lies below a file): every rank raises.

    The lock is taken on rank 0 alone; its error is broadcast, so no rank waits for ever in
    the collective that follows (the run then stops everywhere with the same message).
    """
    from ferrofem.rundir import hold

    world = MPI.COMM_WORLD
    if world.size < 2:
        pytest.skip("needs mpirun -n 2")
    base = Path(world.bcast(str(tmp_path_factory.mktemp("lock")) if world.rank == 0 else None))
    if world.rank == 0:
        (base / "file").write_text("not a directory")
    world.Barrier()
    caught = None
    try:
        hold(base / "file" / "run", world)
    except OSError as err:
        caught = str(err)
    got = world.allgather(caught)
    assert all(g is not None and "the run lock cannot be taken" in g for g in got), got
