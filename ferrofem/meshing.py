"""Meshes of the elastic matrix: a box with spherical holes, built by gmsh and cached.

The matrix occupies the box [0, Lx] × [0, Ly] × [0, Lz] minus one ball of radius R = 1 per
particle. The particles themselves are not meshed: their surfaces are boundary faces of the
matrix mesh on which the rigid-body constraints act (docs/theory.md, "Meshes" and "Rigid
particles").

Pipeline:

1. :func:`build_mesh` (rank 0 only, no MPI) builds the OpenCASCADE geometry (``addBox`` minus
   ``addSphere`` by ``cut``), identifies every surface (box faces by bounding box, each sphere
   by its centre of mass and area), names physical groups with the fixed tags below, meshes
   with a size field graded away from the particle surfaces and writes a ``.msh`` file
   atomically into the cache, plus a small JSON sidecar with statistics.
2. :func:`ferrofem.distribute.load_mesh` (collective) makes sure the file exists, reads it on
   rank 0 and lets dolfinx distribute it.

Tag convention (gmsh physical tag == dolfinx meshtags value; tags are per dimension):

* cells: :data:`MATRIX_TAG` (physical name ``matrix``);
* facets: :data:`FACE_TAGS` for the six box faces (names ``x0`` ... ``z1``) and
  :func:`particle_tag` ``(i)`` for the surface of particle ``i`` (name ``particle_<i>``).

Use the names rather than the numbers wherever possible.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

try:  # track gmsh's state from the start (see _track_gmsh)
    import gmsh as _gmsh  # noqa: F401
except ImportError:  # pragma: no cover - gmsh is a hard dependency; fail where it is used
    _gmsh = None

__all__ = [
    "FACE_TAGS",
    "MATRIX_TAG",
    "MeshError",
    "MeshInfo",
    "build_mesh",
    "cache_dir",
    "mesh_file",
    "mesh_summary",
    "PARTICLE_RADIUS",
    "particle_tag",
    "tet_quality",
]

logger = logging.getLogger(__name__)

#: Physical tag of the matrix volume (cell tags).
MATRIX_TAG = 1

#: Physical tags of the box faces (facet tags): ``x0`` is the face x = 0, ``x1`` is x = Lx, ...
FACE_TAGS = {"x0": 1, "x1": 2, "y0": 3, "y1": 4, "z0": 5, "z1": 6}

#: Particle radius in the length unit of ferrofem.
PARTICLE_RADIUS = 1.0

#: Version of the sidecar JSON layout; bump when its meaning changes.
_SIDECAR_VERSION = 1

#: Relative geometric tolerance (times the largest box edge) for identifying surfaces.
_REL_TOL = 1e-6

#: Samples per parametric direction for the Distance field on each sphere. The sphere is
#: sampled on a 40 × 40 (u, v) grid: spacing ≤ 2π/40 ≈ 0.16 R, so the sampled distance is
#: within ≈ 0.08 R of the true one, well below any sensible surface element size.
_DISTANCE_SAMPLES = 40

#: Neighbouring particles whose surfaces are closer than this (in R) get ``mesh.gap_size``
#: in the gap between them.
GAP_REGION = 1.0

#: The gap refinement is a ball of this radius (in R) about the midpoint between the two
#: centres, with a transition layer of ``_GAP_BALL_LAYER`` R to the surrounding size. At the
#: paper's gap of 0.5 R the ball reaches the two surfaces out to 0.66 R from the line of
#: centres, where the local surface distance is twice the gap (0.5 + 2(1 − √(1 − ρ²)) R).
GAP_BALL_RADIUS = 0.8
_GAP_BALL_LAYER = 0.5

#: gmsh element types (MSH numbering) of linear and quadratic tetrahedra.
TET_TYPES = {1: 4, 2: 11}


def particle_tag(i: int) -> int:
    """Return the physical (facet) tag of the surface of particle ``i``.

    Args:
        i: Zero-based particle index, as in ``scene.centers``.

    Returns:
        ``101 + i``.
    """
    return 101 + int(i)


class MeshError(RuntimeError):
    """Building or loading a mesh failed.

    The message names the step that failed, the scene's geometry hash and a suggestion.
    """


@dataclass(frozen=True)
class MeshInfo:
    """Statistics of a built (or cached) mesh.

    Attributes:
        path: The ``.msh`` file.
        cells: Number of tetrahedra.
        vertices: Number of distinct tetrahedron corner vertices (for quadratic geometry the
            file holds more nodes than this).
        quality_min: Smallest mean-ratio quality of a tetrahedron (1 = regular, 0 = flat),
            computed from the corner vertices.
        quality_mean: Mean of the mean-ratio quality.
        build_seconds: Wall time gmsh took to build the mesh when it was built (for a cached
            mesh the time of the original build, NaN if unknown).
        cached: True if the file existed and was reused.
    """

    path: Path
    cells: int
    vertices: int
    quality_min: float
    quality_mean: float
    build_seconds: float
    cached: bool


# ---------------------------------------------------------------------------------------------
# Cache location
# ---------------------------------------------------------------------------------------------


def cache_dir() -> Path:
    """Return (and create) the mesh cache directory.

    Order: ``$FERROFEM_MESH_DIR`` if set; else ``./meshes`` if that directory exists in the
    current working directory; else ``$XDG_CACHE_HOME/ferrofem/meshes`` (``XDG_CACHE_HOME``
    defaults to ``~/.cache``).

    Returns:
        The directory, which exists on return.
    """
    env = os.environ.get("FERROFEM_MESH_DIR")
    if env:
        path = Path(env).expanduser()
    elif Path("meshes").is_dir():
        path = Path("meshes").resolve()
    else:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        path = Path(base).expanduser() / "ferrofem" / "meshes"
    path.mkdir(parents=True, exist_ok=True)
    return path


def mesh_file(scene: Any) -> Path:
    """Return the cache file of the mesh of ``scene``.

    Args:
        scene: A :class:`ferrofem.scene.Scene`.

    Returns:
        ``cache_dir() / f"ferrogel-{scene.geometry_hash()}.msh"``.
    """
    return cache_dir() / f"ferrogel-{scene.geometry_hash()}.msh"


def _sidecar(path: Path) -> Path:
    """Return the JSON sidecar next to a ``.msh`` file."""
    return path.with_suffix(".json")


# ---------------------------------------------------------------------------------------------
# gmsh session handling
# ---------------------------------------------------------------------------------------------


_GMSH_STATE = {"initialized": False, "wrapped": False}


def _track_gmsh() -> None:
    """Wrap ``gmsh.initialize``/``gmsh.finalize`` once to know whether gmsh is initialized.

    gmsh 4.8 has no ``isInitialized``, and probing with any API call before the first
    ``initialize`` of the process can terminate the process (exit status 1, nothing printed
    when ``General.Terminal`` is 0) instead of raising. So ferrofem tracks the state itself:
    a caller who runs its own gmsh session around ferrofem's meshing must call
    ``gmsh.initialize`` after importing `ferrofem.meshing`.
    """
    import gmsh

    if _GMSH_STATE["wrapped"]:
        return
    init, fin = gmsh.initialize, gmsh.finalize

    def initialize(*args, **kwargs):
        init(*args, **kwargs)
        _GMSH_STATE["initialized"] = True

    def finalize(*args, **kwargs):
        fin(*args, **kwargs)
        _GMSH_STATE["initialized"] = False

    gmsh.initialize, gmsh.finalize = initialize, finalize
    _GMSH_STATE["wrapped"] = True


def _gmsh_is_initialized() -> bool:
    """Tell whether gmsh is initialized (as tracked by `_track_gmsh`)."""
    _track_gmsh()
    return _GMSH_STATE["initialized"]


@contextlib.contextmanager
def gmsh_session(model_name: str) -> Iterator[Any]:
    """Initialize gmsh if needed, add a fresh model, clean up afterwards.

    If gmsh was already initialized by the caller it is not finalized; instead the model is
    removed, the caller's current model restored and the options we changed are reset.

    Args:
        model_name: Name of the gmsh model to add.

    Yields:
        A function ``set_option(name, value)`` that sets a numeric gmsh option and records
        its previous value for restoration.
    """
    import gmsh

    owner = not _gmsh_is_initialized()
    if owner:
        gmsh.initialize(readConfigFiles=False)
        previous_model = None
    else:
        previous_model = gmsh.model.getCurrent()
    saved: dict[str, float] = {}

    def set_option(name: str, value: float) -> None:
        if name not in saved:
            saved[name] = gmsh.option.getNumber(name)
        gmsh.option.setNumber(name, value)

    verbose = bool(os.environ.get("FERROFEM_GMSH_VERBOSE"))
    set_option("General.Terminal", 1 if verbose else 0)
    with contextlib.suppress(Exception):  # the logger outlives finalize(): restart it afresh
        gmsh.logger.stop()
    gmsh.logger.start()
    gmsh.model.add(model_name)
    try:
        yield set_option
    finally:
        with contextlib.suppress(Exception):
            gmsh.logger.stop()
        if owner:
            gmsh.finalize()
        else:
            with contextlib.suppress(Exception):
                gmsh.model.remove()
            for name, value in saved.items():
                with contextlib.suppress(Exception):
                    gmsh.option.setNumber(name, value)
            if previous_model:
                with contextlib.suppress(Exception):
                    gmsh.model.setCurrent(previous_model)


def _gmsh_messages(limit: int = 5) -> str:
    """Return the last gmsh error/warning messages, for error reports."""
    import gmsh

    try:
        lines = [m for m in gmsh.logger.get() if m.startswith(("Error", "Warning"))]
    except Exception:
        return ""
    return " | ".join(lines[-limit:])


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------


def _scene_arrays(scene: Any) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(L, centers)`` as float arrays of shapes (3,) and (N, 3)."""
    size = np.asarray(scene.matrix.size, dtype=float).reshape(3)
    centers = np.asarray(scene.centers, dtype=float).reshape(-1, 3)
    return size, centers


def _build_geometry(size: np.ndarray, centers: np.ndarray) -> tuple[int, dict[str, list[int]],
                                                                   list[int]]:
    """Create box minus spheres in the current gmsh model and identify its entities.

    Args:
        size: Box edge lengths (Lx, Ly, Lz).
        centers: Particle centres, shape (N, 3).

    Returns:
        ``(volume, faces, spheres)``: the matrix volume tag, the surface tags of each box face
        keyed by the :data:`FACE_TAGS` names, and the surface tag of each particle in order.

    Raises:
        MeshError: If the cut does not give one volume, or a surface cannot be identified
            uniquely (particles cut by the box, overlapping or duplicated particles).
    """
    import gmsh

    occ = gmsh.model.occ
    box = occ.addBox(0.0, 0.0, 0.0, *size)
    if len(centers):
        balls = [(3, occ.addSphere(*c, PARTICLE_RADIUS)) for c in centers]
        out, _ = occ.cut([(3, box)], balls)
    else:
        out = [(3, box)]
    occ.synchronize()

    volumes = [tag for dim, tag in out if dim == 3]
    if len(volumes) != 1:
        raise ValueError(f"box minus spheres gave {len(volumes)} volumes instead of 1 "
                         "(particles overlapping or outside the box?)")
    volume = volumes[0]

    scale = float(size.max())
    tol = _REL_TOL * scale
    bbox_tol = tol + 1e-6  # OCC pads bounding boxes by its confusion tolerance (1e-7)
    sphere_area = 4.0 * math.pi * PARTICLE_RADIUS**2

    faces: dict[str, list[int]] = {name: [] for name in FACE_TAGS}
    candidates: list[list[int]] = [[] for _ in range(len(centers))]
    unidentified: list[int] = []
    for _, surf in gmsh.model.getBoundary([(3, volume)], oriented=False):
        surf = abs(surf)
        xmin, ymin, zmin, xmax, ymax, zmax = occ.getBoundingBox(2, surf)
        lo, hi = np.array([xmin, ymin, zmin]), np.array([xmax, ymax, zmax])
        com = np.array(occ.getCenterOfMass(2, surf))
        flat = np.flatnonzero(hi - lo < bbox_tol)
        if len(flat) == 1:
            axis = int(flat[0])
            for side, value in ((0, 0.0), (1, size[axis])):
                if abs(com[axis] - value) < tol:
                    faces[f"{'xyz'[axis]}{side}"].append(surf)
                    break
            else:
                unidentified.append(surf)
            continue
        area = occ.getMass(2, surf)
        if len(centers) and abs(area - sphere_area) < _REL_TOL * sphere_area:
            dist = np.linalg.norm(centers - com, axis=1)
            matches = np.flatnonzero(dist < tol)
            for i in matches:
                candidates[i].append(surf)
            if len(matches) == 1:
                continue
            if len(matches) > 1:
                raise ValueError(f"sphere surface {surf} at {com.tolist()} matches particles "
                                 f"{matches.tolist()} (duplicated centres)")
        unidentified.append(surf)

    missing = [i for i, c in enumerate(candidates) if len(c) != 1]
    if missing:
        raise ValueError(
            f"no unique complete sphere surface for particles {missing[:10]}"
            f"{' ...' if len(missing) > 10 else ''} (centres e.g. "
            f"{centers[missing[0]].tolist()}): particles cut by the box walls or overlapping")
    if unidentified:
        raise ValueError(f"surfaces {unidentified[:10]} are neither box faces nor complete "
                         "particle surfaces (particles cut by the box walls or overlapping)")
    empty = [name for name, tags in faces.items() if not tags]
    if empty:
        raise ValueError(f"box faces {empty} not found")
    return volume, faces, [c[0] for c in candidates]


def _add_physical_groups(volume: int, faces: dict[str, list[int]], spheres: list[int]) -> None:
    """Add the named physical groups of the tag convention to the current gmsh model."""
    import gmsh

    gmsh.model.addPhysicalGroup(3, [volume], MATRIX_TAG)
    gmsh.model.setPhysicalName(3, MATRIX_TAG, "matrix")
    for name, tags in faces.items():
        gmsh.model.addPhysicalGroup(2, tags, FACE_TAGS[name])
        gmsh.model.setPhysicalName(2, FACE_TAGS[name], name)
    for i, surf in enumerate(spheres):
        gmsh.model.addPhysicalGroup(2, [surf], particle_tag(i))
        gmsh.model.setPhysicalName(2, particle_tag(i), f"particle_{i}")


def _num_threads(algorithm: int, graded: bool) -> int:
    """Number of gmsh threads for meshing: 1 unless ``FERROFEM_GMSH_THREADS`` says otherwise.

    HXT (algorithm 10) is parallel, and two threads gave better minimum quality (NOTES). But
    gmsh 4.8 HXT with two threads aborted or segfaulted here: in about 3 % of graded builds
    (2 of 60; the Distance field is evidently not thread-safe) and occasionally also in
    uniform ones within a long-lived process (test suite), while 160 graded builds with one
    thread never failed. A crash kills the process (no exception to catch). One thread was
    also faster on this 2-core machine (paper box with a chain of 8 spheres, size 0.35:
    1.9 s vs 4.2 s uniform, 0.4 s vs 1.7 s graded to 1.0) at equal quality (min 0.41 vs
    0.39). So ferrofem defaults to one thread; ``FERROFEM_GMSH_THREADS=2`` overrides.
    ``algorithm`` and ``graded`` are kept for that decision should a gmsh version fix it.
    """
    env = os.environ.get("FERROFEM_GMSH_THREADS")
    if env:
        return max(1, int(env))
    del algorithm, graded
    return 1


def gap_pairs(centers: np.ndarray, region: float = GAP_REGION) -> np.ndarray:
    """Return the pairs (i, j), i < j, of particles whose surface gap is below `region` (R)."""
    c = np.asarray(centers, dtype=float).reshape(-1, 3)
    if len(c) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    dist = np.linalg.norm(c[:, None, :] - c[None, :, :], axis=2)
    i, j = np.triu_indices(len(c), k=1)
    near = dist[i, j] - 2 * PARTICLE_RADIUS < region
    return np.stack([i[near], j[near]], axis=1)


def _set_sizes(options: Any, set_option: Any, spheres: list[int], centers: np.ndarray) -> bool:
    """Set the element size: graded by a Distance + Threshold field, or constant; gaps refined.

    With no particles the Threshold field would be ``far_size`` everywhere (every point is
    infinitely far from a particle), so the block is meshed uniformly at ``far_size``. With
    ``gap_size`` set, a Ball field (`GAP_BALL_RADIUS`) at the midpoint of every pair of
    `gap_pairs` asks for ``gap_size`` there, and the Min of all fields is the background size.

    Returns:
        True if a size field is used.
    """
    import gmsh

    size = float(options.size)
    far = float(options.far_size)
    gap = options.gap_size
    pairs = gap_pairs(centers) if gap is not None and spheres else np.zeros((0, 2), np.int64)
    graded = far > size * (1.0 + 1e-12) and bool(spheres)
    for name in ("Mesh.MeshSizeFromPoints", "Mesh.MeshSizeFromCurvature",
                 "Mesh.MeshSizeExtendFromBoundary"):
        set_option(name, 0)
    if not graded and not len(pairs):
        uniform = size if spheres else far
        set_option("Mesh.MeshSizeMin", uniform)
        set_option("Mesh.MeshSizeMax", uniform)
        return False
    field = gmsh.model.mesh.field
    fields = []
    if graded:
        dist = field.add("Distance")
        field.setNumbers(dist, "SurfacesList", spheres)
        field.setNumber(dist, "NumPointsPerCurve", _DISTANCE_SAMPLES)
        thr = field.add("Threshold")
        field.setNumber(thr, "InField", dist)
        field.setNumber(thr, "SizeMin", size)
        field.setNumber(thr, "SizeMax", far)
        field.setNumber(thr, "DistMin", 0.0)
        field.setNumber(thr, "DistMax", float(options.grading_distance))
        fields.append(thr)
    else:
        const = field.add("MathEval")
        field.setString(const, "F", repr(size))
        fields.append(const)
    for i, j in pairs:
        mid = 0.5 * (centers[i] + centers[j])
        ball = field.add("Ball")
        for name, value in (("XCenter", mid[0]), ("YCenter", mid[1]), ("ZCenter", mid[2]),
                            ("Radius", GAP_BALL_RADIUS), ("Thickness", _GAP_BALL_LAYER),
                            ("VIn", float(gap)), ("VOut", far)):
            field.setNumber(ball, name, float(value))
        fields.append(ball)
    if len(fields) > 1:
        low = field.add("Min")
        field.setNumbers(low, "FieldsList", fields)
        fields = [low]
    field.setAsBackgroundMesh(fields[0])
    set_option("Mesh.MeshSizeMin", min(size, float(gap)) if gap is not None else size)
    set_option("Mesh.MeshSizeMax", max(far, size))
    return True


# ---------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------


def tet_quality(points: np.ndarray) -> np.ndarray:
    """Mean-ratio quality of tetrahedra.

    q = 12 (3|V|)^(2/3) / Σ l² over the six edges: 1 for a regular tetrahedron, → 0 for flat
    ones.

    Args:
        points: Corner coordinates, shape (n, 4, 3).

    Returns:
        Quality per tetrahedron, shape (n,).
    """
    p = np.asarray(points, dtype=float)
    e = p[:, 1:, :] - p[:, :1, :]  # edges from corner 0
    volume = np.abs(np.einsum("ij,ij->i", e[:, 0], np.cross(e[:, 1], e[:, 2]))) / 6.0
    pairs = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    sq = sum(np.einsum("ij,ij->i", p[:, a] - p[:, b], p[:, a] - p[:, b]) for a, b in pairs)
    return 12.0 * np.cbrt((3.0 * volume) ** 2) / sq


def _model_statistics() -> dict[str, Any]:
    """Cells, corner vertices and quality of the tetrahedra of the current gmsh model."""
    import gmsh

    types = [t for t in gmsh.model.mesh.getElementTypes(3)]
    if len(types) != 1 or types[0] not in TET_TYPES.values():
        raise ValueError(f"expected one tetrahedron element type, got gmsh types {types}")
    etype = types[0]
    num_nodes = gmsh.model.mesh.getElementProperties(etype)[3]
    _, conn = gmsh.model.mesh.getElementsByType(etype)
    corners = np.asarray(conn, dtype=np.int64).reshape(-1, num_nodes)[:, :4]
    tags, coords, _ = gmsh.model.mesh.getNodes()
    tags = np.asarray(tags, dtype=np.int64)
    coords = np.asarray(coords, dtype=float).reshape(-1, 3)
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags] = np.arange(len(tags))
    q = tet_quality(coords[index[corners]])
    return {
        "cells": int(len(corners)),
        "vertices": int(len(np.unique(corners))),
        "nodes": int(len(tags)),
        "quality_min": float(q.min()) if len(q) else float("nan"),
        "quality_mean": float(q.mean()) if len(q) else float("nan"),
    }


def _check_particle_nodes(centers: np.ndarray, spheres: list[int], tol: float) -> float:
    """Check that all nodes on each particle surface lie on the sphere; return max deviation.

    For quadratic geometry this covers the curved mid-edge nodes placed by ``setOrder(2)``.
    """
    import gmsh

    worst = 0.0
    for c, surf in zip(centers, spheres, strict=True):
        _, xyz, _ = gmsh.model.mesh.getNodes(2, surf, includeBoundary=True)
        r = np.linalg.norm(np.asarray(xyz).reshape(-1, 3) - c, axis=1)
        dev = float(np.abs(r - PARTICLE_RADIUS).max()) if len(r) else 0.0
        worst = max(worst, dev)
        if dev > tol:
            raise ValueError(f"mesh nodes of particle surface {surf} deviate {dev:.2e} from the "
                             f"sphere |x - {c.tolist()}| = {PARTICLE_RADIUS}")
    return worst


def _check_jacobians() -> float:
    """Return the smallest Jacobian determinant ratio over the tetrahedra (> 0 means valid).

    Evaluated at the corners, the edge midpoints and the centroid of each cell, relative to
    the mean determinant; for straight tets this is just the sign check.
    """
    import gmsh

    etype = gmsh.model.mesh.getElementTypes(3)[0]
    ref = [0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1,
           0.5, 0, 0, 0, 0.5, 0, 0, 0, 0.5, 0.5, 0.5, 0, 0.5, 0, 0.5, 0, 0.5, 0.5,
           0.25, 0.25, 0.25]
    _, dets, _ = gmsh.model.mesh.getJacobians(etype, ref)
    dets = np.asarray(dets).reshape(-1, len(ref) // 3)
    scale = np.abs(dets).mean(axis=1)
    return float((dets.min(axis=1) / scale).min())


# ---------------------------------------------------------------------------------------------
# Build and cache
# ---------------------------------------------------------------------------------------------

_SUGGESTIONS = {
    "geometry": "check that particles lie inside the box (centre ≥ R from every wall) and do "
                "not overlap (centre distance > 2R)",
    "physical groups": "report this as a bug",
    "size field": "check mesh.size, mesh.far_size and mesh.grading_distance",
    "mesh generation": "try another mesh.algorithm (1 Delaunay, 10 HXT) or a smaller mesh.size "
                       "(narrow gaps between particles need elements smaller than the gap)",
    "high order": "try geometry_order 1 or a smaller mesh.size",
    "statistics": "report this as a bug",
    "write": "check that the mesh directory (FERROFEM_MESH_DIR) is writable and has space",
    "read": "rebuild it with `ferrofem mesh SCENE --force` (or delete the file)",
}


def mesh_error(step: str, scene_hash: str, exc: BaseException | str) -> MeshError:
    """Build a :class:`MeshError` naming the step, the scene and a suggestion.

    The last gmsh errors and warnings are added to the message.

    Args:
        step: the meshing step that failed (a key of the suggestions, e.g. "geometry").
        scene_hash: the scene's geometry hash.
        exc: the failure (its message is included).
    """
    details = _gmsh_messages()
    return MeshError(f"meshing step '{step}' failed for scene {scene_hash}: {exc}"
                     + (f" [gmsh: {details}]" if details else "")
                     + f". Suggestion: {_SUGGESTIONS.get(step, 'see the log')}.")


def _read_sidecar(path: Path, scene_hash: str) -> dict[str, Any] | None:
    """Return the sidecar statistics if they exist and belong to ``path`` as it is now."""
    try:
        data = json.loads(_sidecar(path).read_text())
    except (OSError, ValueError):
        return None
    try:
        valid = (data.get("version") == _SIDECAR_VERSION
                 and data.get("geometry_hash") == scene_hash
                 and data.get("msh_bytes") == path.stat().st_size)
    except OSError:
        return None
    return data if valid else None


def _write_atomic(path: Path, write: Any) -> None:
    """Write via ``write(tmp_path)`` to a temporary file beside ``path``, then rename.

    The temporary name keeps the suffix of ``path`` (gmsh picks the format by extension).
    """
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _info_from_stats(path: Path, stats: dict[str, Any], cached: bool) -> MeshInfo:
    return MeshInfo(path=path, cells=int(stats["cells"]), vertices=int(stats["vertices"]),
                    quality_min=float(stats["quality_min"]),
                    quality_mean=float(stats["quality_mean"]),
                    build_seconds=float(stats.get("build_seconds", float("nan"))),
                    cached=cached)


def _stats_from_file(path: Path, scene_hash: str) -> dict[str, Any]:
    """Read a ``.msh`` file with gmsh and compute its statistics."""
    import gmsh

    with gmsh_session(f"read-{scene_hash}"):
        try:
            gmsh.open(str(path))
            return _model_statistics()
        except Exception as exc:
            raise mesh_error("read", scene_hash, f"{path}: {exc}") from exc


def _cached(path: Path, scene_hash: str, in_cache: bool) -> MeshInfo | None:
    """The statistics of an existing .msh file, or None where the cache's must be rebuilt.

    The sidecar's content hash must match the file: a cache file changed after it was built
    is rebuilt with a warning (None); a run's own mesh (an explicit path, which checkpoints
    were written on) is refused instead. Sidecars older than the hash get it; a file without
    a sidecar is read for its statistics.
    """
    stats = _read_sidecar(path, scene_hash)
    if stats is not None:
        digest = _content_hash(path)
        if stats.get("msh_sha256") is None:  # a sidecar older than the content hash
            _write_sidecar(path, scene_hash, stats, path.stat().st_size, digest)
        elif stats["msh_sha256"] != digest:
            what = (f"mesh file {path} was changed after it was built (its content differs "
                    f"from the one its sidecar {_sidecar(path).name} records, at the same "
                    "size)")
            if not in_cache:  # rebuilt it would be another mesh than the run's
                raise MeshError(f"{what}: restore it, or rebuild it with `ferrofem mesh SCENE "
                                f"--force` (scene {scene_hash}) and start the run again")
            logger.warning("%s: rebuilding it", what)
            return None
    if stats is None:
        logger.info("mesh %s has no valid sidecar; reading statistics from the file", path)
        msh_bytes = path.stat().st_size
        stats = _stats_from_file(path, scene_hash)
        stats.setdefault("build_seconds", float("nan"))
        _write_sidecar(path, scene_hash, stats, msh_bytes)
    logger.info("using cached mesh %s", path)
    return _info_from_stats(path, stats, cached=True)


def build_mesh(scene: Any, path: str | os.PathLike | None = None, *,
               force: bool = False) -> MeshInfo:
    """Build the matrix mesh of ``scene`` with gmsh, or reuse the cached file.

    Rank-0-only: this function does no MPI; call it on one process
    (`ferrofem.distribute.load_mesh` does).
    Two processes building the same file at once are safe: each writes a temporary file and
    renames it atomically, the last one wins.

    Args:
        scene: A :class:`ferrofem.scene.Scene` (uses ``matrix.size``, ``centers``, ``mesh`` and
            ``geometry_hash()``).
        path: Output ``.msh`` file; default :func:`mesh_file` ``(scene)``.
        force: Rebuild even if the file exists.

    Returns:
        The mesh statistics; ``cached`` tells whether an existing file was reused.

    Raises:
        MeshError: If any step fails (the message names the step and suggests a fix).
    """
    import gmsh

    scene_hash = scene.geometry_hash()
    in_cache = path is None
    path = Path(path) if path is not None else mesh_file(scene)
    if path.suffix != ".msh":
        raise MeshError(f"mesh file {path} must end in .msh (scene {scene_hash})")
    if path.exists() and not force:
        info = _cached(path, scene_hash, in_cache)
        if info is not None:
            return info

    path.parent.mkdir(parents=True, exist_ok=True)
    size, centers = _scene_arrays(scene)
    options = scene.mesh
    order = int(options.geometry_order)
    if order not in TET_TYPES:
        raise MeshError(f"geometry_order must be 1 or 2, got {order} (scene {scene_hash})")
    step = "geometry"
    t0 = time.perf_counter()
    with gmsh_session(f"ferrogel-{scene_hash}") as set_option:
        try:
            volume, faces, spheres = _build_geometry(size, centers)
            step = "physical groups"
            _add_physical_groups(volume, faces, spheres)
            step = "size field"
            graded = _set_sizes(options, set_option, spheres, centers)
            algorithm = int(options.algorithm)
            set_option("Mesh.Algorithm3D", algorithm)
            set_option("General.NumThreads", _num_threads(algorithm, graded))
            set_option("Mesh.Binary", 1)  # smaller and faster to read than ASCII
            step = "mesh generation"
            gmsh.model.mesh.generate(3)
            if not gmsh.model.mesh.getElementTypes(3):
                raise ValueError("gmsh produced no tetrahedra")
            if order == 2:
                step = "high order"
                gmsh.model.mesh.setOrder(2)
            step = "high order" if order == 2 else "statistics"
            tol = _REL_TOL * float(size.max())
            deviation = _check_particle_nodes(centers, spheres, tol)
            jac = _check_jacobians()
            if jac <= 0.0:
                raise ValueError(f"inverted (curved) tetrahedra: min detJ ratio {jac:.3g}")
            step = "statistics"
            stats = _model_statistics()
            stats["build_seconds"] = time.perf_counter() - t0
            step = "write"
            written: list[int] = []

            def write_msh(tmp: Path) -> None:
                gmsh.write(str(tmp))
                written.append((tmp.stat().st_size, _content_hash(tmp)))

            _write_atomic(path, write_msh)
            # two processes building the same file at once: the sidecar is written by the
            # one whose mesh is in place (the window left is between this check and the
            # write below, microseconds against the minutes of a build)
            if _content_hash(path) == written[0][1]:
                _write_sidecar(path, scene_hash, stats, *written[0])
        except MeshError:
            raise
        except Exception as exc:
            raise mesh_error(step, scene_hash, exc) from exc
    logger.info("built mesh %s: %d cells, %d vertices, quality min %.3f mean %.3f, %.1f s "
                "(order %d, surface node deviation %.1e, min detJ ratio %.2f)",
                path.name, stats["cells"], stats["vertices"], stats["quality_min"],
                stats["quality_mean"], stats["build_seconds"], order, deviation, jac)
    return _info_from_stats(path, stats, cached=False)


def _content_hash(path: Path) -> str:
    """SHA-256 of a file (hex): about 30 ms for the paper sample's 11 MB mesh."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_sidecar(path: Path, scene_hash: str, stats: dict[str, Any], msh_bytes: int,
                   msh_sha256: str | None = None) -> None:
    """Write the statistics sidecar of ``path`` atomically (best effort: failures are logged).

    ``msh_bytes`` and ``msh_sha256`` are the size and content hash of the ``.msh`` file the
    statistics belong to (the hash is computed if not given). A reader trusts the sidecar
    only if the file still has that size, and refuses a file of that size whose content
    differs (a cached mesh changed after it was built).
    """
    import gmsh

    data = dict(stats, version=_SIDECAR_VERSION, geometry_hash=scene_hash,
                msh_bytes=int(msh_bytes), gmsh=gmsh.__version__,
                msh_sha256=msh_sha256 or _content_hash(path))
    try:
        _write_atomic(_sidecar(path), lambda tmp: tmp.write_text(json.dumps(data, indent=1)))
    except OSError as exc:
        logger.warning("could not write mesh sidecar %s: %s", _sidecar(path), exc)


def mesh_summary(info: MeshInfo) -> str:
    """Return a one- or two-line human summary of a mesh.

    Args:
        info: Statistics from :func:`build_mesh` or `ferrofem.distribute.load_mesh`.

    Returns:
        Two lines, e.g. ``mesh: 9876 cells, 2406 vertices, quality min 0.421 mean 0.805`` and
        ``file /.../ferrogel-0c83ace15bd0110c.msh (built in 0.6 s)``.
    """
    if info.cached:
        how = "cached" + ("" if math.isnan(info.build_seconds)
                          else f", originally built in {info.build_seconds:.1f} s")
    else:
        how = f"built in {info.build_seconds:.1f} s"
    return (f"mesh: {info.cells} cells, {info.vertices} vertices, quality min "
            f"{info.quality_min:.3f} mean {info.quality_mean:.3f}\n  file {info.path} ({how})")



if _gmsh is not None:
    _track_gmsh()
