"""IC-GN refinement of CSM matches (inverse-compositional Gauss-Newton with a shape function, the
current image sampled by cubic B-spline interpolation); the computation is in the C++ core
(``cpp/src/refine/icgn.cpp``)."""

from __future__ import annotations

import warnings

import numpy as np

from ..native import core, refine_struct
from ..settings import RefineSettings, Settings

__all__ = ["RefinementWarning", "refine_icgn", "refine_settings", "warn_if_refinement_struggles"]

# CSM statuses from which IC-GN starts: a converged fit, or a failed one (its 3-point estimate).
REFINABLE = (int(core.Status.ok), int(core.Status.fit_failed))


class RefinementWarning(UserWarning):
    """IC-GN refinement struggled on these images (see :func:`warn_if_refinement_struggles`)."""


def refine_settings(block: int, shape: str = "affine", tolerance: float = 1e-3, max_iterations: int = 50,
                    min_std: float = 0.0, min_zncc: float = 0.5, threads: int | None = None) -> core.RefineSettings:
    """The core's IC-GN settings for `block` px subsets, validated by the settings model (see
    :func:`optistrain.match` for their meaning)."""
    s = Settings.default().replace(refine="icgn", shape=shape, refine_tolerance=tolerance,
                                   max_iterations=max_iterations, min_zncc=min_zncc, threads=threads)
    return refine_struct(s.refine, block=block, min_std=min_std, threads=s.run.threads)


def refine_struct_for(r: RefineSettings, block: int, threads: int | None) -> core.RefineSettings:
    """The core's IC-GN settings from the model's section (min_std set per image by the caller)."""
    return refine_struct(r, block=block, min_std=0.0, threads=threads)


def refine_icgn(ref: np.ndarray, cur, centres: np.ndarray, u: np.ndarray, status: np.ndarray,
                settings: core.RefineSettings, gradient: np.ndarray | None = None, refine_points=None):
    """IC-GN refinement of CSM matches, in place on `u` and `status`.

    Parameters
    ----------
    ref : (H, W) float32
        Reference image.
    cur : (H, W) float32 or core.BSplineImage
        Current image, or its B-spline coefficients when already prepared.
    centres : (n, 2) float64
        Subset centres (x, y) in `ref`, pixels.
    u : (n, 2) float64
        Seed displacements, pixels; overwritten with the refined ones where refinement converged.
    status : (n,) uint8
        CSM statuses; points with ``ok`` or ``fit_failed`` are refined and end ``ok`` (converged)
        or ``refine_failed`` (their CSM estimate is kept).
    settings : core.RefineSettings
        From :func:`refine_settings`.
    gradient : (n, 2, 2) float64, optional
        Seed displacement gradients (e.g. the previous frame's); default zero.
    refine_points : callable, optional
        What computes the refinement, with the arguments and results of ``core.refine_points``
        (the default), e.g. the cluster's :func:`~optistrain.analysis.distributed.pair_refine.refine_in_tiles`.

    Returns
    -------
    gradient : (n, 2, 2) float64
        Displacement gradient ``[[dux/dx, dux/dy], [duy/dx, duy/dy]]`` (zero where not refined;
        the seed where refinement failed).
    iterations : (n,) int32
    zncc : (n,) float64
    params : (n, 12) float64
        Shape parameters (u, v, ux, uy, vx, vy, uxx, uxy, uyy, vxx, vxy, vyy), px and 1/px.
    """
    spline = cur if isinstance(cur, core.BSplineImage) else core.BSplineImage(cur, settings.threads)
    seeds = np.zeros((len(centres), 12))
    seeds[:, :2] = u
    if gradient is not None:
        seeds[:, 2:6] = np.asarray(gradient, dtype=np.float64).reshape(-1, 4)
    active = np.isin(status, REFINABLE).astype(np.uint8)
    params, iterations, zncc, outcome = (refine_points or core.refine_points)(
        ref, spline, np.ascontiguousarray(centres, np.float64), seeds, active, settings)
    done = outcome == int(core.RefineOutcome.converged)
    u[done] = params[done, :2]
    status[done] = int(core.Status.ok)
    status[(active == 1) & ~done] = int(core.Status.refine_failed)
    grad = params[:, 2:6].reshape(-1, 2, 2).copy()
    grad[active == 0] = 0.0
    return grad, iterations, zncc, params


def warn_if_refinement_struggles(iterations: np.ndarray, status: np.ndarray) -> bool:
    """Warn (RefinementWarning) when IC-GN needed a median of 10 or more iterations: the mark of
    images whose noise dominates their texture gradients, where ``prefilter`` helps (DIC Challenge
    Sample 2: median 25 raw, 5 with prefilter=1). Failures alone are not the sign (holes, edges and
    decorrelated regions fail too, and a blur does not help there)."""
    refined = iterations > 0
    if not refined.any():
        return False
    slow = float(np.median(iterations[refined]))
    if slow < 10:
        return False
    failed = float(np.mean(status[refined] == int(core.Status.refine_failed)))
    warnings.warn(f"IC-GN needed a median {slow:.0f} iterations ({100 * failed:.0f} % of the points failed): the "
                  "images look noisy for their texture; try prefilter=1.0 (a Gaussian blur of both images)",
                  RefinementWarning, stacklevel=3)
    return True
