"""Grid helpers of the tracking loop: block-lattice positions, filling lost points from their
neighbours, and the finite-difference displacement gradient that carries a sub-pixel base position
(see :mod:`optistrain.analysis.tracking.sequence`, "carry the fraction")."""

from __future__ import annotations

import numpy as np

from ...native import core

__all__ = ["fill_lost", "grid_gradient", "gradient_correction", "lattice"]


def lattice(positions: np.ndarray, block: int) -> np.ndarray:
    """Nearest block-lattice centres (top-left pixel integer) to sub-pixel block centres."""
    half = (block - 1) / 2.0
    return np.floor(positions - half + 0.5) + half


def fill_lost(d: np.ndarray, valid: np.ndarray, grid_shape: tuple[int, int], threads: int | None = None,
              max_radius: int | None = None) -> np.ndarray:
    """Estimate the displacement of invalid grid points from their valid neighbours, in place.

    Each invalid point gets the value at its own grid position of a plane (in grid coordinates)
    fitted by least squares to the valid points in the smallest window of half-width 2, 4, 8, ...
    grid steps that holds at least one of them (a plane where 3 or more are spread in two
    directions: exact for an affine field, also when extrapolating at a border; their mean where
    they are on a line). Valid points are unchanged; with no valid point at all, nothing changes.
    The work is in the core (``cpp/src/filter/fill.cpp``).

    Parameters
    ----------
    d : (n, 2) float64
        Displacements on the grid, row-major, C-contiguous; modified in place and returned.
    valid : (n,) bool
        Points whose value is measured.
    grid_shape : (rows, cols)
    threads : int, optional
        OpenMP threads (default: all); results do not depend on it.
    max_radius : int, optional
        Largest window half-width (grid steps) to look in; points with no valid point that close
        keep their value (None: no limit, every invalid point is filled when any point is valid).
    """
    rows, cols = grid_shape
    core.fill_lost(d, np.ascontiguousarray(valid, dtype=np.uint8), rows, cols, 0 if threads is None else threads,
                   0 if max_radius is None else int(max_radius))
    return d


def grid_gradient(d: np.ndarray, base_positions: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """(n, 2, 2) gradient of d with respect to base-image positions: the paper's differences
    between neighbouring grid points (central inside, one-sided at the border; the core's
    ``gradient_differences``), zero where the grid directions are degenerate. The grid needs at
    least 2 rows and 2 columns."""
    rows, cols = grid_shape
    everywhere = np.ones(rows * cols, np.uint8)
    grad, _ = core.strain_gradient(np.ascontiguousarray(base_positions, np.float64), np.ascontiguousarray(d, np.float64),
                                   everywhere, rows, cols, 3, True)
    return grad


def gradient_correction(d: np.ndarray, base_positions: np.ndarray, frac: np.ndarray,
                         grid_shape: tuple[int, int]) -> np.ndarray:
    """grad(d) . frac per point, grad(d) with respect to base-image positions (finite differences)."""
    rows, cols = grid_shape
    if rows < 2 or cols < 2 or not np.any(frac):
        return np.zeros_like(d)
    return (grid_gradient(d, base_positions, grid_shape) @ frac[..., None])[..., 0]
