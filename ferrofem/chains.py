"""The paper's random chains (Sec. II): the particle layout of a ``[chains]`` table."""

from __future__ import annotations

import functools
import logging
import math

import numpy as np

from .sections import RADIUS, Chains, Particle, SceneError, fmt

logger = logging.getLogger(__name__)

#: Random chains: number of restarts of the sequential placement of the chain axes, and the
#: number of candidate positions tried for one axis before the placement is restarted.
MAX_LAYOUT_ATTEMPTS = 1000
MAX_AXIS_CANDIDATES = 4096
_CANDIDATE_BATCH = 256


@functools.lru_cache(maxsize=64)
def generate_chains(chains: Chains, size: tuple[float, float, float]) -> tuple[Particle, ...]:
    """Places the paper's random chains (Sec. II).

    The chain axes (y, z) are drawn one after the other, uniformly in the rectangle that keeps
    ``wall_margin`` to the walls, in batches of candidates; the first candidate at least
    ``min_axis_distance`` from every placed axis is kept. When an axis finds no such spot in
    ``MAX_AXIS_CANDIDATES`` candidates the layout is jammed and is started again, up to
    ``MAX_LAYOUT_ATTEMPTS`` times (plain sequential rejection jams in about 97 % of the paper's
    layouts). Then one shift U(0, max_shift) per chain is drawn. All draws come from
    ``numpy.random.default_rng(seed)`` in this order, so every machine and MPI rank gets the same
    centres.

    Args:
        chains: The chain parameters.
        size: The box edge lengths.

    Returns:
        The particles, chain by chain, each chain by increasing x.

    Raises:
        SceneError: If the chains do not fit in the box.
    """
    lx, ly, lz = size
    spacing = 2.0 * RADIUS + chains.gap
    margin = RADIUS + chains.wall_margin
    extent = 2.0 * margin + chains.max_shift + (chains.length - 1) * spacing
    if extent > lx + 1e-9:
        raise SceneError(
            f"chains: a chain of {chains.length} particles (gap {chains.gap:g}, wall_margin "
            f"{chains.wall_margin:g}, max_shift {chains.max_shift:g}) needs an x extent of "
            f"{extent:g}, but matrix.size[0] = {lx:g}"
        )
    lo = np.array([margin, margin])
    hi = np.array([ly - margin, lz - margin])
    if np.any(hi < lo):
        raise SceneError(
            f"chains.wall_margin = {chains.wall_margin:g}: no chain axis fits in the yz "
            f"cross-section of matrix.size = {fmt(size)}"
        )
    d = chains.min_axis_distance
    # Disks of diameter d around the axes are disjoint and lie in the axis rectangle grown by
    # d/2: a count whose disks exceed that area cannot be placed, so fail without sampling.
    feasible = chains.count * math.pi * d**2 / 4 <= np.prod(hi - lo + d)
    rng = np.random.default_rng(chains.seed)
    axes = None
    for attempt in range(1, MAX_LAYOUT_ATTEMPTS + 1 if feasible else 0):
        axes = _place_axes(rng, chains.count, lo, hi, d**2)
        if axes is not None:
            logger.debug("placed %d chain axes in layout attempt %d", chains.count, attempt)
            break
    if axes is None:
        raise SceneError(
            f"chains: could not place {chains.count} chains of min_axis_distance "
            f"{chains.min_axis_distance:g} in the yz cross-section {ly:g} x {lz:g} of "
            f"matrix.size with wall_margin {chains.wall_margin:g} in {MAX_LAYOUT_ATTEMPTS} "
            "attempts (try fewer chains or a larger box)"
        )
    shifts = rng.uniform(0.0, chains.max_shift, size=chains.count)
    return tuple(
        Particle(center=(margin + shift + k * spacing, float(y), float(z)))
        for (y, z), shift in zip(axes, shifts, strict=True)
        for k in range(chains.length)
    )


def _place_axes(
    rng: np.random.Generator, count: int, lo: np.ndarray, hi: np.ndarray, d2: float
) -> np.ndarray | None:
    """Random sequential placement of chain axes; None when one axis finds no free spot."""
    axes = np.empty((0, 2))
    while len(axes) < count:
        for _ in range(MAX_AXIS_CANDIDATES // _CANDIDATE_BATCH):
            cand = rng.uniform(lo, hi, size=(_CANDIDATE_BATCH, 2))
            dist2 = ((cand[:, None, :] - axes[None, :, :]) ** 2).sum(axis=2)
            free = np.flatnonzero(np.all(dist2 >= d2, axis=1))
            if free.size:
                axes = np.vstack([axes, cand[free[0]]])
                break
        else:
            return None
    return axes
