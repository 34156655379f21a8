"""Run outputs (docs/outputs.md): scene.toml, particles.csv, summary.json and ParaView files.

All writers are collective where they touch distributed data (the matrix XDMF file) and write
small files on rank 0 only. Files are written to a temporary name and renamed, so an
interrupted run never leaves a half-written file behind.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.io
import dolfinx.log

import numpy as np

log = logging.getLogger(__name__)

PARTICLE_COLUMNS = ("index,x,y,z,ux,uy,uz,rx,ry,rz,mx,my,mz,fx,fy,fz,tx,ty,tz").split(",")


def atomic_write_text(path: Path, text: str) -> None:
    """Write text to path via a temporary file and an atomic rename.

    Args:
        path: the file written (replaced if it exists).
        text: its content.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def link_or_copy(src: Path, dst: Path) -> None:
    """Make dst the file src: a hard link where the file system allows it, else a copy.

    Atomic (a temporary name renamed over dst). A hard link costs no space and keeps the
    content even if src is later replaced by a rename (a rebuilt mesh in the cache).

    Args:
        src: the existing file.
        dst: the new name (replaced if it exists).
    """
    dst = Path(dst)
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copy2(src, tmp)
    os.replace(tmp, dst)


def particle_table(centers, U, rot, moments, forces, torques) -> np.ndarray:
    """Stack the per-particle columns of particles.csv into an (N, 19) array.

    Args:
        centers: (N, 3) reference centres, in R.
        U: (N, 3) translations, in R.
        rot: (N, 3) total rotation vectors (radians).
        moments: (N, 3) magnetic moments, in m0.
        forces: (N, 3) reaction forces of the matrix on the particles, in F0.
        torques: (N, 3) reaction torques about the centres, in F0 R.
    """
    n = len(centers)
    cols = [np.arange(n), centers, U, rot, moments, forces, torques]
    # (widths given: a scene of face loads only has no particles, and reshape(0, -1) fails)
    return np.hstack([np.asarray(c, dtype=float).reshape(n, w)
                      for c, w in zip(cols, (1, 3, 3, 3, 3, 3, 3), strict=True)])


def write_particles_csv(path: Path, table: np.ndarray) -> None:
    """Write particles.csv (rank 0 only: call from rank 0).

    Args:
        path: the CSV file written.
        table: the (N, 19) rows of `particle_table`.
    """
    lines = [",".join(PARTICLE_COLUMNS)]
    for row in table:
        lines.append(",".join([str(int(row[0]))] + [repr(float(v)) for v in row[1:]]))
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_particles_csv(path: Path) -> dict[str, np.ndarray]:
    """Read particles.csv into a dict of columns."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(PARTICLE_COLUMNS)}


def write_json(path: Path, obj: dict) -> None:
    """Write a JSON file atomically (rank 0 only).

    Args:
        path: the file written.
        obj: the content; NumPy scalars and arrays and paths are converted.
    """
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_jsonable) + "\n")


def _jsonable(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_particles_vtk(path: Path, centers, U, R, moments) -> None:
    """Write the particles as a legacy-VTK point set with glyph vectors (rank 0 only).

    Point data: displacement, moment, and the particle frame axes axis_x, axis_y, axis_z
    (columns of the rotation matrix), for ParaView's Glyph filter; radius 1.

    Args:
        path: the VTK file written.
        centers: (N, 3) reference centres, in R.
        U: (N, 3) translations, in R (the points are centres + U).
        R: (N, 3, 3) rotation matrices of the particle frames.
        moments: (N, 3) magnetic moments, in m0.
    """
    x = np.asarray(centers) + np.asarray(U)
    n = len(x)
    out = ["# vtk DataFile Version 3.0", "ferrofem particles", "ASCII", "DATASET POLYDATA",
           f"POINTS {n} double"]
    out += [" ".join(repr(float(v)) for v in p) for p in x]
    out.append(f"VERTICES {n} {2 * n}")
    out += [f"1 {i}" for i in range(n)]
    out.append(f"POINT_DATA {n}")
    out.append("SCALARS radius double 1")
    out.append("LOOKUP_TABLE default")
    out += ["1.0"] * n

    def vec(name, arr):
        out.append(f"VECTORS {name} double")
        out.extend(" ".join(repr(float(v)) for v in a) for a in np.asarray(arr).reshape(n, 3))

    vec("displacement", U)
    vec("moment", moments)
    R = np.asarray(R).reshape(n, 3, 3)
    for k, name in enumerate(("axis_x", "axis_y", "axis_z")):
        vec(name, R[:, :, k])
    atomic_write_text(path, "\n".join(out) + "\n")


class _Frames:
    """The displacement as XDMF writes it, and the check before each frame (collective).

    XDMF stores a function at the mesh geometry nodes, so u is interpolated to the geometry's
    degree where they differ. On curved (order-2) cells dolfinx then evaluates u at the
    geometry nodes, which pulls each node back into its cell by Newton's method; in a badly
    distorted curved cell that fails with a RuntimeError on the rank owning it, while the
    other ranks would go on into the collective HDF5 write and wait forever. So before each
    frame on curved cells every rank evaluates its own cells' nodes and the ranks agree.
    """

    def __init__(self, u: dolfinx.fem.Function):
        mesh = u.function_space.mesh
        gdeg = mesh.geometry.cmap.degree
        self.u, self.mesh, self.comm = u, mesh, mesh.comm
        self.stopped = False  # set when a frame could not be written
        if u.function_space.ufl_element().degree() != gdeg:
            W = dolfinx.fem.VectorFunctionSpace(mesh, ("Lagrange", gdeg))
            self.out = dolfinx.fem.Function(W, name="displacement")
        else:
            self.out = None
        self._nodes = None
        if gdeg > 1:  # each owned cell's geometry nodes, for the check before a frame
            n_cells = mesh.topology.index_map(mesh.topology.dim).size_local
            dofs = mesh.geometry.dofmap.array.reshape(-1, mesh.geometry.dofmap.offsets[1])
            dofs = dofs[:n_cells]
            self._nodes = (mesh.geometry.x[dofs.ravel()],
                           np.repeat(np.arange(n_cells, dtype=np.int32), dofs.shape[1]))

    def problem(self) -> str | None:
        """Why u cannot be written now (the first rank's error, the same on all), or None."""
        why = ""
        if self._nodes is not None:
            try:
                self.u.eval(*self._nodes)
            except RuntimeError as err:
                why = str(err) or type(err).__name__
        whys = [w for w in self.comm.allgather(why) if w]
        return whys[0] if whys else None

    def function(self) -> dolfinx.fem.Function:
        """The function to write: u, or its interpolant at the geometry's degree."""
        if self.out is None:
            return self.u
        self.out.interpolate(self.u)
        return self.out

    def ready(self, t: float) -> bool:
        """Whether the frame of time t can be written (collective).

        The first failure stops the frames for good, with a warning.
        """
        if self.stopped:
            return False
        why = self.problem()
        if why is not None:
            self.stopped = True
            if self.comm.rank == 0:
                log.warning("matrix series stopped at t = %g: the displacement cannot be "
                            "evaluated at the nodes of a distorted curved cell (%s); the steps "
                            "and states are written on (geometry_order = 1 avoids it)", t, why)
        return not self.stopped


class MatrixWriter:
    """One XDMF file of the deformed matrix (displacement; warp by vector in ParaView).

    A frame that cannot be written (`_Frames`) ends the file with a warning; the run goes on.
    """

    def __init__(self, path: Path, u: dolfinx.fem.Function):
        self.frames = _Frames(u)
        self.file = dolfinx.io.XDMFFile(self.frames.comm, str(path), "w")
        self.file.write_mesh(self.frames.mesh)

    @property
    def stopped(self) -> bool:
        """Whether a frame could not be written (the file ends before it)."""
        return self.frames.stopped

    def write(self, t: float) -> None:
        """Append the current displacement at time t (collective; skipped once stopped)."""
        if self.frames.ready(t):
            self.file.write_function(self.frames.function(), t)

    def close(self) -> None:
        """Close the file (collective)."""
        self.file.close()


class MatrixSeries:
    """The matrix time series of a stretch run: DIR/matrix_series.xdmf over DIR/matrix_series/.

    Written so that a killed run loses at most the frame being written, and a resumed run
    continues the same series:

    - the mesh is written once per process (``mesh_K.xdmf|h5``: a resume may partition it
      differently, so each segment K of the run has its own), each frame into its own
      ``frame_NNNNN.h5`` (NNNNN the step), renamed into place once it is closed;
    - ``frames.json`` lists the frames written, and the index ``matrix_series.xdmf`` (a
      temporal collection of them, readable by ParaView) is rewritten from it after each
      frame; both are replaced atomically, so they only ever name complete files;
    - `resume_step`: the frames after that step (the last checkpoint's, which the resumed
      run recomputes) are dropped, the others kept.

    A frame that cannot be written (`_Frames`) ends the series with a warning; the run goes
    on. Collective.
    """

    def __init__(self, out: Path, u: dolfinx.fem.Function, resume_step: int | None = None):
        self.frames = _Frames(u)
        self.comm = self.frames.comm
        self.index = Path(out) / "matrix_series.xdmf"
        self.dir = Path(out) / "matrix_series"
        self.list = self.dir / "frames.json"
        entries, segment = [], 0
        if self.comm.rank == 0:
            if resume_step is None:
                shutil.rmtree(self.dir, ignore_errors=True)
                self.index.unlink(missing_ok=True)
            elif self.list.exists():
                try:
                    entries = json.loads(self.list.read_text())["frames"]
                    for e in entries:
                        if e["step"] > resume_step:
                            (self.dir / e["file"]).unlink(missing_ok=True)
                    entries = [e for e in entries if e["step"] <= resume_step]
                except (OSError, ValueError, KeyError, TypeError) as err:
                    log.warning("matrix series: %s is unreadable (%s); it starts again",
                                self.list, err)
                    entries = []
            self.dir.mkdir(parents=True, exist_ok=True)
            # one past the highest: a kept frame's mesh file is never written over
            done = [int(p.stem.split("_")[1]) for p in self.dir.glob("mesh_*.xdmf")
                    if p.stem.split("_")[1].isdigit()]
            segment = max(done, default=-1) + 1
        self.entries = entries
        self.segment = self.comm.bcast(segment, root=0)
        self.mesh_name = f"mesh_{self.segment}"
        f = dolfinx.io.XDMFFile(self.comm, str(self.dir / f"{self.mesh_name}.xdmf"), "w")
        f.write_mesh(self.frames.mesh)
        f.close()
        if self.comm.rank == 0:
            self.mesh_xml = _grid_parts(self.dir / f"{self.mesh_name}.xdmf",
                                        ("Topology", "Geometry"), self.dir.name)
            self._write_index()

    @property
    def stopped(self) -> bool:
        """Whether a frame could not be written (the series ends before it)."""
        return self.frames.stopped

    def write(self, step: int) -> None:
        """Add the current displacement as the frame of `step` (collective)."""
        if not self.frames.ready(step):
            return
        name = f"frame_{step:05d}"
        tmp = self.dir / f".{name}.xdmf"
        with _quiet_dolfinx():  # (the frame file has no mesh: the index supplies it)
            f = dolfinx.io.XDMFFile(self.comm, str(tmp), "w")
            f.write_function(self.frames.function(), float(step))
            f.close()
        if self.comm.rank == 0:
            attribute = _grid_parts(tmp, ("Attribute",), self.dir.name, f"{name}.h5")
            os.replace(tmp.with_suffix(".h5"), self.dir / f"{name}.h5")
            tmp.unlink()
            self.entries = [e for e in self.entries if e["step"] < step]
            self.entries.append({"step": step, "file": f"{name}.h5", "mesh": self.mesh_name,
                                 "grid": self.mesh_xml + attribute})
            self._write_index()

    def _write_index(self) -> None:
        write_json(self.list, {"frames": self.entries})
        grids = []
        for e in self.entries:
            grids.append(f'      <Grid Name="displacement" GridType="Uniform">\n'
                         f'        <Time Value="{e["step"]}" />\n{e["grid"]}      </Grid>\n')
        atomic_write_text(self.index, (
            '<?xml version="1.0"?>\n<Xdmf Version="3.0">\n  <Domain>\n'
            '    <Grid Name="displacement" GridType="Collection" CollectionType="Temporal">\n'
            + "".join(grids) + "    </Grid>\n  </Domain>\n</Xdmf>\n"))


def _grid_parts(path: Path, tags: tuple[str, ...], folder: str, h5: str | None = None) -> str:
    """The XML of the children `tags` of the first uniform grid of a dolfinx XDMF file.

    Their HDF5 references ``FILE.h5:/dataset`` are made relative to the folder above
    `folder`, and FILE.h5 renamed to `h5` where given.
    """
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    grid = next(g for g in root.iter("Grid") if g.get("GridType") == "Uniform")
    parts = []
    for tag in tags:
        el = grid.find(tag)
        if el is None:
            raise RuntimeError(f"{path}: no {tag} in its grid")
        for item in el.iter("DataItem"):
            file, dataset = item.text.strip().split(":", 1)
            item.text = f"{folder}/{h5 or file}:{dataset}"
        parts.append("        " + ET.tostring(el, encoding="unicode").strip() + "\n")
    return "".join(parts)


class _quiet_dolfinx:
    """Raise dolfinx's C++ log level to errors within the block."""

    def __enter__(self):
        self.level = dolfinx.log.get_log_level()
        dolfinx.log.set_log_level(dolfinx.log.LogLevel.ERROR)

    def __exit__(self, *exc):
        dolfinx.log.set_log_level(self.level)


def versions() -> dict[str, str]:
    """Return the versions of ferrofem and its stack."""
    from petsc4py import PETSc

    import gmsh

    from . import __version__

    v = PETSc.Sys.getVersion()
    return {"ferrofem": __version__, "dolfinx": dolfinx.__version__,
            "petsc": ".".join(map(str, v)), "gmsh": gmsh.__version__,
            "numpy": np.__version__, "mpi_size": MPI.COMM_WORLD.size}
