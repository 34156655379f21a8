"""Checkpoints of a stretch run and their resume; the hard steps kept for replays.

`Checkpoints.write` saves the state every few accepted steps, and during the set-up at every
point it can go on from (phase "setup", `ferrofem.continuation.Setup`), atomically (a new
directory renamed over the old one), with the mesh the run is on (mesh/, linked); `Checkpoints.load`
restores a `Ferrogel` to the last one, refusing a checkpoint of another scene, rank count,
mesh or partition. `keep_hard_step` copies the checkpoint before a hard step to hard_steps/
for `benchmarks/replay.py` (docs/outputs.md, docs/clusters.md).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import io
from .options import SolverOptions
from .records import RunRecords

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1


class ResumeError(RuntimeError):
    """A checkpoint is missing or does not fit the scene, the rank count or the mesh."""


class CheckpointError(RuntimeError):
    """A checkpoint could not be written (a full disk, a quota); raised on every rank."""


class SetupInterrupted(Exception):
    """The run stopped in its set-up, after a checkpoint (``stop_in_setup``, tests)."""


def setup_line(setup: dict) -> str:
    """Where a saved set-up stands (`ferrofem.continuation.Setup` as a dict), for the log."""
    fire = setup.get("fire")
    if fire:
        return f"{setup['stage']}: FIRE step {fire['step']}"
    if setup.get("t"):
        return f"{setup['stage']}: fraction {setup['t']:.4g}"
    return f"before {setup.get('stage')}"


@dataclass
class Progress:
    """Where the protocol is (saved in checkpoints)."""

    step: int = 0  # accepted steps so far (row count of steps.csv, equilibration = step 0)
    cycle: int = 1
    phase: str = "load"  # "setup" (before step 0) | "load" | "unload" | "done"
    strain: float = 0.0
    h: float = 0.0  # current step size
    L0: float = 0.0
    x0_left: float = 0.0
    x0_right: float = 0.0
    wall_s: float = 0.0  # wall time spent before this process (resumed runs)
    stopped: str = ""
    calm: int = 0  # easy steps in a row at the current size (`StepController`)
    troubled: int = 0  # failed attempts since the last step accepted without one
    early_descent: bool = False  # a descent was tried in this row of failures (`StretchRun`)
    setup: dict = field(default_factory=dict)  # phase "setup": the `Setup` reached


class Checkpoints:
    """The checkpoint/, mesh/ and hard_steps/ folders of one run in `out`.

    Args:
        scene: the run's scene (its hash identifies the checkpoint's scene).
        out: the run's directory.
        comm: MPI communicator (one z file per rank).
        options: the solver options (``keep_hard_max``).
        records: the run's records (a resume sets aside the rows it recomputes).
        mesh_kept: whether mesh/ already holds the run's mesh.
    """

    def __init__(self, scene, out: Path, comm, options: SolverOptions, records: RunRecords,
                 mesh_kept: bool):
        self.scene, self.out, self.comm, self.rank = scene, Path(out), comm, comm.rank
        self.options, self.records, self.mesh_kept = options, records, mesh_kept

    @classmethod
    def opened(cls, scene, out: Path, comm, options: SolverOptions, records: RunRecords,
               resume: bool) -> tuple[Checkpoints, Path | None]:
        """The run's checkpoints, and the mesh file a resume reads (else None: the cache's).

        Collective (it also waits for rank 0's preparation of `out`). With `resume` the
        checkpoint is checked first (`precheck`, before any mesh is built: a refusal costs
        nothing), and the run goes on on its own mesh/ copy where it has one.
        """
        own = records.path("mesh") / f"ferrogel-{scene.geometry_hash()}.msh"
        mesh_kept = comm.bcast(own.exists() if comm.rank == 0 else None, root=0)
        ckpt = cls(scene, out, comm, options, records, mesh_kept)
        if resume:
            ckpt.precheck()
        if resume and mesh_kept:  # the mesh the checkpoints were written on
            log.info("resuming on the run's own mesh %s", own)
            return ckpt, own
        return ckpt, None

    def path(self, *parts) -> Path:
        """A path inside the run's directory."""
        return self.out.joinpath(*parts)

    def partition_key(self, fg) -> str:
        """The mesh partition as seen from every rank (a checkpoint is per rank)."""
        coords = fg.V.tabulate_dof_coordinates()[:fg.n_nodes]
        local = f"{fg.n_free}:{float(np.round(coords, 10).sum()):.10e}"
        return "|".join(self.comm.allgather(local))

    def write(self, fg, prog: Progress, t0: float, arrays: dict | None = None) -> None:
        """Write checkpoint/ atomically: a new directory renamed over the old one.

        Args:
            fg: the `Ferrogel` whose state (z, terms, field, constraint values) is saved.
            prog: where the protocol is.
            t0: ``time.perf_counter()`` when the run started in this process; the wall time
                since then is added to ``prog.wall_s`` in the saved progress.
            arrays: further per-rank arrays, {name: this rank's values} (a FIRE set-up's
                velocity), saved as NAME_rankR.npy and read back by `array`.

        Raises:
            CheckpointError: on every rank, where any rank could not write its part.
        """
        tmp = self.path(".checkpoint.tmp")
        final = self.path("checkpoint")
        problem = None
        if self.rank == 0:
            try:
                shutil.rmtree(tmp, ignore_errors=True)
                tmp.mkdir()
            except OSError as err:
                problem = f"rank 0: {err}"
        self._agree(problem)
        mult = fg.multipliers()
        # the prescribed face values are not in z (`relax` ramps them from 0)
        arrays = {"dir_values": fg.dir_values, **(arrays or {})}
        state = {"z": fg.z.getArray(readonly=True).copy()}
        if mult is not None:  # ν = ½: the cell pressures are part of the state
            state["pressure"] = mult
        problem = None
        try:
            self.write_rank_files(tmp, {**state, **arrays})
        except OSError as err:
            problem = f"rank {self.rank}: {err}"
        self._agree(problem)
        from .magnetics import FreeMoments

        terms = []
        for t in fg.terms:
            terms.append({"kind": "free" if isinstance(t, FreeMoments) else "cov",
                          "a": t.a.tolist(), "moment": t.moment, "field": t.field.tolist()})
        saved = asdict(prog)
        saved["wall_s"] = prog.wall_s + time.perf_counter() - t0
        meta = {"format": CHECKPOINT_FORMAT, "scene_hash": self.scene.scene_hash(),
                "ranks": self.comm.size, "partition": self.partition_key(fg),
                "mesh": self.mesh_stats(fg),
                "progress": saved, "terms": terms, "field": fg.field.tolist(),
                "fix_moments_pending": fg.fix_moments_pending,
                "constraints_rhs": list(fg.constraints.rhs), "arrays": sorted(arrays)}
        problem = None
        if self.rank == 0:
            try:
                io.write_json(tmp / "meta.json", meta)
                old = self.path(".checkpoint.old")
                shutil.rmtree(old, ignore_errors=True)
                if final.exists():
                    os.replace(final, old)
                os.replace(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
                if not self.mesh_kept:
                    self.keep_mesh(fg)
            except OSError as err:
                problem = f"rank 0: {err}"
        self._agree(problem)
        self.mesh_kept = True

    def write_rank_files(self, folder: Path, arrays: dict) -> None:
        """This rank's arrays as NAME_rankR.npy in `folder` (may raise OSError)."""
        for name, values in arrays.items():
            np.save(folder / f"{name}_rank{self.rank}.npy", np.asarray(values))

    def _agree(self, problem: str | None) -> None:
        """Collective: raise `CheckpointError` on every rank if any rank had a problem.

        A rank that failed alone and raised would leave the others waiting in the next
        collective call for ever (a hung cluster job); this way all of them stop together.
        """
        problems = [p for p in self.comm.allgather(problem) if p]
        if problems:
            raise CheckpointError(
                f"checkpoint not written in {self.out}: {'; '.join(problems)} (the last "
                "complete one, checkpoint/ or .checkpoint.old/, is kept)")

    @staticmethod
    def mesh_stats(fg) -> dict:
        """The mesh's cells, vertices and quality: what identifies a build."""
        info = fg.mesh_info
        return {"cells": int(info.cells), "vertices": int(info.vertices),
                "quality_min": round(float(info.quality_min), 9)}

    def keep_mesh(self, fg) -> None:
        """Rank 0: link (or copy) the mesh file and its sidecar into mesh/."""
        src = Path(fg.mesh_info.path)
        dst = self.path("mesh")
        dst.mkdir(exist_ok=True)
        for f in (src, src.with_suffix(".json")):
            if f.exists():
                io.link_or_copy(f, dst / f.name)

    def keep_hard_step(self, prog: Progress, newton_its: int, failed: int) -> None:
        """Copy the last checkpoint (before accepted step `prog.step`) to hard_steps/.

        Nothing is kept once ``keep_hard_max`` steps are kept already.

        Args:
            prog: where the protocol is (the hard step is ``prog.step``).
            newton_its: Newton iterations the hard step took (written to why.json).
            failed: failed attempts before the step was accepted (written to why.json).
        """
        if self.rank == 0:
            root = self.path("hard_steps")
            kept = sorted(root.glob("step_*")) if root.exists() else []
            src = self.path("checkpoint")
            meta = src / "meta.json"
            if len(kept) >= self.options.keep_hard_max:
                log.info("hard step %d not kept: %d kept already (keep_hard_max)",
                         prog.step, len(kept))
            elif meta.exists():
                dst = root / f"step_{prog.step:05d}"
                tmp = root / f".step_{prog.step:05d}.tmp"
                shutil.rmtree(tmp, ignore_errors=True)
                tmp.mkdir(parents=True)
                shutil.copytree(src, tmp / "checkpoint")
                if self.path("mesh").is_dir():
                    (tmp / "mesh").mkdir()
                    for f in self.path("mesh").iterdir():
                        io.link_or_copy(f, tmp / "mesh" / f.name)
                for name in ("scene.toml", "steps.csv", "attempts.csv"):
                    if self.path(name).exists():
                        shutil.copy(self.path(name), tmp / name)
                from_step = json.loads(meta.read_text())["progress"]["step"]
                io.write_json(tmp / "why.json", {
                    "step": prog.step, "strain": prog.strain, "phase": prog.phase,
                    "newton_its": newton_its, "failed_attempts": failed,
                    "checkpoint_step": from_step,
                    "replay": f"benchmarks/replay.py {dst} --steps {prog.step - from_step}"})
                shutil.rmtree(dst, ignore_errors=True)
                os.replace(tmp, dst)
                log.info("hard step %d (%d Newton iterations, %d failed attempts): the "
                         "checkpoint of step %d kept in %s", prog.step, newton_its, failed,
                         from_step, dst)
        self.comm.barrier()

    def precheck(self) -> None:
        """`--resume`, before the mesh is built: the checkpoint is complete and fits.

        Collective; rank 0 reads. Raises `ResumeError` naming the problem: no checkpoint, an
        unreadable meta.json or state file (a file cut short), another rank count, or
        another scene, named key by key against the run's scene.toml.
        """
        problem = self._precheck_problem() if self.rank == 0 else None
        problem = self.comm.bcast(problem, root=0)
        if problem is not None:
            raise ResumeError(problem)

    def _precheck_problem(self) -> str | None:
        from .scene import SceneError, load_scene, scene_differences

        final = self.path("checkpoint")
        if not (final / "meta.json").exists():
            return f"--resume: no checkpoint in {final}"
        restart = ("; the run cannot continue from it: start it again with --overwrite "
                   "(or from a copy in hard_steps/, benchmarks/replay.py)")
        try:
            meta = json.loads((final / "meta.json").read_text())
            ranks, saved_hash = int(meta["ranks"]), meta["scene_hash"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            return f"--resume: {final / 'meta.json'} is unreadable ({err}){restart}"
        if saved_hash != self.scene.scene_hash():
            try:
                diff = scene_differences(load_scene(self.path("scene.toml")), self.scene)
            except (SceneError, OSError):
                diff = []
            what = ("; changed: " + "; ".join(diff)) if diff else (
                f" (hash {saved_hash} vs {self.scene.scene_hash()})")
            return ("--resume: the scene differs from the one the checkpoint was written for"
                    f"{what}. Resume with the run's own scene ({self.path('scene.toml')}), or "
                    "start a new run in another directory")
        if ranks != self.comm.size:
            return (f"--resume: checkpoint written on {ranks} ranks; resume with mpirun -n "
                    f"{ranks}")
        # ν = ½: the cell pressures are part of the state (`write`)
        kinds = ("z", "pressure") if self.scene.matrix.poisson_ratio >= 0.5 else ("z",)
        kinds += tuple(meta.get("arrays", ()))
        for r in range(ranks):
            for kind in kinds:
                f = final / f"{kind}_rank{r}.npy"
                try:
                    np.load(f, mmap_mode="r")  # reads the header, checks the length
                except (OSError, ValueError) as err:
                    return f"--resume: {f} is unreadable ({err}){restart}"
        return None

    def load(self, fg) -> Progress:
        """Restore `fg` to the checkpoint; its progress. Refuses one that does not fit.

        Call `precheck` first (before `fg` is built): it checks what needs no mesh (the
        checkpoint's files, scene, rank count); here the mesh and its partition.
        """
        from .magnetics import CovMagnetics

        final = self.path("checkpoint")
        meta = json.loads((final / "meta.json").read_text()) if self.rank == 0 else None
        meta = self.comm.bcast(meta, root=0)
        if "mesh" in meta and meta["mesh"] != self.mesh_stats(fg):
            raise ResumeError(
                f"--resume: the checkpoint was written on another mesh ({meta['mesh']}) than "
                f"{fg.mesh_info.path} ({self.mesh_stats(fg)}). A rebuilt mesh differs (gmsh's "
                "HXT is not reproducible); the run keeps the checkpoint's mesh in mesh/, which "
                "a resume reads: restore it there, or copy the original .msh and .json into "
                "the mesh cache")
        # the terms as they were (cov-alternating: moments already fixed), then the clamps
        if fg.fix_moments_pending and not meta["fix_moments_pending"]:
            t = meta["terms"][0]
            fg.replace_terms([CovMagnetics(fg.centers, np.array(t["a"]), t["moment"])])
        prog = Progress(**meta["progress"])
        if prog.step > 0 or prog.L0 > 0:
            fg.fix_clamps()
        if self.partition_key(fg) != meta["partition"]:
            raise ResumeError("--resume: the mesh partition differs from the checkpoint's "
                              "(checkpoints are per rank; on more than one rank, those written "
                              "before the coordinate-bisection partition, ferrofem commit "
                              "b8d9e49, cannot be resumed)")
        for t, saved in zip(fg.terms, meta["terms"], strict=True):
            if saved["kind"] == "free":
                t.set_reference(np.array(saved["a"]))
        if "dir_values" in meta.get("arrays", ()):
            fg.set_load(self.array("dir_values"), meta["constraints_rhs"])
        else:  # written before the face values were saved: past `relax`, they are its target
            past_relax = prog.phase != "setup" or prog.setup.get("stage") == "field"
            fg.set_load(fg.dir_target if past_relax else fg.dir_values,
                        meta["constraints_rhs"])
        fg.set_field(np.array(meta["field"]))
        if fg.multipliers() is not None:  # (`precheck` found the file readable)
            fg.set_multipliers(np.load(final / f"pressure_rank{self.rank}.npy"))
        arr = np.load(final / f"z_rank{self.rank}.npy")
        fg.z.getArray()[:] = arr
        fg.z.assemble()
        fg.set_state(fg.z)
        # steps.csv and states beyond the checkpoint are recomputed; their rows (and those of
        # the failed attempts before them) are set aside in *_superseded.csv, not lost (a
        # set-up checkpoint: every row, the equilibrated state's included)
        if self.rank == 0:
            self.records.drop_beyond(-1 if prog.phase == "setup" else prog.step)
        self.comm.barrier()
        return prog

    def setup_saver(self, fg, t0: float, wall_before: float = 0.0,
                    stop_in_setup: int | None = None):
        """The `save` callback of `Ferrogel.equilibrate`: each call writes a checkpoint.

        The checkpoint's progress has phase "setup" and the `Setup` reached (FIRE's velocity
        as the array fire_v). `wall_before`: the wall time of the run's earlier segments.
        After `stop_in_setup` saves it raises `SetupInterrupted` (tests).
        """
        saves = [0]

        def save(state, v) -> None:
            prog = Progress(step=0, phase="setup", wall_s=wall_before, setup=asdict(state))
            arrays = {"fire_v": v.getArray(readonly=True).copy()} if v is not None else None
            self.write(fg, prog, t0, arrays)
            saves[0] += 1
            log.info("set-up saved (%s)", setup_line(prog.setup))
            if stop_in_setup is not None and saves[0] >= stop_in_setup:
                raise SetupInterrupted(f"interrupted in the set-up ({setup_line(prog.setup)})")
        return save

    def setup_resumed(self, prog: Progress):
        """(setup, this rank's FIRE velocity or None) of a loaded set-up checkpoint."""
        from .continuation import Setup

        setup = Setup(**prog.setup)
        return setup, self.array("fire_v") if setup.fire is not None else None

    def array(self, name: str) -> np.ndarray:
        """This rank's part of the checkpoint's array `name` (`write`'s `arrays`)."""
        return np.load(self.path("checkpoint", f"{name}_rank{self.rank}.npy"))
