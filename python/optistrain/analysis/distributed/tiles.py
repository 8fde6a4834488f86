"""How work is cut into tiles: contiguous blocks of points, and rectangles of a block grid."""

from __future__ import annotations

import numpy as np

__all__ = ["check_tiles", "default_tiles", "grid_tiles", "point_tiles"]

# Fewer points per tile than this cost more in scheduling than they gain in balance.
MIN_POINTS_PER_TILE = 64


def check_tiles(tiles, client) -> None:
    """Refuse a tile count that cannot be used (ValueError naming it)."""
    if tiles is None:
        return
    if client is None:
        raise ValueError("tiles is only used with client= (a Dask cluster)")
    if isinstance(tiles, bool) or not isinstance(tiles, (int, np.integer)) or tiles < 1:
        raise ValueError(f"tiles must be an integer >= 1, got {tiles!r}")


def default_tiles(client, points: int, per_thread: int = 4) -> int:
    """Tiles for `points` points on `client`'s cluster: `per_thread` per worker thread (so a slow
    worker or one that dies delays a small part of the work), at least 1."""
    threads = max(1, sum(client.nthreads().values()))
    return int(max(1, min(per_thread * threads, points // MIN_POINTS_PER_TILE)))


def point_tiles(points: int, tiles: int) -> list[slice]:
    """`tiles` contiguous, nearly equal ranges of ``range(points)`` (fewer when there are fewer points)."""
    tiles = max(1, min(int(tiles), points))
    bounds = np.linspace(0, points, tiles + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def grid_tiles(rows: int, cols: int, tiles: int) -> list[tuple[slice, slice]]:
    """About `tiles` rectangles (rows, cols) covering a rows x cols grid, as square as the grid allows."""
    tiles = max(1, min(int(tiles), rows * cols))
    tile_rows = max(1, min(rows, int(round(np.sqrt(tiles * rows / cols)))))
    tile_cols = max(1, min(cols, int(np.ceil(tiles / tile_rows))))
    return [(r, c) for r in point_tiles(rows, tile_rows) for c in point_tiles(cols, tile_cols)]
