"""``shape = "auto"``: the second-order shape function where the first-order fit leaves a structured
residual, decided per subset by an F-test.

Every subset is refined with the affine shape function (6 parameters); the converged ones are then
refined again with the quadratic one (12 parameters), started from the affine solution. The
zero-normalised SSD of a subset is 2 (1 - ZNCC), so with n pixels the extra six parameters explain

    F = ((rho_q - rho_a) / 6) / ((1 - rho_q) / (n - 12))

times more residual per parameter than the noise does. Under noise alone F follows Fisher's
F(6, n - 12) distribution, and a subset passes where F exceeds its 99.9th percentile. A subset
keeps the quadratic solution where it passes, or where at least ``REGIONAL`` (3) of the 25
subsets of its 5 x 5 grid neighbourhood pass: under noise alone each passes with probability
0.001, three of 25 with about 2e-6, so the curvature is then a measured fact of the region even
where one small subset's residual cannot show it (DIC Challenge 2.0 Star 2, 17 px subsets:
spatial resolution 38 px instead of 74 with the per-subset test alone). Elsewhere it keeps the
affine solution, where the quadratic terms would only add noise (0.0035 px against 0.0013
on DIC Challenge 1.0 Sample 1). A prefilter of Gaussian sigma s correlates the noise over about
4 pi s^2 pixels, so n is divided by that area there (without it blurred noise passes the test
everywhere: 0.19 px instead of 0.12 on Sample 2). On a 60 px sinusoidal shear (block 32) the choice gives 0.019 px
RMS against 0.140 px affine (``bench/hard_images.py``).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import f as fisher

from ..native import core, struct_copy

__all__ = ["REGIONAL", "SIGNIFICANCE", "raise_order_where_structured"]

SIGNIFICANCE = 1e-3
EXTRA = 6   # quadratic (12) minus affine (6) parameters
REGIONAL = 3  # passing subsets in a 5 x 5 neighbourhood that make the region's curvature a fact


def raise_order_where_structured(ref: np.ndarray, spline: core.BSplineImage, centres: np.ndarray, u: np.ndarray,
                                 status: np.ndarray, gradient: np.ndarray, iterations: np.ndarray, zncc: np.ndarray,
                                 settings: core.RefineSettings, grid_shape: tuple[int, int],
                                 prefilter: float = 0.0, refine_points=None) -> np.ndarray:
    """Refine the converged affine subsets again with the quadratic shape function and keep it where
    the F-test says so (module docstring); in place on `u`, `gradient`, `iterations`, `zncc`.

    `settings` is the affine run's (its block gives n = block^2); `grid_shape` the (rows, cols) of
    the row-major points; `prefilter` the Gaussian sigma (px)
    both images were blurred with; `refine_points` what refines (default ``core.refine_points``; a
    cluster's tiles). Returns the (n,) bool mask of the subsets that took the quadratic
    solution.
    """
    done = status == int(core.Status.ok)
    done &= iterations > 0   # refined by IC-GN (not a value kept from elsewhere)
    quadratic = np.zeros(len(centres), bool)
    if not done.any():
        return quadratic
    seeds = np.zeros((len(centres), 12))
    seeds[:, :2] = u
    seeds[:, 2:6] = gradient.reshape(-1, 4)
    q = struct_copy(settings, shape=int(core.RefineShape.quadratic))
    params, its, rho, outcome = (refine_points or core.refine_points)(
        ref, spline, np.ascontiguousarray(centres, np.float64), seeds, done.astype(np.uint8), q)
    n = settings.block * settings.block / max(1.0, 4 * np.pi * prefilter * prefilter)  # independent pixels
    if n <= 12 + EXTRA:
        return quadratic  # too few independent pixels to tell curvature from noise
    converged = done & (outcome == int(core.RefineOutcome.converged))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = ((rho - zncc) / EXTRA) / (np.maximum(1.0 - rho, 1e-12) / (n - 12))
    passed = converged & (rho > zncc) & (f > fisher.isf(SIGNIFICANCE, EXTRA, n - 12))
    quadratic = passed | (converged & (_neighbourhood_count(passed, grid_shape) >= REGIONAL))
    u[quadratic] = params[quadratic, :2]
    gradient[quadratic] = params[quadratic, 2:6].reshape(-1, 2, 2)
    iterations[quadratic] += its[quadratic]
    zncc[quadratic] = rho[quadratic]
    return quadratic


def _neighbourhood_count(mask: np.ndarray, grid_shape: tuple[int, int], radius: int = 2) -> np.ndarray:
    """For each grid point, how many points of its (2 radius + 1)^2 neighbourhood are in `mask`."""
    rows, cols = grid_shape
    padded = np.pad(mask.reshape(rows, cols).astype(np.int32), radius)
    span = 2 * radius + 1
    return sum(padded[dy:dy + rows, dx:dx + cols] for dy in range(span) for dx in range(span)).reshape(-1)
