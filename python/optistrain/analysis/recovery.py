"""Second IC-GN try for the points a match refused, seeded from their valid neighbours.

A point is refused when its CSM peak scores below ``min_score`` (``low_score``), its peak lies on
the search window's edge (``search_edge``) or IC-GN did not converge from the CSM estimate
(``refine_failed``). Where the field is continuous the valid neighbours' solution is a better
start than the point's own CSM peak (noise or decorrelation moved the peak): IC-GN is run again
from the component-wise median of the valid 8-neighbours' displacement and gradient. A point is
recovered (status ``ok``) only if that IC-GN converges with ZNCC >= ``min_zncc``, the core's own
acceptance test; the others keep their status and values. Recovered points seed their neighbours
in the next round (at most ``ROUNDS`` rounds), so a refused patch is recovered from its rim inwards;
a round tries only the points whose seed changed (the same seed would fail again).

Where the field is not continuous across the subset -- a motion boundary, an occlusion's edge -- no
displacement of the whole subset matches, and the neighbours' median mixes the two motions. The
points still refused then get a third try with a subset of half the side (``retry_smaller``), which
more often lies on one side of the boundary, seeded from each valid 8-neighbour's solution in turn;
the converged try with the highest ZNCC (>= ``min_zncc``) is kept. On MPI-Sintel alley_1 it recovers
43 of the 90 refused points, at a median endpoint error of 0.20 px (their full-size CSM estimates:
2.5 px).

What a try is depends on the caller, so that one logic serves both: an *attempt* refines the points
of a mask from given seeds and says which were accepted. :func:`match` uses :func:`icgn_attempt`
(``core.refine_points``, or a cluster's tiles); a sequence's frame uses the tracker's per-point seam
(:mod:`optistrain.analysis.tracking.retry`), which also checks the CSM at the result.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from ..native import core

__all__ = ["MIN_SMALL_BLOCK", "RETRYABLE", "ROUNDS", "Attempt", "icgn_attempt", "retry_from_neighbours", "retry_smaller",
           "smaller_block"]

RETRYABLE = (int(core.Status.low_score), int(core.Status.search_edge), int(core.Status.refine_failed))
VALID = (int(core.Status.ok), int(core.Status.replaced))
ROUNDS = 8
MIN_NEIGHBOURS = 3
# The smallest subset side of the half-size try (px): fewer pixels cannot constrain an affine fit
# against 8-bit noise (below it the try is skipped).
MIN_SMALL_BLOCK = 9

# attempt(todo, seeds) -> (accepted, params, zncc, extra): `todo` (n,) bool, the points to try;
# `seeds` (n, 6) their starts (u, v px; ux, uy, vx, vy); `accepted` (n,) bool, the tries that
# converged and passed the caller's acceptance test; `params` (n, 6) their results; `zncc` (n,)
# their final ZNCC (which of several tries is kept); `extra`, name -> (n,) array of further
# per-point results, written into the caller's arrays of those names where a point is recovered.
Attempt = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, dict]]


def smaller_block(block: int) -> int | None:
    """The subset side of the half-size try for `block` px subsets (None: too small to try)."""
    half = block // 2
    return half if half >= MIN_SMALL_BLOCK else None


def _neighbour_medians(values: np.ndarray, valid: np.ndarray, grid_shape: tuple[int, int], wanted: np.ndarray):
    """Component-wise median of the valid 8-neighbours of the `wanted` grid points, and the count
    of valid 8-neighbours of every point.

    values : (n, k); valid, wanted : (n,) bool; points row-major on `grid_shape`. Returns the (n, k)
    medians (NaN where not wanted or no neighbour is valid) and the (n,) counts. The median is taken
    at the wanted points only: numpy's nanmedian costs ~1 us per all-NaN slice, and most of a
    large grid's points have no neighbour to take it from."""
    rows, cols = grid_shape
    k = values.shape[1]
    grid = np.full((rows + 2, cols + 2, k), np.nan)
    grid[1:-1, 1:-1] = np.where(valid[:, None], values, np.nan).reshape(rows, cols, k)
    stack = np.stack([grid[1 + dy:rows + 1 + dy, 1 + dx:cols + 1 + dx].reshape(-1, k)
                      for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)])
    count = np.sum(np.isfinite(stack[..., 0]), axis=0)
    med = np.full((rows * cols, k), np.nan)
    at = np.flatnonzero(wanted & (count > 0))
    if at.size:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN components: `count` says so
            med[at] = np.nanmedian(stack[:, at], axis=0)
    return med, count


def icgn_attempt(ref: np.ndarray, spline: core.BSplineImage, centres: np.ndarray, settings: core.RefineSettings,
                 refine_points=None) -> Attempt:
    """The attempt of an image pair: IC-GN of the `todo` points from their seeds, accepted where it
    converged (ZNCC >= ``min_zncc`` included: the core's own test); extra results ``iterations``
    and ``zncc``.

    Parameters
    ----------
    ref : (H, W) float32
        Reference image.
    spline : core.BSplineImage
        The current image's B-spline coefficients.
    centres : (n, 2) float64
        Subset centres, px.
    settings : core.RefineSettings
        IC-GN settings (their block: the subset side tried).
    refine_points : callable, optional
        What refines (the arguments and results of ``core.refine_points``, the default), e.g. a
        cluster's :func:`~optistrain.analysis.distributed.pair_refine.refine_in_tiles`.
    """
    centres = np.ascontiguousarray(centres, np.float64)

    def attempt(todo: np.ndarray, seeds: np.ndarray):
        full = np.zeros((len(centres), 12))
        full[todo, :6] = seeds[todo]
        params, its, rho, outcome = (refine_points or core.refine_points)(ref, spline, centres, full,
                                                                          todo.astype(np.uint8), settings)
        accepted = todo & (outcome == int(core.RefineOutcome.converged))
        return accepted, params[:, :6], rho, {"iterations": its, "zncc": rho}
    return attempt


def _write(done: np.ndarray, params: np.ndarray, extra: dict, u: np.ndarray, status: np.ndarray,
           gradient: np.ndarray, results: dict | None) -> None:
    """The recovered points' results into the caller's arrays; their status ``ok``."""
    u[done] = params[done, :2]
    gradient[done] = params[done, 2:6].reshape(-1, 2, 2)
    for name, target in (results or {}).items():
        target[done] = extra[name][done]
    status[done] = int(core.Status.ok)


def retry_from_neighbours(u: np.ndarray, status: np.ndarray, gradient: np.ndarray, grid_shape: tuple[int, int],
                          attempt: Attempt, results: dict | None = None, rounds: int = ROUNDS) -> int:
    """Retry the refused points from their valid neighbours' solution, in place (module docstring).

    Parameters
    ----------
    u : (n, 2) float64
        Displacements, px, of points row-major on `grid_shape`; updated where a point is recovered.
    status : (n,) uint8
        Their statuses (valid: ok, replaced; retried: :data:`RETRYABLE`); ``ok`` where recovered.
    gradient : (n, 2, 2) float64
        Their displacement gradients; updated where recovered.
    grid_shape : (rows, cols)
    attempt : Attempt
        What tries the points (e.g. :func:`icgn_attempt`).
    results : dict, optional
        Name -> (n,) array of further results, set from the attempt's `extra` where recovered.
    rounds : int
        Rounds at most (each seeds from the points the previous one recovered).

    Returns
    -------
    int
        Points recovered.
    """
    recovered = 0
    tried = np.full((len(u), 6), np.nan)   # the seed each point was last tried from
    for _ in range(rounds):
        valid = np.isin(status, VALID)
        state = np.concatenate([u, gradient.reshape(-1, 4)], axis=1)
        retryable = np.isin(status, RETRYABLE)
        seed, count = _neighbour_medians(state, valid, grid_shape, retryable)
        # a point tried from the same seed before would fail again (the try depends on it alone)
        todo = retryable & (count >= MIN_NEIGHBOURS) & np.any(seed != tried, axis=1)
        if not todo.any():
            break
        seeds = np.where(todo[:, None], seed, 0.0)
        accepted, params, _, extra = attempt(todo, seeds)
        tried[todo] = seeds[todo]
        done = todo & accepted
        if not done.any():
            break
        _write(done, params, extra, u, status, gradient, results)
        recovered += int(done.sum())
    return recovered


def retry_smaller(u: np.ndarray, status: np.ndarray, gradient: np.ndarray, grid_shape: tuple[int, int],
                  attempt: Attempt, results: dict | None = None) -> np.ndarray:
    """Third try of the points still refused, with half-size subsets (module docstring), in place.

    Parameters are those of :func:`retry_from_neighbours`, but `attempt` tries the smaller block
    (:func:`smaller_block`). Each refused point with valid 8-neighbours is tried once from each
    neighbour's displacement and gradient; the accepted result of highest ZNCC is kept (status
    ``ok``).

    Returns
    -------
    (n,) bool
        The points recovered.
    """
    rows, cols = grid_shape
    n = len(u)
    valid = np.isin(status, VALID)
    refused = np.isin(status, RETRYABLE)
    state = np.concatenate([u, gradient.reshape(-1, 4)], axis=1)
    best_rho = np.full(n, -np.inf)
    best = np.zeros((n, 6))
    best_extra: dict = {}
    index = np.arange(n)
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
            seeds = np.where(todo[:, None], state[neighbour], 0.0)
            accepted, params, rho, extra = attempt(todo, seeds)
            better = todo & accepted & (rho > best_rho)
            best_rho[better], best[better] = rho[better], params[better]
            for name, values in extra.items():
                best_extra.setdefault(name, np.zeros_like(values))[better] = values[better]
    done = np.isfinite(best_rho)
    if done.any():
        _write(done, best, best_extra, u, status, gradient, results)
    return done
