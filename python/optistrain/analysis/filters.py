"""Post-processing of a displacement field on its grid (method.md §5): anomalous-vector
replacement and Gaussian smoothing. Both run in the C++ core and return a new Field."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..native import core
from ..data.field import Field

OUTLIER_METHODS = ("rms", "median")


def _finite(name: str, value, minimum: float = 0.0) -> float:
    value = float(value)
    if not np.isfinite(value) or value < minimum:
        raise ValueError(f"{name} must be a finite number >= {minimum}, got {value}")
    return value


def replace_outliers_arrays(u: np.ndarray, status: np.ndarray, grid_shape: tuple[int, int], method: str = "rms", *,
                            factor: float = 0.5, floor: float = 1.0, threshold: float = 2.0, eps: float = 0.1,
                            min_neighbours: int = 3) -> int:
    """In-place form of :func:`replace_outliers` on (n, 2) float64 `u` and (n,) uint8 `status`.

    Returns the number of vectors replaced.
    """
    rows, cols = grid_shape
    if method == "rms":
        return core.replace_anomalous_rms(u, status, rows, cols, _finite("factor", factor),
                                           _finite("floor", floor), int(min_neighbours))
    if method == "median":
        return core.replace_normalized_median(u, status, rows, cols, _finite("threshold", threshold),
                                               _finite("eps", eps), int(min_neighbours))
    raise ValueError(f"method must be one of {OUTLIER_METHODS}, got {method!r}")


def replace_outliers(field: Field, method: str = "rms", **options) -> Field:
    """Replace anomalous vectors by their neighbours' value.

    Only valid points (status ``ok`` or ``replaced``) take part, as candidates and as
    neighbours (the 8-neighbourhood on the grid); a point needs ``min_neighbours`` (3) valid
    neighbours to be tested. Decisions are taken on the input field in one pass.

    Parameters
    ----------
    field : Field
        The field to filter (not modified).
    method : {"rms", "median"}
        ``"rms"``: the paper's test (method.md §5.1), read per component c: with m_c the mean and
        r_c = sqrt(mean(u_c^2)) of the neighbours' components, the vector is anomalous when
        ``|u_c - m_c| > max(factor * r_c, floor)`` for either component, and is replaced by
        (m_x, m_y). ``factor`` (default 0.5) is the paper's ``|RMS|/2``; ``floor`` (pixels, default 1)
        keeps the test from rejecting noise where the displacement itself is near zero.
        ``"median"``: normalised median test (Westerweel & Scarano 2005): anomalous when
        ``|u_c - med_c| / (median |u_c,i - med_c| + eps) > threshold`` (defaults 2 and 0.1 px);
        replaced by the neighbours' component medians.

    Returns
    -------
    Field
        A copy whose replaced points have status ``replaced``.
    """
    u, status = field.u.copy(), field.status.copy()
    replace_outliers_arrays(u, status, field.grid_shape, method, **options)
    return dataclasses.replace(field, u=u, status=status)


def smooth_arrays(u: np.ndarray, status: np.ndarray, grid_shape: tuple[int, int], sigma: float,
                  threads: int | None = None) -> None:
    """:func:`smooth` in place on arrays (u (n, 2), status (n,)). A sigma whose square underflows to
    0 (below 1e-162 grid units) is the identity and is not passed to the core, whose kernel would
    divide 0 by 0 (found by the fuzz suite: ``smooth=2.5e-232`` gave NaN displacements)."""
    if sigma * sigma > 0:
        core.gaussian_smooth(u, status, *grid_shape, sigma, 0 if threads is None else threads)


def smooth_where_flat(u: np.ndarray, status: np.ndarray, grid_shape: tuple[int, int], sigma: float, limit: float,
                      threads: int | None = None) -> np.ndarray:
    """Gaussian smoothing (as :func:`smooth`) kept only where it changes the field by no more than
    its noise would, in place on `u`.

    d = u - smoothed u at every valid point; a point takes its smoothed value where the RMS per
    component of d over its valid 3 x 3 grid neighbourhood is at most `limit` (px). On a linear
    field d is noise only (the plane fit reproduces the field); where the field curves at the
    grid's scale d holds the smoothing's bias, and those points stay as measured.

    Returns
    -------
    (n,) bool
        The points smoothed.
    """
    smoothed = u.copy()
    smooth_arrays(smoothed, status, grid_shape, sigma, threads)
    valid = np.isin(status, (int(core.Status.ok), int(core.Status.replaced)))
    rows, cols = grid_shape
    d2 = np.full((rows + 2, cols + 2), np.nan)
    d2[1:-1, 1:-1] = np.where(valid, 0.5 * np.sum((u - smoothed) ** 2, axis=1), np.nan).reshape(rows, cols)
    stack = np.stack([d2[1 + dy:rows + 1 + dy, 1 + dx:cols + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    count = np.sum(np.isfinite(stack), axis=0)
    local = np.nansum(stack, axis=0) / np.maximum(count, 1)
    flat = valid & (local.reshape(-1) <= limit * limit)
    u[flat] = smoothed[flat]
    return flat


def smooth(field: Field, sigma: float = 0.5) -> Field:
    """Gaussian smoothing of the valid vectors of a field.

    Each valid point becomes the value at its own position of a plane fitted with Gaussian weights
    (standard deviation `sigma` in grid units, truncated at 3 sigma) to the valid points around it:
    the Gaussian-weighted mean in a full neighbourhood, and unbiased for uniform strain at borders
    and holes. Invalid points are neither used nor changed; ``sigma=0`` returns a copy.
    """
    u = field.u.copy()
    smooth_arrays(u, field.status, field.grid_shape, _finite("sigma", sigma))
    return dataclasses.replace(field, u=u)
