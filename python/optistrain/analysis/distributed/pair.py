"""The client side of :func:`optistrain.match` on a Dask cluster, for pairs too large for one
machine's time (100 Mpx and more): the CSM full search in tiles of the point grid, each task sent
crops of the two images that cover its blocks and search windows, never the whole images.

The result equals ``core.match_grid`` (or ``core.match_points`` with search centres) on the whole
images bit for bit: every point's search reads only pixels inside its crop or outside the image
(where the crop's edge is the image's), positions are integers, and a grid tile subtracts the whole
grid's grey levels (``core.grid_grey_levels``). IC-GN is tiled the same way (:mod:`.pair_refine`);
everything else of ``match`` (prefilter, undistortion, brightness map, the noise estimate,
outliers, smoothing) runs on the client.

The crops travel inside their tasks rather than scattered: a task then holds all it needs, so
when a worker dies Dask runs its tasks again elsewhere (scattered data would be lost with it,
and cannot be recomputed). Tiles are made small enough that a task stays well under Dask's
large-task warning, and only a few tasks per worker thread are in flight, which bounds the memory
the crops take on the scheduler and the workers.
"""

from __future__ import annotations

import math

import numpy as np

from ...native import core, struct_fields
from .pair_tasks import csm_tile
from .tiles import default_tiles, grid_tiles

__all__ = ["CROP_MARGIN", "MAX_TASK_BYTES", "bounded_results", "match_in_tiles"]

# Pixels a crop extends beyond its blocks' search windows: the image-shift refinement resamples
# a block (+1 px border, 4-tap Keys kernel) at up to about 2 px from the integer peak.
CROP_MARGIN = 16

# Bytes of crops per task at most (about: the crops overlap by their search margins); Dask warns
# from 10 MB.
MAX_TASK_BYTES = 6_000_000

# Tasks in flight per worker thread: enough to keep workers busy while the next crops are cut and
# sent, few enough to bound the memory the crops hold.
IN_FLIGHT_PER_THREAD = 2

# Task retries on an exception; a worker that dies has its tasks run again by the scheduler.
RETRIES = 2


def match_in_tiles(client, ref: np.ndarray, cur: np.ndarray, centres: np.ndarray, grid_shape: tuple[int, int],
                   step: int, active: np.ndarray | None, settings: core.MatchSettings,
                   search_centres: np.ndarray | None = None, tiles: int | None = None):
    """The CSM full search of every point on `client`'s cluster, in tiles; returns (u, score, status)
    as ``core.match_grid`` (no `search_centres`) or ``core.match_points`` would.

    Parameters
    ----------
    ref, cur : (H, W) float32
        The prepared images (on the client).
    centres : (n, 2) float64
        The block grid (row-major, `grid_shape`, spacing `step` px) of block side ``settings.block``.
    active : (n,) uint8 or None
    settings : core.MatchSettings
        With the pair's brightness map and texture threshold.
    search_centres : (n, 2) int32, optional
    tiles : int, optional
        Number of tiles (default: 4 per worker thread); raised where needed to keep each task's
        crops under :data:`MAX_TASK_BYTES`.
    """
    rows, cols = grid_shape
    n = rows * cols
    block, search = settings.block, settings.search
    origins = np.rint(centres - (block - 1) / 2.0).astype(np.int64)  # top-left pixels (on the lattice)
    grey = None
    if search_centres is None:
        grey = core.grid_grey_levels(ref, cur, int(origins[0, 0]), int(origins[0, 1]), step, rows, cols, settings)
    fields = struct_fields(settings)
    u, score, status = np.empty((n, 2)), np.empty(n), np.empty(n, dtype=np.uint8)
    smallest = math.ceil((ref.nbytes + cur.nbytes) / MAX_TASK_BYTES)
    rectangles = grid_tiles(rows, cols, max(tiles or default_tiles(client, n), smallest))

    def submit(k: int):
        r, c = rectangles[k]
        index = (np.arange(r.start, r.stop)[:, None] * cols + np.arange(c.start, c.stop)[None, :]).ravel()
        (x0, y0), (x1, y1) = _crop(ref.shape, origins[index], block, search,
                                   None if search_centres is None else search_centres[index])
        crops = [np.ascontiguousarray(ref[y0:y1, x0:x1]), np.ascontiguousarray(cur[y0:y1, x0:x1])]
        part = None if active is None else np.ascontiguousarray(active[index])
        if search_centres is None:
            geometry = dict(kind="grid", x0=int(origins[index[0], 0] - x0), y0=int(origins[index[0], 1] - y0),
                            step=int(step), rows=r.stop - r.start, cols=c.stop - c.start, active=part)
        else:
            geometry = dict(kind="points", centres=np.ascontiguousarray(centres[index] - (x0, y0)),
                            search_centres=np.ascontiguousarray(search_centres[index]), active=part)
        return client.submit(csm_tile, crops, geometry, fields, grey, pure=False, retries=RETRIES), index

    for index, result in bounded_results(client, len(rectangles), submit):
        u[index], score[index], status[index] = result
    return u, score, status


def bounded_results(client, count: int, submit):
    """Run ``submit(k)`` for k in ``range(count)`` (each returns (future, tag)) with at most
    :data:`IN_FLIGHT_PER_THREAD` tasks per worker thread in flight, which bounds the memory their
    crops hold; yields (tag, result) as the tasks complete."""
    from distributed import as_completed  # optional dependency: only with a client

    window = IN_FLIGHT_PER_THREAD * max(1, sum(client.nthreads().values()))
    tags: dict[str, object] = {}

    def start(k: int):
        future, tag = submit(k)
        tags[future.key] = tag
        return future

    following = iter(range(count))
    running = as_completed([start(k) for _, k in zip(range(window), following)])
    for future in running:
        k = next(following, None)
        if k is not None:
            running.add(start(k))
        yield tags.pop(future.key), future.result()


def _crop(shape: tuple[int, int], origins: np.ndarray, block: int, search: int,
          search_centres: np.ndarray | None) -> tuple[tuple[int, int], tuple[int, int]]:
    """Corners (x0, y0), (x1, y1) (exclusive) of the image region a tile's blocks at `origins` and
    their search windows read, plus :data:`CROP_MARGIN`, clipped to the image."""
    shift = 0 if search_centres is None else search_centres
    low = np.minimum(origins, origins + shift - search).min(axis=0) - CROP_MARGIN
    high = np.maximum(origins + block, origins + shift + search + block).max(axis=0) + CROP_MARGIN
    height, width = shape
    return (max(0, int(low[0])), max(0, int(low[1]))), (min(width, int(high[0])), min(height, int(high[1])))
