"""The records of a stretch run: steps.csv, attempts.csv, the states and ParaView series.

`RunRecords` writes them on rank 0, each row synced to disk as it is accepted: an
interrupted run loses nothing it recorded. The columns are `STEP_COLUMNS` and
`ATTEMPT_COLUMNS` (docs/outputs.md).
"""

from __future__ import annotations

import csv
import logging
import os
import shutil
import time
from io import StringIO
from pathlib import Path

import numpy as np

from . import io
from .rundir import RUN_FILES, RUN_FOLDERS

log = logging.getLogger(__name__)

STEP_COLUMNS = ("step,cycle,phase,strain,force,energy_elastic,energy_dipole,energy_zeeman,"
                "energy_wca,S_m,S_r,S_m_tilde,S_r_tilde,newton_its,stable,min_J,wall_s,"
                "step_size,energy_total,negative_eigs,escaped,force_left,force_right,"
                "residuals,jacobians,inverted_cells,chord_its").split(",")
ATTEMPT_COLUMNS = ("step,cycle,phase,strain_from,target,step_size,wall_s_lost,residuals,"
                   "jacobians,reason").split(",")


def _seconds(text) -> float:
    """A wall time from a CSV field; 0 where it is empty or not a number (a torn row)."""
    try:
        return float(text)
    except (TypeError, ValueError):
        return 0.0


class RunRecords:
    """The files of one stretch run in `out` (written by rank 0 of `comm`)."""

    def __init__(self, out: Path, comm):
        self.out, self.comm, self.rank = Path(out), comm, comm.rank

    def clear(self) -> None:
        """Rank 0: remove every output of an earlier run (a fresh, not resumed, run).

        The files of `RUN_FILES` and folders of `RUN_FOLDERS`; other files are left.
        """
        for name in RUN_FILES:
            self.path(name).unlink(missing_ok=True)
        for old in self.out.glob("matrix_series_resumed_*"):  # (the one-file series format)
            old.unlink()
        for name in RUN_FOLDERS:
            shutil.rmtree(self.path(name), ignore_errors=True)

    def path(self, *parts) -> Path:
        """A path inside the run's directory."""
        return self.out.joinpath(*parts)

    def write_step(self, row: dict) -> None:
        """Append an accepted step to steps.csv (rank 0), synced to disk."""
        if self.rank != 0:
            return
        path = self.path("steps.csv")
        new = not path.exists()
        with open(path, "a") as f:
            if new:
                f.write(",".join(STEP_COLUMNS) + "\n")
            vals = []
            for k in STEP_COLUMNS:
                v = row[k]
                if isinstance(v, str):
                    vals.append(v)
                elif isinstance(v, (bool, int, np.integer)):
                    vals.append(str(int(v)))
                else:
                    vals.append(repr(float(v)))
            f.write(",".join(vals) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def write_face_reactions(self, step: int, reactions: dict) -> None:
        """Append the held faces' reactions of an accepted step to face_reactions.csv (rank 0).

        Args:
            step: the step's number.
            reactions: {face: (fx, fy, fz)} in F0, the held faces only.
        """
        if self.rank != 0 or not reactions:
            return
        path = self.path("face_reactions.csv")
        new = not path.exists()
        with open(path, "a") as f:
            if new:
                f.write(",".join(["step"] + [f"{face}_{c}" for face in reactions
                                             for c in ("fx", "fy", "fz")]) + "\n")
            f.write(",".join([str(step)] + [repr(float(v)) for r in reactions.values()
                                            for v in r]) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def write_attempt(self, row: dict) -> None:
        """Append a failed attempt to attempts.csv (rank 0; the reason quoted as CSV)."""
        if self.rank != 0:
            return
        path = self.path("attempts.csv")
        new = not path.exists()
        with open(path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(ATTEMPT_COLUMNS)
            w.writerow([row[k] if isinstance(row[k], (str, int)) else repr(float(row[k]))
                        for k in ATTEMPT_COLUMNS])
            f.flush()
            os.fsync(f.fileno())

    def attempts_total(self, name: str = "attempts.csv") -> tuple[int, float]:
        """(failed attempts, wall seconds they cost) over the run, from attempts.csv.

        With `name` = attempts_superseded.csv: of the rows resumes set aside.
        """
        path = self.path(name)
        if not path.exists():
            return 0, 0.0
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        # (a torn row, set aside by a resume, has its cost unknown: counted, at no cost)
        return len(rows), float(sum(_seconds(r.get("wall_s_lost")) for r in rows))

    def rows(self, name: str) -> int:
        """The number of data rows of the CSV file `name` (0 if there is none)."""
        path = self.path(name)
        if not path.exists():
            return 0
        with open(path, newline="") as f:
            return max(sum(1 for _ in csv.reader(f)) - 1, 0)

    def save_state(self, fg, step: int, strain: float) -> None:
        """Write states/step_NNNNN.npz and the particles' ParaView frame of a state.

        Collective (the particle reactions); rank 0 writes.

        Args:
            fg: the `Ferrogel`, at the state.
            step: the accepted step's number (NNNNN).
            strain: the state's strain (saved in the .npz).
        """
        U, rot = fg.particle_state()
        m = fg.moments()
        F, T = fg.particle_reactions()
        if self.rank == 0:
            d = self.path("states")
            d.mkdir(exist_ok=True)
            tmp = d / f".step_{step:05d}.tmp.npz"
            np.savez(tmp, strain=strain, centers=fg.centers, U=U, rot=rot, moments=m, F=F, T=T)
            os.replace(tmp, d / f"step_{step:05d}.npz")
            R = np.array([fg.rotation(p) for p in range(fg.N)]).reshape(-1, 3, 3)
            ps = self.path("particles_series")
            ps.mkdir(exist_ok=True)
            io.write_particles_vtk(ps / f"particles_{step:05d}.vtk", fg.centers, U, R, m)
            self.write_pvd(step)

    def write_pvd(self, last: int) -> None:
        """Rewrite particles.pvd for the frames 0 … `last`."""
        lines = ['<?xml version="1.0"?>', '<VTKFile type="Collection" version="0.1">',
                 "<Collection>"]
        for k in range(last + 1):
            lines.append(f'<DataSet timestep="{k}" file="particles_series/particles_{k:05d}.vtk"/>')
        lines += ["</Collection>", "</VTKFile>"]
        io.atomic_write_text(self.path("particles.pvd"), "\n".join(lines) + "\n")

    # ------------------------------------------------------------------ checkpoints
    def set_aside(self, name: str, header: list[str], rows: list[list[str]]) -> None:
        """Append rows a resume recomputes to NAME_superseded.csv, with the resume's time.

        Args:
            name: the CSV file the rows come from (e.g. ``steps.csv``).
            header: its header (written, with ``resumed_at``, if the file is new).
            rows: the rows set aside.
        """
        path = self.path(name.replace(".csv", "_superseded.csv"))
        when = time.strftime("%Y-%m-%dT%H:%M:%S")
        buf = StringIO()
        w = csv.writer(buf, lineterminator="\n")
        if not path.exists():
            w.writerow([*header, "resumed_at"])
        # a torn row (`drop_beyond`) padded with empty fields: resumed_at stays in its column
        w.writerows([*r[:len(header)], *[""] * (len(header) - len(r)), when] for r in rows)
        with open(path, "a", newline="") as f:
            f.write(buf.getvalue())

    def drop_beyond(self, step: int) -> None:
        """Rank 0: move the rows of steps after `step` to NAME_superseded.csv (a resume).

        A row torn by a crash while it was written (fewer fields than the header, or no
        step number: only the last row can be, each is synced as it is written) is set
        aside with them, so that the resumed run's rows do not continue it.
        """
        for name in ("steps.csv", "attempts.csv", "face_reactions.csv"):
            path = self.path(name)
            if not path.exists():
                continue
            with open(path, newline="") as f:
                text = f.read()
            rows = list(csv.reader(StringIO(text)))
            if not rows:
                continue
            keep, dropped, width = rows[:1], [], len(rows[0])
            if len(rows) == 1 and not text.endswith("\n"):
                path.unlink()  # the header itself torn: the resumed run writes it anew
                continue
            for r in rows[1:]:
                whole = len(r) == width and r[0].isascii() and r[0].isdigit()
                if not whole:
                    log.warning("%s: a torn row set aside (%d of %d fields): %s", name,
                                len(r), width, ",".join(r)[:80])
                (keep if whole and int(r[0]) <= step else dropped).append(r)
            if not dropped:
                continue
            self.set_aside(name, rows[0], dropped)
            buf = StringIO()
            # (the line ends the file's writer uses: csv's for attempts, "\n" for the others)
            end = "\r\n" if name == "attempts.csv" else "\n"
            csv.writer(buf, lineterminator=end).writerows(keep)
            io.atomic_write_text(path, buf.getvalue())
