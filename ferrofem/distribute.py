"""A cached mesh read into dolfinx and distributed over the ranks.

`load_mesh` builds the scene's mesh if it is missing (`ferrofem.meshing.build_mesh`, rank 0),
reads it on rank 0 and lets dolfinx distribute it, partitioned by recursive coordinate
bisection (`bisect_cells`): the same mesh is split the same way on every launch, which
checkpoints written on N ranks rely on. Errors on rank 0 reach every rank as `MeshError`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from typing import Any

from mpi4py import MPI

import numpy as np

from .meshing import (
    FACE_TAGS,
    TET_TYPES,
    MeshError,
    MeshInfo,
    build_mesh,
    gmsh_session,
    mesh_error,
    particle_tag,
)

logger = logging.getLogger(__name__)


def bisect_cells(mid: np.ndarray, nparts: int) -> np.ndarray:
    """Recursive coordinate bisection: the part (0 … nparts−1) of each cell from its midpoint.

    The cells are split across the longest extent of their midpoints' bounding box, in
    proportion to the parts on either side (⌊n/2⌋ : ⌈n/2⌉), and each side again, so that the
    parts differ by at most one cell per level. Deterministic (a stable sort): the same mesh
    is partitioned the same way on every launch, which checkpoints written on N ranks rely on.
    For the box stretched along x, two ranks meet on a cross-section of the sample.

    Args:
        mid: (n_cells, dim) cell midpoints.
        nparts: the number of parts (ranks).

    Returns:
        (n_cells,) the part of each cell.
    """
    part = np.zeros(len(mid), dtype=np.int32)

    def split(idx: np.ndarray, first: int, n: int) -> None:
        if n == 1 or len(idx) == 0:
            part[idx] = first
            return
        pts = mid[idx]
        axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
        order = idx[np.argsort(pts[:, axis], kind="stable")]
        n_left = n // 2
        cut = (len(idx) * n_left) // n
        split(order[:cut], first, n_left)
        split(order[cut:], first + n_left, n - n_left)

    split(np.arange(len(mid)), 0, nparts)
    return part


def _graph_partitioner(mid: np.ndarray):
    """A dolfinx graph partitioner that places cells by `bisect_cells` of their midpoints.

    For a mesh whose cells all start on one rank (gmshio.model_to_mesh: the gmsh model lives on
    rank 0), called with the dual graph of the cells (facet neighbours) in the order of `mid`.
    With ghosting, each cell also goes to the ranks of its facet neighbours (shared-facet
    ghosts), as dolfinx's own partitioners do.
    """
    from dolfinx.cpp.graph import AdjacencyList_int32

    def partition(comm, nparts: int, graph, ghosting: bool):
        n = graph.num_nodes
        if n == 0:
            return AdjacencyList_int32(np.zeros(0, dtype=np.int32))
        if n != len(mid):
            raise MeshError(f"partitioner: {n} cells in the dual graph, {len(mid)} midpoints")
        owner = bisect_cells(mid, nparts)
        if not ghosting or nparts == 1:
            return AdjacencyList_int32(owner)
        offsets = np.asarray(graph.offsets, dtype=np.int64)
        nbr = np.asarray(graph.array, dtype=np.int64)
        cell = np.repeat(np.arange(n), np.diff(offsets))
        other = owner[nbr]
        keep = other != owner[cell]
        pairs = np.unique(np.stack([cell[keep], other[keep]], axis=1), axis=0)
        count = np.bincount(pairs[:, 0], minlength=n) if len(pairs) else np.zeros(n, int)
        out_off = np.zeros(n + 1, dtype=np.int32)
        out_off[1:] = np.cumsum(count + 1)
        data = np.empty(out_off[-1], dtype=np.int32)
        data[out_off[:-1]] = owner  # the owner first, then the ghost ranks
        if len(pairs):
            start = np.zeros(n, dtype=np.int64)
            start[1:] = np.cumsum(count)[:-1]
            rank_in_cell = np.arange(len(pairs)) - start[pairs[:, 0]]
            data[out_off[pairs[:, 0]] + 1 + rank_in_cell] = pairs[:, 1]
        return AdjacencyList_int32(data, out_off)

    return partition


@contextlib.contextmanager
def _bisection_partitioning(gmshio) -> Iterator[None]:
    """Make gmshio.model_to_mesh partition by coordinate bisection instead of SCOTCH.

    dolfinx 0.5.2's model_to_mesh takes no partitioner, and its default (PT-SCOTCH here) gives
    a different partition from one launch of the same mesh on the same ranks to the next
    (measured: 3 launches, 3 partitions), so per-rank checkpoints could not be resumed.
    The mesh creation it calls is wrapped for the duration to pass `_graph_partitioner`.
    """
    from dolfinx.mesh import create_cell_partitioner

    create = gmshio.create_mesh

    def create_mesh(comm, cells, x, domain, **kwargs):
        cells = np.asarray(cells)
        mid = (x[cells[:, :4]].mean(axis=1) if len(cells) else np.zeros((0, x.shape[1])))
        return create(comm, cells, x, domain,
                      partitioner=create_cell_partitioner(_graph_partitioner(mid)), **kwargs)

    gmshio.create_mesh = create_mesh
    try:
        yield
    finally:
        gmshio.create_mesh = create


def load_mesh(scene: Any, comm: MPI.Comm, path: str | os.PathLike | None = None
              ) -> tuple[Any, Any, Any, MeshInfo]:
    """Build (if needed) the mesh of ``scene`` on rank 0 and distribute it with dolfinx.

    Collective on ``comm``. Errors on rank 0 are broadcast, so every rank raises
    :class:`MeshError` instead of hanging.

    Args:
        scene: A :class:`ferrofem.scene.Scene`.
        comm: Communicator of the mesh.
        path: The ``.msh`` file to read (built there if missing); default the cache's
            :func:`mesh_file` ``(scene)``. A resumed run passes its own copy (protocol).

    Returns:
        ``(mesh, cell_tags, facet_tags, info)``: the dolfinx mesh, its cell tags (all
        :data:`MATRIX_TAG`), facet tags (:data:`FACE_TAGS` and :func:`particle_tag`) and the
        :class:`MeshInfo` of rank 0 (the same object content on all ranks).

    Raises:
        MeshError: On all ranks, if building or reading fails or a tag is missing.
    """
    import gmsh
    from dolfinx.io import gmshio

    root = 0
    scene_hash = scene.geometry_hash()
    with contextlib.ExitStack() as stack:
        error: str | None = None
        info: MeshInfo | None = None
        if comm.rank == root:
            try:
                info = build_mesh(scene, path)
                stack.enter_context(gmsh_session(f"load-{scene_hash}"))
                try:
                    gmsh.open(str(info.path))
                    types = gmsh.model.mesh.getElementTypes(3)
                    if len(types) != 1 or types[0] not in TET_TYPES.values():
                        raise ValueError(f"unexpected 3D element types {list(types)}")
                except Exception as exc:
                    raise mesh_error("read", scene_hash, f"{info.path}: {exc}") from exc
            except MeshError as exc:
                error = str(exc)
            except Exception as exc:  # anything unexpected must not leave other ranks waiting
                error = f"loading the mesh of scene {scene_hash} failed: {exc!r}"
        error, info = comm.bcast((error, info), root=root)
        if error is not None:
            raise MeshError(error)
        t0 = time.perf_counter()
        with _bisection_partitioning(gmshio):
            mesh, cell_tags, facet_tags = gmshio.model_to_mesh(gmsh.model, comm, root, gdim=3)
    mesh.name = "matrix"
    logger.debug("distributed mesh in %.2f s", time.perf_counter() - t0)

    n = len(np.asarray(scene.centers).reshape(-1, 3))
    wanted = np.array(sorted(FACE_TAGS.values()) + [particle_tag(i) for i in range(n)])
    local = np.isin(wanted, facet_tags.values).astype(np.int32)
    present = np.zeros_like(local)
    comm.Allreduce(local, present, op=MPI.MAX)
    missing = wanted[present == 0]
    if len(missing):
        raise MeshError(f"facet tags {missing.tolist()} missing from the distributed mesh of "
                        f"scene {scene_hash} ({info.path}). Suggestion: delete the file and "
                        "rebuild (build_mesh(..., force=True)).")
    return mesh, cell_tags, facet_tags, info
