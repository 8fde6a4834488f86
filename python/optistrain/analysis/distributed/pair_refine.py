"""IC-GN refinement of a pair's points on a Dask cluster (``match(ref, cur, refine="icgn", client=...)``),
with the result of ``core.refine_points`` on the whole images bit for bit.

The client prepares the current image's B-spline coefficients once (a linear-time prefilter of the
whole image: a crop's own prefilter would give other coefficients near its edges) and cuts the
point grid into rectangles; each task gets the crops of the reference image and of the coefficients
that cover its subsets with a margin, and refines its points with ``core.refine_points`` on them
(:func:`.pair_tasks.icgn_tile`). Positions stay those of the whole image, so every sample inside a
crop is the whole image's value, bit for bit. A point whose subset or iterations reach beyond its
crop ends ``outside`` in its task; those few points (at the image border, or iterations that wander
off) are refined again on the client with the whole coefficients, which gives the local result in
every case.
"""

from __future__ import annotations

import math

import numpy as np

from ...native import core, struct_fields
from .pair import MAX_TASK_BYTES, RETRIES, bounded_results
from .pair_tasks import icgn_tile
from .tiles import default_tiles, grid_tiles

__all__ = ["refine_in_tiles"]

# Pixels a crop extends beyond a tile's subsets (at their seed displacement): Barron's gradient
# stencil and the B-spline kernel (2 px), the accepted IC-GN shift (max_shift, 1 px by default)
# and room for a subset's deformation (a quarter of its side: displacement gradients up to 0.5
# move its corners by that much). Points that need more are refined again on the client.
def _margin(settings: core.RefineSettings) -> int:
    shift = settings.max_shift if math.isfinite(settings.max_shift) else 0.0
    return int(math.ceil(4 + shift + 0.25 * settings.block))


def refine_in_tiles(client, ref: np.ndarray, spline: core.BSplineImage, centres: np.ndarray, seeds: np.ndarray,
                    active: np.ndarray, settings: core.RefineSettings, *, grid_shape: tuple[int, int],
                    tiles: int | None = None):
    """``core.refine_points(ref, spline, centres, seeds, active, settings)`` on `client`'s cluster.

    Parameters
    ----------
    ref : (H, W) float32
        Reference image (on the client).
    spline : core.BSplineImage
        The whole current image's B-spline coefficients (origin (0, 0)).
    centres : (n, 2) float64
        Subset centres (x, y), px: a row-major grid of `grid_shape`.
    seeds : (n, 12) float64
        Seed shape parameters (see ``core.refine_points``).
    active : (n,) uint8
        Points to refine.
    settings : core.RefineSettings
    grid_shape : (rows, cols)
    tiles : int, optional
        Number of tiles (default: 4 per worker thread); raised where needed to keep each task's
        crops under ``MAX_TASK_BYTES``.

    Returns
    -------
    params (n, 12), iterations (n,), zncc (n,), outcome (n,)
        As ``core.refine_points`` on the whole images.
    """
    if spline.origin != (0, 0) or (spline.height, spline.width) != ref.shape:
        raise ValueError("refine_in_tiles needs the whole current image's B-spline coefficients")
    rows, cols = grid_shape
    n = rows * cols
    params, iterations = np.empty((n, 12)), np.empty(n, dtype=np.int32)
    zncc, outcome = np.empty(n), np.empty(n, dtype=np.uint8)
    coefficients = spline.coefficients
    half, margin = 0.5 * (settings.block - 1), _margin(settings)
    height, width = ref.shape
    fields = struct_fields(settings)
    smallest = math.ceil(2 * ref.nbytes / MAX_TASK_BYTES)
    rectangles = grid_tiles(rows, cols, max(tiles or default_tiles(client, n), smallest))

    def submit(k: int):
        r, c = rectangles[k]
        index = (np.arange(r.start, r.stop)[:, None] * cols + np.arange(c.start, c.stop)[None, :]).ravel()
        at = centres[index]
        moved = at + seeds[index, :2]
        low = np.floor(np.minimum(at, moved).min(axis=0) - half - margin).astype(int)
        high = np.ceil(np.maximum(at, moved).max(axis=0) + half + margin).astype(int) + 1
        x0, y0 = max(0, int(low[0])), max(0, int(low[1]))
        x1, y1 = min(width, int(high[0])), min(height, int(high[1]))
        crops = (np.ascontiguousarray(ref[y0:y1, x0:x1]), np.ascontiguousarray(coefficients[y0:y1, x0:x1]))
        future = client.submit(icgn_tile, crops, (x0, y0), spline.scale, np.ascontiguousarray(at),
                               np.ascontiguousarray(seeds[index]), np.ascontiguousarray(active[index]), fields,
                               pure=False, retries=RETRIES)
        return future, index

    for index, result in bounded_results(client, len(rectangles), submit):
        params[index], iterations[index], zncc[index], outcome[index] = result

    # Points that left their crop: again on the whole images (the crop's edge is not the image's).
    again = np.flatnonzero(outcome == int(core.RefineOutcome.outside))
    if len(again):
        p, it, z, o = core.refine_points(ref, spline, np.ascontiguousarray(centres[again]),
                                         np.ascontiguousarray(seeds[again]), None, settings)
        params[again], iterations[again], zncc[again], outcome[again] = p, it, z, o
    return params, iterations, zncc, outcome
