"""Ensembles of stretch runs (samples × systems × fields) and their averaged curves.

The paper averages its curves over 20 random samples (Sec. II). An ensemble here is a list
of `Member`s, each one stretch run of a base scene with its own chain seed, coupling and
field. `run_members` runs them:

- on a cluster, ``mpirun -n N`` splits the world communicator into ``N / ranks_per_member``
  groups; group g runs members g, g + G, g + 2G, … each on its own sub-communicator;
- on a Slurm job array, ``task`` / ``tasks`` give each array task its share of the members
  (``demos/cluster/ensemble.sbatch``);
- finished members (a ``summary.json`` with status ``completed`` and the member's scene hash)
  are not recomputed, nor are members completed in an archive (``archives``); an interrupted
  member continues from its checkpoint.

`archive` keeps the compact results of completed members (``steps.csv``, ``summary.json``,
``scene.toml``, ``attempts.csv`` and the particle states every 5 % strain) in a directory
of the same layout, small enough to commit: ``docs/data/ensemble_full/`` holds the paper
sample's members computed so far, which the figure demos reuse (`locate`).

`average` interpolates one column of every member's ``steps.csv`` onto a common strain grid,
loading and unloading separately (first cycle), and returns the mean, the standard deviation
and the number of members that reached each strain.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from mpi4py import MPI

import numpy as np

from .checkpoints import CheckpointError, ResumeError
from .rundir import RunDirInUse
from .scene import Scene

log = logging.getLogger(__name__)

#: The errors a member run raises on all its ranks alike (`run_members` goes on after them).
COLLECTIVE_ERRORS = (ResumeError, CheckpointError, RunDirInUse)

#: The paper's four systems (each is the scene's `magnetics.coupling` of that name).
SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")


@dataclass(frozen=True)
class Member:
    """One stretch run of an ensemble."""

    system: str  # one of SYSTEMS
    field: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 1

    @property
    def name(self) -> str:
        """Directory name, e.g. ``free_B0,0,0_s1``."""
        b = ",".join(f"{x:g}" for x in self.field)
        return f"{self.system}_B{b}_s{self.seed}"

    def scene(self, base: Scene) -> Scene:
        """The base scene with this member's coupling, field and (for chains) seed."""
        if self.system not in SYSTEMS:
            raise ValueError(f"unknown system {self.system!r}; expected one of "
                             f"{', '.join(SYSTEMS)}")
        d = base.to_dict()
        mag = {**d["magnetics"], "coupling": self.system, "field": list(self.field)}
        if self.system == "unmag":
            mag["field"] = [0.0, 0.0, 0.0]
        sections = {"magnetics": mag}
        if base.chains is not None:
            sections["chains"] = {**d["chains"], "seed": self.seed}
        return base.replace(**sections)


def members(systems, fields=((0.0, 0.0, 0.0),), seeds=(1,)) -> list[Member]:
    """All combinations, seeds innermost (so a partial ensemble has whole systems first).

    Args:
        systems: the systems (names in `SYSTEMS`).
        fields: the external fields, each (Bx, By, Bz) in B0.
        seeds: the chain seeds.
    """
    return [Member(s, tuple(float(x) for x in f), int(k)) for s in systems for f in fields
            for k in seeds]


def is_done(out: Path, scene: Scene) -> bool:
    """Whether `out` holds a completed run of exactly this scene.

    Args:
        out: a member's run directory.
        scene: the member's scene (its hash must match the summary's).
    """
    p = out / "summary.json"
    if not p.exists():
        return False
    s = json.loads(p.read_text())
    return s.get("status") == "completed" and s.get("scene_hash") == scene.scene_hash()


def run_members(base: Scene, ms: list[Member], out: Path, comm: MPI.Comm = MPI.COMM_WORLD,
                ranks_per_member: int = 1, task: int = 0, tasks: int = 1,
                archives: tuple[Path, ...] = (), **run_opts) -> dict[str, str]:
    """Run every member not yet done; return {member name: status} (on every rank).

    Args:
        base: The scene the members vary (a stretch scene).
        ms: The members.
        out: Ensemble directory; member m runs in ``out / m.name``.
        comm: Split into groups of `ranks_per_member` ranks (leftover ranks idle).
        ranks_per_member: Ranks per member run.
        task: This job's share (Slurm arrays): members task, task + tasks, …
        tasks: The number of jobs sharing the members.
        archives: Directories of archived members (`archive`); a member completed in one of
            them with its scene hash is not run again (status "completed (archived)").
        **run_opts: Passed to `ferrofem.protocol.run_stretch` (e.g. checkpoint_every).
    """
    from .protocol import run_stretch

    if ranks_per_member < 1 or comm.size < ranks_per_member:
        raise ValueError(f"ranks_per_member = {ranks_per_member} does not fit {comm.size} ranks")
    if not 0 <= task < tasks:
        raise ValueError(f"task {task} not in 0..{tasks - 1}")
    status: dict[str, str] = {}
    mine = []
    for i, m in enumerate(ms):
        if i % tasks != task:
            continue
        if any(is_done(Path(a) / m.name, m.scene(base)) for a in archives):
            status[m.name] = "completed (archived)"
        else:
            mine.append(m)
    _build_meshes(base, mine, comm)
    groups = comm.size // ranks_per_member
    color = comm.rank // ranks_per_member
    sub = comm.Split(color if color < groups else MPI.UNDEFINED, comm.rank)
    if sub != MPI.COMM_NULL:
        for i, m in enumerate(mine):
            if i % groups != color:
                continue
            sc = m.scene(base)
            d = out / m.name
            if is_done(d, sc):
                status[m.name] = "completed (reused)"
                continue
            resume = (d / "checkpoint" / "meta.json").exists()
            if sub.rank == 0:
                log.info("ensemble: %s%s on %d rank(s)", m.name, " (resumed)" if resume else "",
                         sub.size)
            try:
                s = run_stretch(sc, d, sub, resume=resume, **run_opts)
            except COLLECTIVE_ERRORS as err:  # raised on every rank of the member
                s = {"status": f"failed: {type(err).__name__}: {err}"}
                if sub.rank == 0:
                    log.error("ensemble: %s failed: %s", m.name, err)
            except Exception as err:  # noqa: BLE001 - a failed member must not stop the rest
                if sub.size > 1:  # its other ranks may wait in a collective call for ever
                    log.critical("ensemble: %s failed on rank %d of %d (%s: %s); a failure "
                                 "of one rank cannot be told to the others: aborting the "
                                 "job (completed members and checkpoints are kept)", m.name,
                                 sub.rank, sub.size, type(err).__name__, err)
                    comm.Abort(1)
                s = {"status": f"failed: {type(err).__name__}: {err}"}
                log.error("ensemble: %s failed: %s", m.name, err)
            status[m.name] = s["status"]
        sub.Free()
    merged: dict[str, str] = {}
    for part in comm.allgather(status):
        merged.update(part)
    return merged


def _build_meshes(base: Scene, ms: list[Member], comm: MPI.Comm) -> None:
    """Build each distinct mesh once, before the groups start (collective).

    Members of one seed share a geometry. Were their groups to build it at the same time,
    each would write its own (HXT is not bit-reproducible) and a group could read the other's
    file: runs that should be identical would differ. Geometries are dealt out round-robin
    to the ranks; mesh errors are left for the member runs to report.
    """
    from .meshing import MeshError, build_mesh

    scenes = {}
    for m in ms:
        sc = m.scene(base)
        scenes.setdefault(sc.geometry_hash(), sc)
    for i, sc in enumerate(scenes[k] for k in sorted(scenes)):
        if i % comm.size == comm.rank:
            try:
                build_mesh(sc)
            except MeshError as err:
                log.error("ensemble: mesh of %s failed: %s", sc.geometry_hash(), err)
    comm.barrier()


def locate(name: str, dirs) -> Path:
    """The directory of member `name` among ensemble directories `dirs` (in order).

    The first that holds it completed, else the first that holds any steps of it (a run in
    progress), else ``dirs[0] / name``.

    Args:
        name: the member's name (`Member.name`).
        dirs: the ensemble directories to look in, in order of preference.
    """
    cands = [Path(d) / name for d in dirs]
    for want in ("completed", None):
        for c in cands:
            p = c / "summary.json"
            if want and p.exists() and json.loads(p.read_text()).get("status") == want:
                return c
            if not want and (c / "steps.csv").exists():
                return c
    return cands[0]


# ------------------------------------------------------------------ progress
@dataclass(frozen=True)
class MemberProgress:
    """Where one member stands (`progress`): from its files, without running anything."""

    name: str
    where: Path | None  # its run directory (ensemble or archive); None: not started
    state: str  # "completed", "completed (archived)", "in progress or interrupted", …
    step: int = 0  # the last accepted step in steps.csv
    cycle: int = 0
    phase: str = ""
    strain: float = 0.0
    done: float = 0.0  # fraction of the whole protocol's strain path
    wall_s: float = 0.0  # the last step's wall time (of its run or resumed run)
    resumable: bool = False  # a checkpoint to continue from

    @property
    def finished(self) -> bool:
        """Completed (here or in an archive) for this member's scene."""
        return self.state.startswith("completed")


def progress(m: Member, base: Scene, dirs) -> MemberProgress:
    """Where member `m` of the ensemble on `base` stands in the directories `dirs`.

    The state is read from the files a run leaves, in order: a ``summary.json`` of this
    scene's hash says completed, stopped, failed or interrupted (a resumable one says so);
    one of another scene's hash means the member will run again; ``steps.csv`` without a
    summary, or newer than it, is a run in progress or killed (a job on another node cannot
    be told from a dead one); no directory is "not started".

    Args:
        m: the member.
        base: the ensemble's base scene (its load protocol gives the strain path).
        dirs: the ensemble directory first, then archives, as for `locate`.
    """
    dirs = [Path(d) for d in dirs]
    d = locate(m.name, dirs)
    summary_p, steps_p = d / "summary.json", d / "steps.csv"
    resumable = (d / "checkpoint" / "meta.json").exists()  # (also one of the set-up)
    if not summary_p.exists() and not steps_p.exists() and not resumable:
        return MemberProgress(m.name, None, "not started")
    rows = read_steps(d)
    last = rows[-1] if rows else {}
    ld = base.load
    e = float(last.get("strain", 0.0))
    c = int(last.get("cycle", 1) or 1)
    ph = last.get("phase", "")
    path = 2 * ld.max_strain
    walked = (c - 1) * path + (path - e if ph == "unload" else e)
    if summary_p.exists() and not (steps_p.exists()
                                   and steps_p.stat().st_mtime > summary_p.stat().st_mtime):
        s = json.loads(summary_p.read_text())
        status = str(s.get("status", "no status"))
        if s.get("scene_hash") != m.scene(base).scene_hash():
            state = f"will run again: another scene ({s.get('scene_hash')})"
        elif status == "completed":
            state = "completed" if d.parent == dirs[0] else "completed (archived)"
            walked = ld.cycles * path
        else:
            state = status + (" (resumable)" if resumable else "")
    else:
        state = "in progress or interrupted" + (" (resumable)" if resumable else "")
    return MemberProgress(m.name, d, state, int(last.get("step", 0)), c, ph, e,
                          min(1.0, walked / (ld.cycles * path)),
                          float(last.get("wall_s", 0.0)), resumable)


def progress_table(rows: list[MemberProgress]) -> str:
    """A plain-text table of `progress` rows and a one-line tally."""
    lines = [f"{'member':<30} {'done':>5} {'step':>5} {'cycle':>5} {'phase':<11} "
             f"{'strain':>7} {'wall h':>6}  state"]
    for r in rows:
        lines.append(f"{r.name:<30} {100 * r.done:4.0f}% {r.step:5d} {r.cycle:5d} "
                     f"{r.phase:<11} {r.strain:7.4f} {r.wall_s / 3600:6.2f}  {r.state}")
    n_done = sum(r.finished for r in rows)
    n_new = sum(r.where is None for r in rows)
    lines.append(f"{n_done} of {len(rows)} members completed, {len(rows) - n_done - n_new} "
                 f"started and not completed, {n_new} not started")
    return "\n".join(lines)


# ------------------------------------------------------------------ archive
#: The strain interval of the particle states an archive keeps (Fig. 4 needs 35 %).
ARCHIVE_EVERY = 0.05
#: The files of a run an archive copies whole.
ARCHIVE_FILES = ("steps.csv", "summary.json", "scene.toml", "attempts.csv",
                 "steps_superseded.csv", "attempts_superseded.csv")


def archive_member(run: Path, dest: Path, every: float = ARCHIVE_EVERY) -> int:
    """Copy the compact results of the completed run `run` into `dest`; return bytes written.

    `ARCHIVE_FILES` whole, and ``states/step_*.npz`` of the steps whose strain is a multiple
    of `every` (to 1e-6; both branches, every cycle), compressed. A full paper member is then
    about 1 MB instead of its run directory's matrix series and checkpoints. The copy is
    written next to `dest` and renamed into place, so an interrupted archive leaves no half
    member that would count as completed.

    Args:
        run: the member's run directory.
        dest: the member's directory in the archive (replaced if it exists).
        every: the strain interval of the particle states kept.

    Raises:
        ValueError: `run` is not a completed run.
    """
    run, dest = Path(run), Path(dest)
    s = run / "summary.json"
    if not s.exists() or json.loads(s.read_text()).get("status") != "completed":
        raise ValueError(f"{run} is not a completed run (summary.json status)")
    tmp = dest.with_name(dest.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "states").mkdir(parents=True)
    for name in ARCHIVE_FILES:
        if (run / name).exists():
            shutil.copy2(run / name, tmp / name)
    for r in read_steps(run):
        k = float(r["strain"]) / every
        if abs(k - round(k)) > 1e-6 / every:
            continue
        src = run / "states" / f"step_{int(r['step']):05d}.npz"
        if src.exists():
            with np.load(src) as z:
                np.savez_compressed(tmp / "states" / src.name, **{a: z[a] for a in z.files})
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(tmp, dest)
    return sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())


def archive(runs: Path, dest: Path, every: float = ARCHIVE_EVERY) -> dict[str, int]:
    """Archive every completed member of the ensemble directory `runs` into `dest`.

    Members already archived with the same scene hash are left as they are.

    Args:
        runs: the ensemble directory.
        dest: the archive directory.
        every: the strain interval of the particle states kept (`archive_member`).

    Returns:
        {member name: bytes} of the members archived now.
    """
    done = {}
    for run in sorted(Path(runs).iterdir()):
        s = run / "summary.json"
        if not s.is_file():
            continue
        summary = json.loads(s.read_text())
        if summary.get("status") != "completed":
            continue
        old = Path(dest) / run.name / "summary.json"
        if old.exists() and json.loads(old.read_text()).get("scene_hash") == summary.get(
                "scene_hash"):
            continue
        done[run.name] = archive_member(run, Path(dest) / run.name, every)
        log.info("archived %s: %.0f kB", run.name, done[run.name] / 1e3)
    return done


# ------------------------------------------------------------------ curves
def read_steps(out: Path) -> list[dict]:
    """The whole rows of ``out/steps.csv`` (empty when there is none).

    A last row without its line end (being written by the run, or torn by a crash) or
    with fields missing is left out: figures and ``--status`` read runs under way.
    """
    p = out / "steps.csv"
    if not p.exists():
        return []
    text = p.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]
    return [r for r in csv.DictReader(lines) if None not in r.values()]


def branches(rows: list[dict], column: str = "force", cycle: int = 1):
    """Loading (ε, y) and unloading (ε, y) of one cycle, by increasing ε; complete.

    The turning point belongs to both branches; unloading is complete when it reaches 0.
    A later cycle's loading starts at the state its previous unloading ended in.

    Args:
        rows: the rows of a run's ``steps.csv`` (`read_steps`).
        column: the column taken as y (e.g. ``force``, in F0).
        cycle: which cycle (1: the first, with the equilibrated start).

    Returns:
        (ε_load, y_load, ε_unload, y_unload, complete): arrays of the two branches and
        whether unloading reached strain 0.
    """
    first = [r for r in rows if int(r["cycle"]) == cycle]
    if cycle > 1:  # its start: where the cycle before ended
        before = [r for r in rows if int(r["cycle"]) == cycle - 1 and r["phase"] == "unload"]
        first = before[-1:] + first if before and first else first
        if first and first[0]["phase"] == "unload":
            first[0] = dict(first[0], phase="load")
    load = [r for r in first if r["phase"] in ("equilibrate", "load")]
    unload = [r for r in first if r["phase"] == "unload"]
    el = np.array([float(r["strain"]) for r in load])
    yl = np.array([float(r[column]) for r in load])
    if unload and len(el):
        eu = np.array([float(r["strain"]) for r in unload] + [el[-1]])
        yu = np.array([float(r[column]) for r in unload] + [yl[-1]])
        order = np.argsort(eu, kind="stable")
        eu, yu = eu[order], yu[order]
    else:
        eu = yu = np.zeros(0)
    complete = bool(len(eu)) and abs(eu[0]) < 1e-12
    return el, yl, eu, yu, complete


def _on_grid(e: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    out = np.full(grid.shape, np.nan)
    if len(e) == 0:
        return out
    inside = (grid >= e.min() - 1e-12) & (grid <= e.max() + 1e-12)
    out[inside] = np.interp(grid[inside], e, y)
    return out


@dataclass
class Averaged:
    """Mean, standard deviation and member count per grid strain, for one branch."""

    strain: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    count: np.ndarray

    @classmethod
    def none(cls, grid: np.ndarray) -> Averaged:
        """A branch on `grid` without data (no member reached any strain)."""
        nan = np.full(len(grid), np.nan)
        return cls(np.asarray(grid), nan, nan, np.zeros(len(grid), dtype=int))


def average(dirs: list[Path], column: str = "force", grid: np.ndarray | None = None,
            cycle: int = 1) -> tuple[Averaged, Averaged]:
    """Average `column` over the members in `dirs`: (loading, unloading).

    Each member's branch is interpolated linearly onto `grid`; strains a member did not
    reach do not count for it.

    Args:
        dirs: the members' run directories.
        column: the ``steps.csv`` column averaged (e.g. ``force``, in F0).
        grid: the common strains; default 0 to the largest strain reached, 101 points.
        cycle: the loading cycle averaged (`branches`).
    """
    curves = [branches(read_steps(d), column, cycle) for d in dirs]
    if grid is None:
        top = max((float(c[0].max()) for c in curves if len(c[0])), default=0.0)
        grid = np.linspace(0.0, top, 101)
    result = []
    for k in (0, 2):
        Y = np.array([_on_grid(c[k], c[k + 1], grid) for c in curves]).reshape(len(curves), -1)
        n = np.sum(np.isfinite(Y), axis=0)
        with np.errstate(invalid="ignore"):
            mean = np.where(n > 0, np.nansum(Y, axis=0) / np.maximum(n, 1), np.nan)
            dev = np.where(np.isfinite(Y), Y - mean, 0.0)
            std = np.where(n > 0, np.sqrt(np.sum(dev**2, axis=0) / np.maximum(n, 1)), np.nan)
        result.append(Averaged(grid, mean, std, n))
    return result[0], result[1]


def write_average(path: Path, loading: Averaged, unloading: Averaged, column: str) -> None:
    """One CSV: strain, then mean/std/count of `column` on loading and on unloading.

    Args:
        path: the CSV file written.
        loading: the averaged loading branch (`average`).
        unloading: the averaged unloading branch, on the same grid.
        column: the averaged column's name (for the header).
    """
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["strain", f"{column}_load_mean", f"{column}_load_std", "load_count",
                    f"{column}_unload_mean", f"{column}_unload_std", "unload_count"])
        for i, e in enumerate(loading.strain):
            w.writerow([f"{e:.6g}", repr(float(loading.mean[i])), repr(float(loading.std[i])),
                        int(loading.count[i]), repr(float(unloading.mean[i])),
                        repr(float(unloading.std[i])), int(unloading.count[i])])


# ------------------------------------------------------------------ where branches differ
@dataclass
class BranchDifference:
    """Where the loading and unloading branches of one run differ most (first cycle).

    Loading and unloading states at the same strain (to 1e-6) are compared particle by
    particle: ``displacement`` is |U_load − U_unload| (in R) and ``angle`` the angle of the
    relative rotation R_loadᵀ R_unload (degrees), both at the strain and particle where the
    angle is largest. ``rot_load`` / ``rot_unload`` are that particle's rotation vectors
    (degrees) on the two branches; ``particles`` counts those turned apart by more than
    ``threshold`` degrees there; ``pairs`` is the number of strains compared.
    """

    strain: float
    particle: int
    displacement: float
    angle: float
    rot_load: np.ndarray
    rot_unload: np.ndarray
    particles: int
    pairs: int
    threshold: float = 1.0

    def describe(self) -> str:
        """One line for a check's detail."""
        if self.angle <= self.threshold:
            return (f"the branches' particle states agree at the {self.pairs} strains compared "
                    f"(largest relative rotation {self.angle:.2g}°)")
        return (f"the branches differ most at {self.strain:.0%}: particle {self.particle} "
                f"turned {self.angle:.1f}° apart (rotation vector "
                f"{np.array2string(self.rot_load, precision=1)}° loading, "
                f"{np.array2string(self.rot_unload, precision=1)}° unloading) and moved "
                f"{self.displacement:.2f} R; {self.particles} particle(s) > "
                f"{self.threshold:g}° apart there")


def branch_difference(out: Path, threshold: float = 1.0) -> BranchDifference | None:
    """Compare the saved particle states of a run's loading and unloading branches.

    Args:
        out: the run directory (``steps.csv`` and ``states/``).
        threshold: the relative rotation, in degrees, above which a particle counts as
            turned apart.

    Returns:
        Where the branches differ most; None when the run has no unloading state at a strain
        that loading also visited (not unloaded yet, or no states saved).
    """
    from .rotations import expm_many

    rows = [r for r in read_steps(out) if int(r["cycle"]) == 1]
    load = {}
    for r in rows:
        if r["phase"] in ("equilibrate", "load"):
            load[round(float(r["strain"]), 6)] = int(r["step"])
    pairs = [(load[k], int(r["step"]), float(r["strain"])) for r in rows
             if r["phase"] == "unload" and (k := round(float(r["strain"]), 6)) in load]
    best = None
    compared = 0
    for i_load, i_unload, strain in pairs:
        paths = [out / "states" / f"step_{i:05d}.npz" for i in (i_load, i_unload)]
        if not all(p.exists() for p in paths):
            continue
        a, b = (np.load(p) for p in paths)
        compared += 1
        rel = np.einsum("pji,pjk->pik", expm_many(a["rot"]), expm_many(b["rot"]))
        cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        angle = np.degrees(np.arccos(cos))
        p = int(np.argmax(angle)) if len(angle) else 0
        if len(angle) and (best is None or angle[p] > best.angle):
            best = BranchDifference(
                strain=strain, particle=p,
                displacement=float(np.linalg.norm(a["U"][p] - b["U"][p])),
                angle=float(angle[p]), rot_load=np.degrees(a["rot"][p]),
                rot_unload=np.degrees(b["rot"][p]),
                particles=int(np.sum(angle > threshold)), pairs=0, threshold=threshold)
    if best is not None:
        best.pairs = compared
    return best
