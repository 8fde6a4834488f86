"""Second IC-GN try for the points a match refused, seeded from their valid neighbours.

A point is refused when its CSM peak scores below ``min_score`` (``low_score``), its peak lies on
the search window's edge (``search_edge``) or IC-GN did not converge from the CSM estimate
(``refine_failed``). Where the field is continuous the valid neighbours' solution is a better
start than the point's own CSM peak (noise or decorrelation moved the peak): IC-GN is run again
from the component-wise median of the valid 8-neighbours' displacement and gradient. A point is
recovered (status ``ok``) only if that IC-GN converges with ZNCC >= ``min_zncc``, the core's own
acceptance test; the others keep their status and values. Recovered points seed their neighbours
in the next round (at most ``ROUNDS`` rounds), so a refused patch is recovered from its rim inwards.

Where the field is not continuous across the subset -- a motion boundary, an occlusion's edge -- no
displacement of the whole subset matches, and the neighbours' median mixes the two motions. The
points still refused then get a third try with a subset of half the side (``retry_smaller``), which
more often lies on one side of the boundary, seeded from each valid 8-neighbour's solution in turn;
the converged try with the highest ZNCC (>= ``min_zncc``) is kept. On MPI-Sintel alley_1 it recovers
43 of the 90 refused points, at a median endpoint error of 0.20 px (their full-size CSM estimates:
2.5 px).
"""

from __future__ import annotations

import warnings

import numpy as np

from ..native import core

__all__ = ["MIN_SMALL_BLOCK", "RETRYABLE", "ROUNDS", "retry_from_neighbours", "retry_smaller", "smaller_block"]

RETRYABLE = (int(core.Status.low_score), int(core.Status.search_edge), int(core.Status.refine_failed))
VALID = (int(core.Status.ok), int(core.Status.replaced))
ROUNDS = 8
MIN_NEIGHBOURS = 3
# The smallest subset side of the half-size try (px): fewer pixels cannot constrain an affine fit
# against 8-bit noise (below it the try is skipped).
MIN_SMALL_BLOCK = 9


def smaller_block(block: int) -> int | None:
    """The subset side of the half-size try for `block` px subsets (None: too small to try)."""
    half = block // 2
    return half if half >= MIN_SMALL_BLOCK else None


def _neighbour_medians(values: np.ndarray, valid: np.ndarray, grid_shape: tuple[int, int]):
    """Component-wise median of the valid 8-neighbours of every grid point, and their count.

    values : (n, k); valid : (n,) bool; points row-major on `grid_shape`."""
    rows, cols = grid_shape
    k = values.shape[1]
    grid = np.full((rows + 2, cols + 2, k), np.nan)
    grid[1:-1, 1:-1] = np.where(valid[:, None], values, np.nan).reshape(rows, cols, k)
    stack = np.stack([grid[1 + dy:rows + 1 + dy, 1 + dx:cols + 1 + dx]
                      for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)])
    count = np.sum(np.isfinite(stack[..., 0]), axis=0).reshape(-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods: `count` says so
        med = np.nanmedian(stack, axis=0).reshape(-1, k)
    return med, count


def retry_from_neighbours(ref: np.ndarray, spline: core.BSplineImage, centres: np.ndarray, u: np.ndarray,
                          status: np.ndarray, gradient: np.ndarray, iterations: np.ndarray, zncc: np.ndarray,
                          grid_shape: tuple[int, int], settings: core.RefineSettings, rounds: int = ROUNDS,
                          refine_points=None) -> int:
    """Retry the refused points from their valid neighbours' solution, in place (module docstring).

    Parameters
    ----------
    ref : (H, W) float32
        Reference image.
    spline : core.BSplineImage
        The current image's B-spline coefficients.
    centres : (n, 2) float64
        Subset centres, px, row-major on `grid_shape`.
    u, status, gradient, iterations, zncc
        The match's arrays ((n, 2) px, (n,) uint8, (n, 2, 2), (n,) int32, (n,) float64), updated
        where a point is recovered.
    grid_shape : (rows, cols)
    settings : core.RefineSettings
    refine_points : callable, optional
        What refines (the arguments and results of ``core.refine_points``, the default), e.g. a
        cluster's :func:`~optistrain.analysis.distributed.pair_refine.refine_in_tiles`.

    Returns
    -------
    int
        Points recovered.
    """
    recovered = 0
    for _ in range(rounds):
        valid = np.isin(status, VALID)
        state = np.concatenate([u, gradient.reshape(-1, 4)], axis=1)
        seed, count = _neighbour_medians(state, valid, grid_shape)
        todo = np.isin(status, RETRYABLE) & (count >= MIN_NEIGHBOURS)
        if not todo.any():
            break
        seeds = np.zeros((len(centres), 12))
        seeds[todo, :6] = seed[todo]
        params, its, rho, outcome = (refine_points or core.refine_points)(
            ref, spline, np.ascontiguousarray(centres, np.float64), seeds, todo.astype(np.uint8), settings)
        done = todo & (outcome == int(core.RefineOutcome.converged))
        if not done.any():
            break
        u[done] = params[done, :2]
        gradient[done] = params[done, 2:6].reshape(-1, 2, 2)
        iterations[done], zncc[done] = its[done], rho[done]
        status[done] = int(core.Status.ok)
        recovered += int(done.sum())
    return recovered


def retry_smaller(ref: np.ndarray, spline: core.BSplineImage, centres: np.ndarray, u: np.ndarray, status: np.ndarray,
                  gradient: np.ndarray, iterations: np.ndarray, zncc: np.ndarray, grid_shape: tuple[int, int],
                  small: core.RefineSettings, refine_points=None) -> np.ndarray:
    """Third try of the points still refused, with half-size subsets (module docstring), in place.

    Parameters are those of :func:`retry_from_neighbours`, but `small` is the IC-GN settings with the
    smaller block (:func:`smaller_block`). Each refused point with valid 8-neighbours is refined
    once from each neighbour's displacement and gradient; the converged result of highest ZNCC is
    kept (status ``ok``).

    Returns
    -------
    (n,) bool
        The points recovered.
    """
    rows, cols = grid_shape
    valid = np.isin(status, VALID)
    refused = np.isin(status, RETRYABLE)
    state = np.concatenate([u, gradient.reshape(-1, 4)], axis=1)
    best_rho = np.full(len(centres), -np.inf)
    best = np.zeros((len(centres), 6))
    best_its = np.zeros(len(centres), np.int32)
    index = np.arange(len(centres))
    r0, c0 = index // cols, index % cols
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == dx == 0:
                continue
            r, c = r0 + dy, c0 + dx
            inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
            neighbour = np.where(inside, r * cols + c, 0)
            todo = refused & inside & valid[neighbour]
            if not todo.any():
                continue
            seeds = np.zeros((len(centres), 12))
            seeds[todo, :6] = state[neighbour[todo]]
            params, its, rho, outcome = (refine_points or core.refine_points)(
                ref, spline, np.ascontiguousarray(centres, np.float64), seeds, todo.astype(np.uint8), small)
            better = todo & (outcome == int(core.RefineOutcome.converged)) & (rho > best_rho)
            best_rho[better], best[better], best_its[better] = rho[better], params[better, :6], its[better]
    done = np.isfinite(best_rho)
    u[done] = best[done, :2]
    gradient[done] = best[done, 2:6].reshape(-1, 2, 2)
    iterations[done], zncc[done] = best_its[done], best_rho[done]
    status[done] = int(core.Status.ok)
    return done
