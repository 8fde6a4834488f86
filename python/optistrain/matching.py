"""Two-image matching (method.md §2-§5): CSM integer search, Gaussian sub-pixel fit, vector
post-processing. The computation is in the C++ core; this module validates, sets defaults and
assembles the :class:`~optistrain.Field`."""

from __future__ import annotations

import warnings

import numpy as np

from . import _core
from .field import Field
from .filters import replace_outliers_arrays
from .grid import block_grid, default_block, inside_roi
from .images import as_pair, as_roi, brightness_map, float32_scale, prefilter as gaussian_prefilter

SUBPIXEL = {
    "gaussian": _core.Subpixel.gaussian_lm,
    "gaussian_3point": _core.Subpixel.gaussian_3point,
    "none": _core.Subpixel.none,
}
OUTLIERS = ("rms", "median", None)
STRATEGIES = ("full", "propagate")
REFINE = (None, "icgn")
SHAPES = {"affine": _core.RefineShape.affine, "quadratic": _core.RefineShape.quadratic}
# CSM statuses from which IC-GN starts: a converged fit, or a failed one (its 3-point estimate).
_REFINABLE = (int(_core.Status.ok), int(_core.Status.fit_failed))


def _positive_int(name: str, value, minimum: int = 1, maximum: int = 2**31 - 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if value > maximum:  # the core's ints are 32-bit; callers pass tighter limits (block <= image side)
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return int(value)


def _finite(name: str, value, minimum: float | None = None) -> float:
    value = float(value)
    if not np.isfinite(value) or (minimum is not None and value < minimum):
        raise ValueError(f"{name} must be a finite number" + (f" >= {minimum}" if minimum is not None else "")
                         + f", got {value}")
    return value


def _threads(threads) -> int:
    return 0 if threads is None else _positive_int("threads", threads)


def default_min_std(ref: np.ndarray) -> float:
    """Texture threshold: 0.3 % of the reference image's grey-level range (0.77 levels for 8-bit)."""
    lo, hi = np.percentile(ref[::4, ::4], [0.5, 99.5])  # a subsample is plenty for a range
    return 0.003 * float(hi - lo)


def _settings(ref, block, search, k, subpixel, fit_window, shift_iterations, min_std, min_score,
              threads) -> _core.MatchSettings:
    s = _core.MatchSettings()
    s.block = _positive_int("block", block, 3)
    s.search = _positive_int("search", search, 0)
    s.k = _finite("k", k, 0.0)
    if subpixel not in SUBPIXEL:
        raise ValueError(f"subpixel must be one of {sorted(SUBPIXEL)}, got {subpixel!r}")
    s.subpixel = SUBPIXEL[subpixel]
    if fit_window not in (3, 5):
        raise ValueError(f"fit_window must be 3 or 5, got {fit_window!r}")
    s.fit_window = int(fit_window)
    s.shift_iterations = _positive_int("shift_iterations", shift_iterations, 0)
    s.min_std = default_min_std(ref) if min_std is None else _finite("min_std", min_std, 0.0)
    s.min_score = _finite("min_score", min_score)
    s.threads = _threads(threads)
    return s


def refine_settings(block: int, shape: str = "affine", tolerance: float = 1e-3, max_iterations: int = 50,
                    min_std: float = 0.0, min_zncc: float = 0.5, max_shift: float = 1.0,
                    threads: int | None = None) -> _core.RefineSettings:
    """Validated settings of the IC-GN refinement (see :func:`match` for their meaning)."""
    if shape not in SHAPES:
        raise ValueError(f"shape must be one of {sorted(SHAPES)}, got {shape!r}")
    s = _core.RefineSettings()
    s.block = _positive_int("block", block, 3)
    s.shape = SHAPES[shape]
    s.tolerance = _finite("refine_tolerance", tolerance, 0.0)
    if s.tolerance < 1e-6:
        # the affine kernel samples the B-spline taps in single precision: updates below ~1e-7 px
        # are rounding, so a tighter tolerance would only run into the iteration cap
        raise ValueError(f"refine_tolerance must be >= 1e-6 px, got {tolerance!r}")
    s.max_iterations = _positive_int("max_iterations", max_iterations)
    s.min_std = _finite("min_std", min_std, 0.0)
    s.min_zncc = _finite("min_zncc", min_zncc)
    s.max_shift = _finite("max_shift", max_shift, 0.0)
    s.threads = _threads(threads)
    return s


def refine_icgn(ref: np.ndarray, cur, centres: np.ndarray, u: np.ndarray, status: np.ndarray,
                settings: _core.RefineSettings, gradient: np.ndarray | None = None):
    """IC-GN refinement of CSM matches, in place on `u` and `status`.

    Parameters
    ----------
    ref : (H, W) float32
        Reference image.
    cur : (H, W) float32 or _core.BSplineImage
        Current image, or its B-spline coefficients when already prepared.
    centres : (n, 2) float64
        Subset centres (x, y) in `ref`, pixels.
    u : (n, 2) float64
        Seed displacements, pixels; overwritten with the refined ones where refinement converged.
    status : (n,) uint8
        CSM statuses; points with ``ok`` or ``fit_failed`` are refined and end ``ok`` (converged)
        or ``refine_failed`` (their CSM estimate is kept).
    settings : _core.RefineSettings
    gradient : (n, 2, 2) float64, optional
        Seed displacement gradients (e.g. the previous frame's); default zero.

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
    spline = cur if isinstance(cur, _core.BSplineImage) else _core.BSplineImage(cur, settings.threads)
    seeds = np.zeros((len(centres), 12))
    seeds[:, :2] = u
    if gradient is not None:
        seeds[:, 2:6] = np.asarray(gradient, dtype=np.float64).reshape(-1, 4)
    active = np.isin(status, _REFINABLE).astype(np.uint8)
    params, iterations, zncc, outcome = _core.refine_points(ref, spline, np.ascontiguousarray(centres, np.float64),
                                                            seeds, active, settings)
    done = outcome == int(_core.RefineOutcome.converged)
    u[done] = params[done, :2]
    status[done] = int(_core.Status.ok)
    status[(active == 1) & ~done] = int(_core.Status.refine_failed)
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
    failed = float(np.mean(status[refined] == int(_core.Status.refine_failed)))
    warnings.warn(f"IC-GN needed a median {slow:.0f} iterations ({100 * failed:.0f} % of the points failed): the "
                  "images look noisy for their texture; try prefilter=1.0 (a Gaussian blur of both images)",
                  RefinementWarning, stacklevel=3)
    return True


class RefinementWarning(UserWarning):
    """IC-GN refinement struggled on these images (see :func:`warn_if_refinement_struggles`)."""


def match(ref, cur, block: int | None = None, step: int | None = None, search: int = 16, *,
          k: float = 0.2, subpixel: str = "gaussian", fit_window: int = 3, shift_iterations: int = 2,
          strategy: str = "full", roi=None, normalize: bool = True, search_centres=None,
          outliers: str | None = "rms", outlier_factor: float = 0.5, outlier_floor: float = 1.0, median_threshold: float = 2.0, median_eps: float = 0.1,
          smooth: float = 0.5, min_std: float | None = None, min_score: float = 0.5,
          seeds: int = 9, local_search: int = 2, collapse: float = 0.75,
          refine: str | None = None, shape: str = "affine", refine_tolerance: float = 1e-3,
          max_iterations: int = 50, min_zncc: float = 0.5, prefilter: float = 0.0,
          threads: int | None = None, calibration=None) -> Field:
    """Measure the displacement field between two images by block matching.

    Blocks of ``block`` x ``block`` pixels on a grid of spacing ``step`` in `ref` are searched for in
    `cur` over every integer displacement within ``±search`` pixels, scored with the combined
    similarity metric CSM = R / (1 + k NMSE); the integer peak is refined by a 2-D Gaussian
    Levenberg-Marquardt fit; anomalous vectors are replaced and the field is smoothed
    (``../shared/docs/method.md`` §2-§5).

    Parameters
    ----------
    ref, cur : (H, W) ndarray
        Reference and current images: uint8, uint16, float32 or float64, same shape.
    block : int, optional
        Block side, pixels. Default by image size: 16 (<= 1 Mpx), 32 (<= 5 Mpx), 64 above.
    step : int, optional
        Grid spacing, pixels. Default ``block // 2``.
    search : int
        Half-width of the integer search window, pixels: displacements ``-search..search`` around
        each point's search centre.
    k : float
        CSM weight of the NMSE term; 0 gives plain zero-normalised correlation.
    subpixel : {"gaussian", "gaussian_3point", "none"}
        Sub-pixel estimator: the paper's 2-D Gaussian LM fit, the closed-form separable 3-point
        Gaussian, or the integer peak only.
    fit_window : {3, 5}
        Side of the CSM neighbourhood the Gaussian is fitted to.
    shift_iterations : int
        Image-shift refinement after the fit: the current block is resampled (Keys bicubic) at
        the estimated sub-pixel position and the 3x3 CSM Gaussian fit repeated on the residual, at
        most this many times (stopping when the correction is below 0.001 px). The Gaussian fit is
        most accurate near zero offset, so this removes most of its peak-locking bias. 0 gives the
        paper's method exactly.
    strategy : {"full", "propagate"}
        ``"full"`` searches the whole window at every point. ``"propagate"`` does that at a few
        seeds only, then searches each point within ``±local_search`` of its best-scoring matched
        neighbour's displacement, with a full search where the score collapses (below ``collapse``
        times the neighbour's). Much faster; the same result wherever the field is continuous.
    roi : (H, W) bool ndarray, optional
        Region of interest: only blocks whose centre pixel is in it are measured; the others get
        status ``outside``.
    normalize : bool
        Map `cur`'s grey levels linearly onto `ref`'s (same global mean and standard deviation,
        over `roi` if given) before matching, so that a lighting change does not bias the NMSE
        term of the CSM. R, and so CSM for identical lighting, is unaffected.
    search_centres : (n, 2) array_like, optional
        Per-point integer displacement (pixels) each search window is centred on (a prediction);
        rounded to integers. Default zero. Only with ``strategy="full"``.
    outliers : {"rms", "median", None}
        Anomalous-vector replacement: the paper's neighbour-RMS test (``outlier_factor``,
        ``outlier_floor`` px), the normalised median test (``median_threshold``, ``median_eps``
        px), or none. See :func:`optistrain.filters.replace_outliers` for the exact rules.
    smooth : float
        Standard deviation of the Gaussian smoothing of the field, in grid units; 0 turns it off.
    min_std : float, optional
        Blocks whose grey-level standard deviation is at most this are ``low_texture``.
        Default 0.3 % of the reference image's grey-level range.
    min_score : float
        Peaks with CSM below this are ``low_score``.
    seeds, local_search, collapse
        Settings of ``strategy="propagate"``.
    refine : {None, "icgn"}
        ``None``: the paper's method (CSM + Gaussian fit). ``"icgn"``: each point's CSM estimate
        (status ``ok`` or ``fit_failed``) seeds an inverse-compositional Gauss-Newton refinement on
        the zero-normalised SSD (insensitive to brightness gain and offset) with a shape function,
        the current image sampled by cubic B-spline interpolation. Converged points become ``ok``;
        points whose refinement diverges, leaves the image or loses texture keep their CSM estimate
        and are flagged ``refine_failed``. The image-shift refinement (``shift_iterations``) is not
        used then. Outlier replacement and smoothing apply afterwards as usual; use
        ``outliers=None, smooth=0`` for raw pointwise values.
    shape : {"affine", "quadratic"}
        IC-GN shape function: first order (6 parameters) or second order (12).
    refine_tolerance : float
        Convergence threshold on the norm of the parameter update, pixels (displacement change plus
        gradient change times the half subset size); at least 1e-6.
    max_iterations : int
        IC-GN iteration cap; a point not converged by then is ``refine_failed``.
    min_zncc : float
        Refined subsets whose ZNCC ends below this are ``refine_failed``.
    prefilter : float
        Standard deviation (pixels) of a Gaussian blur applied to both images before matching
        (after undistortion); 0 (default) leaves them as they are. Worth 0.5-1.5 px on very noisy
        images (see :func:`optistrain.images.prefilter`); it costs nothing in accuracy on clean
        speckle but does not help there either.
    threads : int, optional
        OpenMP threads (default: all). Results do not depend on it.

    calibration : optistrain.Calibration, optional
        Both images are undistorted with it before matching (method.md §1 step 3). Points and
        displacements stay in pixels of the undistorted image; ``calibration.to_mm(field)`` maps
        them onto the specimen plane. Its description is stored in ``settings["calibration"]``.

    Returns
    -------
    Field
        Points, displacements (pixels), CSM scores and status codes; with ``refine="icgn"`` also
        the displacement gradient (n, 2, 2), IC-GN iterations and ZNCC per point.
    """
    grey_scale = float32_scale(ref, cur)  # 1.0 unless float64 grey levels exceed float32's range
    ref, cur = as_pair(ref, cur, grey_scale)
    if calibration is not None:
        ref, cur = as_pair(calibration.undistort(ref), calibration.undistort(cur))
    ref, cur = gaussian_prefilter(ref, prefilter), gaussian_prefilter(cur, prefilter)
    if min_std is not None:
        min_std = _finite("min_std", min_std, 0.0) * grey_scale
    block = default_block(ref.shape) if block is None else _positive_int("block", block, 3)
    step = max(1, block // 2) if step is None else _positive_int("step", step)
    settings = _settings(ref, block, search, k, subpixel, fit_window, shift_iterations, min_std, min_score,
                         threads)
    if refine not in REFINE:
        raise ValueError(f"refine must be one of {REFINE}, got {refine!r}")
    if refine is None and shape != "affine":
        raise ValueError(f"shape={shape!r} only applies with refine='icgn'")
    if refine is not None:
        rsettings = refine_settings(block, shape, refine_tolerance, max_iterations, settings.min_std, min_zncc,
                                    threads=threads)
        settings.shift_iterations = 0  # IC-GN supersedes the image-shift refinement
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if outliers not in OUTLIERS:
        raise ValueError(f"outliers must be one of {OUTLIERS}, got {outliers!r}")
    smooth = _finite("smooth", smooth, 0.0)
    roi = as_roi(roi, ref.shape)
    if normalize:
        settings.gain, settings.offset = brightness_map(ref, cur, roi)

    centres, grid_shape = block_grid(ref.shape, block, step)
    active = inside_roi(centres, roi)
    if strategy == "full" and search_centres is None:
        x0, y0 = (int(round(v - (block - 1) / 2)) for v in centres[0])
        u, score, status = _core.match_grid(ref, cur, x0, y0, step, *grid_shape, active, settings)
    elif strategy == "full":
        if search_centres is not None:
            search_centres = np.asarray(search_centres, dtype=np.float64)
            limit = max(ref.shape)  # a window centred farther than the image size finds nothing
            if (search_centres.shape != centres.shape or not np.isfinite(search_centres).all()
                    or np.abs(search_centres).max(initial=0.0) > limit):
                raise ValueError(f"search_centres must be a finite ({len(centres)}, 2) array with |values| <= "
                                 f"{limit} px (the image size)")
            search_centres = np.ascontiguousarray(np.rint(search_centres), dtype=np.int32)
        u, score, status = _core.match_points(ref, cur, centres, search_centres, active, settings)
    else:
        if search_centres is not None:
            raise ValueError('search_centres is only used with strategy="full"')
        prop = _core.PropagationSettings()
        prop.seeds = _positive_int("seeds", seeds)
        prop.local_search = _positive_int("local_search", local_search)
        prop.collapse = _finite("collapse", collapse, 0.0)
        u, score, status, _ = _core.match_propagate(ref, cur, centres, *grid_shape, active, settings, prop)

    extra = {}
    if refine is not None:
        grad, iterations, zncc, _ = refine_icgn(ref, cur, centres, u, status, rsettings)
        extra = dict(gradient=grad, iterations=iterations, zncc=zncc)
        if prefilter == 0:
            warn_if_refinement_struggles(iterations, status)

    if outliers is not None:
        replace_outliers_arrays(u, status, grid_shape, outliers, factor=outlier_factor, floor=outlier_floor,
                                threshold=median_threshold, eps=median_eps)
    _core.gaussian_smooth(u, status, *grid_shape, smooth)

    record = dict(block=block, step=step, search=int(search), k=float(k), subpixel=subpixel,
                  fit_window=int(fit_window), shift_iterations=int(shift_iterations), normalize=bool(normalize),
                  strategy=strategy, outliers=outliers, smooth=smooth, min_std=settings.min_std / grey_scale, min_score=float(min_score), roi=roi is not None, refine=refine,
                  prefilter=float(prefilter), calibration=None if calibration is None else calibration.to_dict())
    if refine is not None:
        record.update(shape=shape, refine_tolerance=rsettings.tolerance, max_iterations=rsettings.max_iterations,
                      min_zncc=rsettings.min_zncc)
    return Field(points=centres, u=u, score=score, status=status, grid_shape=grid_shape, settings=record, **extra)


def similarity_map(ref, cur, point, block: int = 32, search: int = 8, *, k: float = 0.2) -> np.ndarray:
    """CSM of one reference block for every integer displacement of a square window.

    Parameters
    ----------
    ref, cur : (H, W) ndarray
        Reference and current images (as for :func:`match`).
    point : (x, y)
        Block centre in `ref`, pixels; rounded to the nearest block lattice position
        (top-left pixel ``round(x - (block - 1) / 2)``).
    block : int
        Block side, pixels.
    search : int
        Half-width of the window: displacements ``-search..search``.
    k : float
        CSM weight of the NMSE term.

    Returns
    -------
    (2 search + 1, 2 search + 1) float64
        ``s[dy + search, dx + search]`` = CSM at displacement (dx, dy). Candidates whose block leaves
        `cur` are NaN (they have no value); a textureless or outside reference block raises.
    """
    ref, cur = as_pair(ref, cur)
    block = _positive_int("block", block, 3, maximum=min(ref.shape))
    # the map has (2 search + 1)^2 entries; beyond the image size they would all be NaN
    search = _positive_int("search", search, 0, maximum=max(ref.shape))
    x, y = (float(v) for v in point)
    x0 = int(np.floor(x - (block - 1) / 2 + 0.5))
    y0 = int(np.floor(y - (block - 1) / 2 + 0.5))
    values, (dx0, dx1, dy0, dy1), status = _core.csm_surface(ref, cur, x0, y0, block, -search, search,
                                                             -search, search, _finite("k", k, 0.0), 0.0)
    if status == int(_core.Status.outside):
        raise ValueError(f"block of {block} px at {tuple(point)} is outside the images, "
                         f"or none of its candidates is inside {cur.shape}")
    if status == int(_core.Status.low_texture):
        raise ValueError(f"block at {tuple(point)} has no texture (zero variance): CSM is undefined")
    out = np.full((2 * search + 1, 2 * search + 1), np.nan)
    out[dy0 + search:dy1 + search + 1, dx0 + search:dx1 + search + 1] = values
    return out
