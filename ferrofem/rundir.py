"""What a run directory holds: the names of a run's outputs (docs/outputs.md).

Light on purpose (no dolfinx, no PETSc): the command line checks --out with it on rank 0
before any rank imports the stack, which has to be initialised on all ranks or none.
"""

from __future__ import annotations

from pathlib import Path

#: The files and folders a run writes in its directory (relax and stretch, docs/outputs.md).
RUN_FILES = ("scene.toml", "summary.json", "steps.csv", "attempts.csv", "steps_superseded.csv",
             "attempts_superseded.csv", "face_reactions.csv",
             "face_reactions_superseded.csv", "particles.pvd", "particles.csv", "particles.vtk",
             "matrix.xdmf", "matrix.h5", "matrix_series.xdmf", "matrix_series.h5")
RUN_FOLDERS = ("states", "particles_series", "checkpoint", "mesh", "matrix_series",
               "hard_steps")


def holds_run(out: Path) -> str | None:
    """The first file or folder of an earlier run in `out`, or None."""
    out = Path(out)
    return next((n for n in RUN_FILES + RUN_FOLDERS if (out / n).exists()), None)
