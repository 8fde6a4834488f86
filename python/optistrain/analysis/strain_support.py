"""Neighbour support of a strain window: whether enough valid points surround a point for its
displacement gradient to mean anything.

The plane fit (and the paper's differences) only need three non-collinear valid points, so a valid
point among lost ones (a spurious match inside a region the tracking lost, two or three points
left at a torn edge) gets a gradient from a handful of neighbours, and one wrong displacement there
reads tens of per cent of strain. A point is *supported* when, in its strain window (``window`` x
``window`` grid points, clipped at the grid border):

* at least ``fraction`` of the window's *measurable* points are valid. Measurable: the points
  that were matched, i.e. neither ``low_texture`` nor ``outside`` (the background beside a
  specimen or outside the region of interest does not count against an edge point, a lost point
  does); without statuses, every point of the window;
* the valid points occupy at least ``window // 2 + 1`` grid rows and as many grid columns (half
  the window and the point's own line: what a point on a straight edge or a corner of the
  measured region has), so the gradient is fitted over a spread in two directions, not along a
  line or a small cluster.

``fraction = 0`` turns both rules off (the core's own rule alone).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..data.status import Status

__all__ = ["measurable", "supported"]


def measurable(status: np.ndarray) -> np.ndarray:
    """Points that were matched (neither ``low_texture`` nor ``outside``), same shape as `status`."""
    return ~np.isin(status, (int(Status.low_texture), int(Status.outside)))


def _window_count(values: np.ndarray, window: int) -> np.ndarray:
    """Exact integer sum of `values` (rows, cols) over the window around each grid point."""
    ones = np.ones(window, dtype=np.int64)
    out = ndimage.correlate1d(values.astype(np.int64), ones, axis=0, mode="constant", cval=0)
    return ndimage.correlate1d(out, ones, axis=1, mode="constant", cval=0)


def _lines_occupied(valid: np.ndarray, window: int, axis: int) -> np.ndarray:
    """Number of grid lines along `axis` (0: rows, 1: columns) of the window that hold a valid point."""
    ones = np.ones(window, dtype=np.int64)
    across = 1 - axis
    any_on_line = ndimage.correlate1d(valid.astype(np.int64), ones, axis=across, mode="constant", cval=0) > 0
    return ndimage.correlate1d(any_on_line.astype(np.int64), ones, axis=axis, mode="constant", cval=0)


def supported(valid: np.ndarray, grid_shape: tuple[int, int], window: int, fraction: float,
              status: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: the points of one field whose strain window has the neighbour support described in
    the module docstring.

    Parameters
    ----------
    valid : (n,) bool
        Points whose displacement is valid, row-major on `grid_shape`.
    grid_shape : (rows, cols)
    window : int
        Strain window, grid points per side (odd, >= 3).
    fraction : float
        Least fraction of the window's measurable points that must be valid, 0 to 1 (0: every point
        is supported).
    status : (n,) uint8, optional
        Per-point statuses (which points were measurable); None: all were.
    """
    n = int(np.prod(grid_shape))
    if fraction <= 0.0:
        return np.ones(n, bool)
    v = np.asarray(valid, bool).reshape(grid_shape)
    m = np.ones(grid_shape, bool) if status is None else measurable(np.asarray(status)).reshape(grid_shape)
    m |= v
    count, possible = _window_count(v, window), _window_count(m, window)
    need = window // 2 + 1
    rows_ok = _lines_occupied(v, window, 0) >= min(need, grid_shape[0])
    cols_ok = _lines_occupied(v, window, 1) >= min(need, grid_shape[1])
    # count >= fraction * possible, in integers up to rounding of the fraction itself
    enough = count >= fraction * possible - 1e-9
    return (enough & rows_ok & cols_ok).ravel()
