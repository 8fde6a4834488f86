"""Grid helpers of the tracking loop: block-lattice positions, filling lost points from their
neighbours, and the finite-difference displacement gradient that carries a sub-pixel base position
(see :mod:`optistrain.analysis.tracking.sequence`, "carry the fraction")."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

__all__ = ["fill_lost", "grid_gradient", "gradient_correction", "lattice"]


def lattice(positions: np.ndarray, block: int) -> np.ndarray:
    """Nearest block-lattice centres (top-left pixel integer) to sub-pixel block centres."""
    half = (block - 1) / 2.0
    return np.floor(positions - half + 0.5) + half


def _window_sums(values: np.ndarray, radius: int) -> np.ndarray:
    """Sum of `values` (rows, cols) over a (2 radius + 1)^2 window around each grid point."""
    return ndimage.uniform_filter(values, size=2 * radius + 1, mode="constant", cval=0.0) * (2 * radius + 1) ** 2


def fill_lost(d: np.ndarray, valid: np.ndarray, grid_shape: tuple[int, int],
              max_radius: int | None = None) -> np.ndarray:
    """Estimate the displacement of invalid grid points from their valid neighbours.

    Each invalid point gets the value at its own grid position of a plane (in grid coordinates)
    fitted by least squares to the valid points in the smallest window of half-width 2, 4, 8, ...
    grid steps that holds at least 3 of them spread in two directions (exact for an affine field,
    also when extrapolating at a border); their mean where they are all on a line. Valid points are
    unchanged; with no valid point at all, nothing changes.

    Parameters
    ----------
    d : (n, 2) float64
        Displacements on the grid, row-major; modified in place and returned.
    valid : (n,) bool
        Points whose value is measured.
    grid_shape : (rows, cols)
    max_radius : int, optional
        Largest window half-width (grid steps) to look in; points with no valid point that close
        keep their value (None: no limit, every invalid point is filled when any point is valid).
    """
    rows, cols = grid_shape
    todo = ~valid.reshape(rows, cols)
    if not todo.any() or not valid.any():
        return d
    w = valid.reshape(rows, cols).astype(np.float64)
    jj, ii = np.meshgrid(np.arange(cols, dtype=np.float64), np.arange(rows, dtype=np.float64))
    dg = d.reshape(rows, cols, 2)
    radius = 2
    while todo.any():
        s = _window_sums(w, radius)
        sel = todo & (s >= 1)
        if sel.any():
            sx, sy = _window_sums(w * jj, radius)[sel], _window_sums(w * ii, radius)[sel]
            sxx, syy = _window_sums(w * jj * jj, radius)[sel], _window_sums(w * ii * ii, radius)[sel]
            sxy = _window_sums(w * jj * ii, radius)[sel]
            n = s[sel]
            mx, my = sx / n, sy / n
            cxx, cyy, cxy = sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my
            det = cxx * cyy - cxy * cxy
            plane = (n >= 3) & (det > 0.05)
            x0, y0 = jj[sel], ii[sel]
            for c in range(2):
                v = dg[..., c] * w
                sd = _window_sums(v, radius)[sel]
                sxd, syd = _window_sums(v * jj, radius)[sel], _window_sums(v * ii, radius)[sel]
                md = sd / n
                cxd, cyd = sxd / n - mx * md, syd / n - my * md
                safe = np.where(plane, det, 1.0)
                gx = np.where(plane, (cyy * cxd - cxy * cyd) / safe, 0.0)
                gy = np.where(plane, (cxx * cyd - cxy * cxd) / safe, 0.0)
                dg[..., c][sel] = md + gx * (x0 - mx) + gy * (y0 - my)
            todo &= ~sel
        if radius > max(rows, cols) or (max_radius is not None and radius >= max_radius):
            break
        radius *= 2
    return d


def grid_gradient(d: np.ndarray, base_positions: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """(n, 2, 2) gradient of d with respect to base-image positions (finite differences on the grid);
    the grid needs at least 2 rows and 2 columns."""
    rows, cols = grid_shape
    dg = d.reshape(rows, cols, 2)
    pg = base_positions.reshape(rows, cols, 2)
    dd_di, dd_dj = np.gradient(dg, axis=(0, 1))   # (rows, cols, 2) per grid axis
    dp_di, dp_dj = np.gradient(pg, axis=(0, 1))
    jd = np.stack([dd_dj, dd_di], axis=-1)         # [..., component, grid axis (j, i)]
    jp = np.stack([dp_dj, dp_di], axis=-1)
    return (jd @ np.linalg.inv(jp)).reshape(-1, 2, 2)  # d(d)/d(base position)


def gradient_correction(d: np.ndarray, base_positions: np.ndarray, frac: np.ndarray,
                         grid_shape: tuple[int, int]) -> np.ndarray:
    """grad(d) . frac per point, grad(d) with respect to base-image positions (finite differences)."""
    rows, cols = grid_shape
    if rows < 2 or cols < 2 or not np.any(frac):
        return np.zeros_like(d)
    return (grid_gradient(d, base_positions, grid_shape) @ frac[..., None])[..., 0]
