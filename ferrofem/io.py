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
    cols = [np.arange(n)[:, None], centers, U, rot, moments, forces, torques]
    return np.hstack([np.asarray(c, dtype=float).reshape(n, -1) for c in cols])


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


class MatrixWriter:
    """XDMF time series of the deformed matrix (displacement; warp by vector in ParaView).

    On curved (order-2) cells dolfinx writes the displacement at the geometry nodes by
    evaluating it there, which pulls each node back into its cell by Newton's method; in a
    badly distorted curved cell that fails with a RuntimeError on the rank owning it, while
    the other ranks would go on into the collective HDF5 write and wait forever. So before
    each frame on curved cells every rank evaluates its own cells' nodes, the ranks agree,
    and a frame that cannot be written ends the series with a warning: the run, its
    steps.csv and its states go on.
    """

    def __init__(self, path: Path, u: dolfinx.fem.Function):
        mesh = u.function_space.mesh
        gdeg = mesh.geometry.cmap.degree
        self.u = u
        self.comm = mesh.comm
        self.stopped = False  # set when a frame could not be written
        if u.function_space.ufl_element().degree() != gdeg:
            # XDMF stores functions at the mesh geometry nodes: interpolate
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
        self.file = dolfinx.io.XDMFFile(mesh.comm, str(path), "w")
        self.file.write_mesh(mesh)

    def _nodes_evaluate(self) -> str | None:
        """Evaluate u at every geometry node (curved cells); the first rank's error, or None."""
        why = ""
        if self._nodes is not None:
            try:
                self.u.eval(*self._nodes)
            except RuntimeError as err:
                why = str(err) or type(err).__name__
        whys = [w for w in self.comm.allgather(why) if w]
        return whys[0] if whys else None

    def write(self, t: float) -> None:
        """Append the current displacement at time t (collective; skipped once stopped)."""
        if self.stopped:
            return
        why = self._nodes_evaluate()
        if why is not None:
            self.stopped = True
            if self.comm.rank == 0:
                log.warning("matrix series stopped at t = %g: the displacement cannot be "
                            "evaluated at the nodes of a distorted curved cell (%s); the "
                            "steps and states are written on (geometry_order = 1 avoids it)",
                            t, why)
            return
        if self.out is not None:
            self.out.interpolate(self.u)
            self.file.write_function(self.out, t)
        else:
            self.file.write_function(self.u, t)

    def close(self) -> None:
        """Close the file (collective)."""
        self.file.close()


def versions() -> dict[str, str]:
    """Return the versions of ferrofem and its stack."""
    from petsc4py import PETSc

    import gmsh

    from . import __version__

    v = PETSc.Sys.getVersion()
    return {"ferrofem": __version__, "dolfinx": dolfinx.__version__,
            "petsc": ".".join(map(str, v)), "gmsh": gmsh.__version__,
            "numpy": np.__version__, "mpi_size": MPI.COMM_WORLD.size}
