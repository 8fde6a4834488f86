"""Two-image matching (method.md §2-§5): CSM integer search, Gaussian sub-pixel fit, optional
IC-GN refinement, vector post-processing. The computation is in the C++ core; this module resolves
the settings against the images, calls the core and assembles the :class:`~optistrain.Field`."""

from __future__ import annotations

import functools

import numpy as np

from ..data.field import Field
from ..native import core, match_struct, propagation_struct
from ..settings import SEARCH_PAIR, Settings, with_overrides
from ..settings.docs import options_section
from .capture import FAR_SEEDS, capture_radius, far_seed_fraction, texture_frequency
from .distributed.pair import match_in_tiles
from .distributed.pair_refine import refine_in_tiles
from .distributed.tiles import check_tiles
from .filters import replace_outliers_arrays, smooth_arrays, smooth_where_flat
from .grid import block_grid, default_block, inside_roi
from .images import as_pair, as_roi, brightness_map, float32_scale, prefilter as gaussian_prefilter, sample_stride
from .masks import blocks_touching, mask_of, match_margin, prepare_mask, usable_pixels
from .noise import AUTO_PREFILTER, AUTO_SMOOTH, noise_estimate
from .recovery import icgn_attempt, retry_from_neighbours, retry_smaller, smaller_block
from .shape_choice import raise_order_where_structured
from .refinement import refine_icgn, refine_struct_for, warn_if_refinement_struggles

__all__ = ["MATCH_SECTIONS", "default_min_std", "match", "match_settings", "similarity_map"]

# The options match() takes: its own sections and the thread count of the run section.
MATCH_SECTIONS = ("match", "refine")
MATCH_EXTRA = ("threads",)


def match_settings(settings: Settings | None, overrides: dict, where: str = "match") -> Settings:
    """`settings` (default: ``Settings.default()``) with keyword overrides, validated."""
    return with_overrides(settings, overrides, MATCH_SECTIONS, where, MATCH_EXTRA)


def default_min_std(ref: np.ndarray) -> float:
    """Texture threshold: 0.3 % of the reference image's grey-level range (0.77 levels for 8-bit)."""
    k = sample_stride(ref.shape, minimum=4)  # a subsample is plenty for a range (images.sample_stride)
    lo, hi = np.percentile(ref[::k, ::k], [0.5, 99.5])
    return 0.003 * float(hi - lo)


def resolved_geometry(shape: tuple[int, int], s: Settings, default_search: int) -> tuple[int, int, int]:
    """Block, step and search (px) of `s` for images of `shape`: the ``None`` defaults resolved."""
    m = s.match
    block = default_block(shape) if m.block is None else m.block
    step = max(1, block // 2) if m.step is None else m.step
    search = default_search if m.search is None else m.search
    if block > min(shape):
        raise ValueError(f"block ({block} px) does not fit in the images ({shape[1]} x {shape[0]} px)")
    return block, step, search


def settings_record(s: Settings, block: int, step: int, search: int, min_std: float, roi: bool) -> dict:
    """The settings of a result as stored with it (results files, ``Field.settings``)."""
    m, r = s.match, s.refine
    record = dict(block=block, step=step, search=search, k=m.k, subpixel=m.subpixel, fit_window=m.fit_window,
                  shift_iterations=m.shift_iterations, normalize=m.normalize, strategy=m.strategy,
                  outliers=m.outliers, smooth=s.smooth_sigma(), min_std=min_std, min_score=m.min_score, roi=roi,
                  refine=r.refine, prefilter=m.prefilter)
    if r.refine is not None:
        record.update(shape=r.shape, refine_tolerance=r.refine_tolerance, max_iterations=r.max_iterations,
                      min_zncc=r.min_zncc)
    return record


def _checked_int(name: str, value, minimum: int) -> int:
    from_model = Settings.default().replace(**{name: value})[name]
    if from_model is None or from_model < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return from_model


def match(ref, cur, settings: Settings | None = None, *, roi=None, search_centres=None, calibration=None,
          client=None, tiles: int | None = None, **options) -> Field:
    """Measure the displacement field between two images by block matching.

    Blocks of ``block`` x ``block`` pixels on a grid of spacing ``step`` in `ref` are searched for in
    `cur` over every integer displacement within ``±search`` pixels, scored with the combined
    similarity metric CSM = R / (1 + k NMSE); the integer peak is refined by a 2-D Gaussian
    Levenberg-Marquardt fit (and, with ``refine="icgn"``, by IC-GN with a shape function);
    anomalous vectors are replaced and the field is smoothed (``../shared/docs/method.md`` §2-§5).

    Parameters
    ----------
    ref, cur : (H, W) ndarray
        Reference and current images: uint8, uint16, float32 or float64, same shape. Numpy masked
        arrays are honoured (:mod:`optistrain.analysis.masks`): a point whose block contains a
        masked pixel of `ref`, or whose search region in `cur` does, gets status ``outside``.
    settings : optistrain.Settings, optional
        All options at once, e.g. ``Settings.paper()`` (the paper's method exactly); default
        ``Settings.default()``. Options given by name below override it.
    roi : (H, W) bool ndarray, optional
        Region of interest: only blocks whose centre pixel is in it are measured; the others get
        status ``outside``.
    search_centres : (n, 2) array_like, optional
        Per-point integer displacement (pixels) each search window is centred on (a prediction);
        rounded to integers. Default zero. Only with ``strategy="full"``.
    calibration : optistrain.Calibration, optional
        Both images are undistorted with it before matching (method.md §1 step 3). Points and
        displacements stay in pixels of the undistorted image; ``calibration.to_mm(field)`` maps
        them onto the specimen plane. Its description is stored in ``settings["calibration"]``.
    client : distributed.Client, optional
        Run the CSM full search and the IC-GN refinement on this Dask cluster, in `tiles`
        rectangles of the point grid, each task given crops of the images covering its blocks
        and search windows (for pairs of 100 Mpx and more;
        :mod:`optistrain.analysis.distributed.pair`, :mod:`~optistrain.analysis.distributed.pair_refine`:
        IC-GN gets crops of the current image's B-spline coefficients, prepared here once). The
        result is the same as without it, bit for bit. The rest runs here: prefilter,
        undistortion, brightness map, outliers, smoothing. Not with ``strategy="propagate"``,
        whose waves of matches cross any tiling (ValueError).
    tiles : int, optional
        Tiles with `client` (default: 4 per worker thread).
    **options
        Any option of the ``match`` and ``refine`` sections of the settings model, and ``threads``
        (listed under Other Parameters).

    Returns
    -------
    Field
        Points, displacements (pixels), CSM scores and status codes; with ``refine="icgn"`` also
        the displacement gradient (n, 2, 2), IC-GN iterations and ZNCC per point.

    Notes
    -----
    ``strategy="propagate"`` searches the whole window at a few seeds only, then each point within
    ``±local_search`` of its best-scoring matched neighbour's displacement, with a full search
    where the score collapses (below ``collapse`` times the neighbour's): much faster, the same
    result wherever the field is continuous. In the CSM mode (``refine=None`` with
    ``shift_iterations`` > 0) a point is first tried with no integer search at all: its first
    image-shift step is taken at the displacement extrapolated from its neighbour (and the one
    beyond), kept where the resampled block's 3 x 3 CSM peaks at the centre and the score holds;
    the results agree with the full search's to the noise (not bit for bit), and the score of such
    a point is the CSM at its last resampled position.

    With ``refine="icgn"`` each point's CSM estimate (status ``ok`` or ``fit_failed``) seeds an
    inverse-compositional Gauss-Newton refinement on the zero-normalised SSD (insensitive to
    brightness gain and offset), the current image sampled by cubic B-spline interpolation.
    Converged points become ``ok``; points whose refinement diverges, leaves the image or loses
    texture keep their CSM estimate and are flagged ``refine_failed``. The image-shift refinement
    (``shift_iterations``) is not used then. Outlier replacement and smoothing apply afterwards as
    usual; use ``outliers=None, smooth=0`` for raw pointwise values. The outlier rules are those of
    :func:`optistrain.filters.replace_outliers`; ``prefilter`` is
    :func:`optistrain.analysis.images.prefilter`.
    """
    s = match_settings(settings, options).for_entry("match")
    geometry = dict(roi=roi, search_centres=search_centres, calibration=calibration, client=client, tiles=tiles)
    if s.match.prefilter is not None:
        return _match(ref, cur, s, **geometry)[0]
    # prefilter = None: match unfiltered, measure the noise from IC-GN's ZNCC, and match again
    # with the prefilter where the noise dominates the speckle's gradients (analysis/noise.py) or
    # where IC-GN moved its seeds beyond what the texture lets it do reliably (analysis/capture.py).
    field, noise = _match(ref, cur, s.replace(prefilter=0.0), warn=False, **geometry)
    if noise is not None:
        diagnosis = dict(prefilter_auto=True, noise_sigma=noise.sigma, noise_ratio=noise.ratio,
                         noise_displacement=noise.displacement, capture=field.settings["capture"],
                         far_seeds=field.settings["far_seeds"])
        if noise.noisy or diagnosis["far_seeds"] > FAR_SEEDS:
            field = _match(ref, cur, s.replace(prefilter=AUTO_PREFILTER), warn=False, **geometry)[0]
        field.settings.update(diagnosis)   # the unfiltered pass's figures, which took the decision
    return field


def _match(ref, cur, s: Settings, *, roi, search_centres, calibration, client, tiles, warn: bool = True):
    """:func:`match` with a resolved prefilter: the Field, and the noise IC-GN measured (None
    without refinement). `warn`: the RefinementWarning of a struggling IC-GN without prefilter
    (not when the prefilter is chosen automatically: that choice answers it)."""
    m, threads = s.match, s.run.threads
    masks = (mask_of(ref), mask_of(cur))
    check_tiles(tiles, client)
    if client is not None and m.strategy != "full":
        raise ValueError('strategy="propagate" cannot run on a cluster: its waves of matches cross any tiling of the '
                         'grid; use strategy="full" with client=, or leave client out')
    grey_scale = float32_scale(ref, cur)  # 1.0 unless float64 grey levels exceed float32's range
    ref, cur = as_pair(ref, cur, grey_scale, threads=threads)
    if calibration is not None:
        ref, cur = as_pair(calibration.undistort(ref), calibration.undistort(cur))
    ref, cur = gaussian_prefilter(ref, m.prefilter), gaussian_prefilter(cur, m.prefilter)
    ref_mask, cur_mask = (prepare_mask(mask, calibration, m.prefilter) for mask in masks)
    block, step, search = resolved_geometry(ref.shape, s, SEARCH_PAIR)
    min_std = default_min_std(ref) if m.min_std is None else m.min_std * grey_scale
    refining = s.refine.refine is not None
    cs = match_struct(m, block=block, search=search, min_std=min_std, threads=threads,
                      shift_iterations=0 if refining else None)  # IC-GN supersedes the image-shift refinement
    roi = as_roi(roi, ref.shape)
    if m.normalize:
        cs.gain, cs.offset = brightness_map(ref, cur, usable_pixels(roi, ref_mask, cur_mask))

    centres, grid_shape = block_grid(ref.shape, block, step)
    active = inside_roi(centres, roi)
    if ref_mask is not None:
        active = ((np.ones(len(centres), np.uint8) if active is None else active)
                  & ~blocks_touching(ref_mask, centres, block)).astype(np.uint8)
    if m.strategy == "full" and search_centres is not None:
        search_centres = np.asarray(search_centres, dtype=np.float64)
        limit = max(ref.shape)  # a window centred farther than the image size finds nothing
        if (search_centres.shape != centres.shape or not np.isfinite(search_centres).all()
                or np.abs(search_centres).max(initial=0.0) > limit):
            raise ValueError(f"search_centres must be a finite ({len(centres)}, 2) array with |values| <= "
                             f"{limit} px (the image size)")
        search_centres = np.ascontiguousarray(np.rint(search_centres), dtype=np.int32)
    if client is not None:
        u, score, status = match_in_tiles(client, ref, cur, centres, grid_shape, step, active, cs, search_centres,
                                          tiles=tiles)
    elif m.strategy == "full" and search_centres is None:
        x0, y0 = (int(round(v - (block - 1) / 2)) for v in centres[0])
        u, score, status = core.match_grid(ref, cur, x0, y0, step, *grid_shape, active, cs)
    elif m.strategy == "full":
        u, score, status = core.match_points(ref, cur, centres, search_centres, active, cs)
    else:
        if search_centres is not None:
            raise ValueError('search_centres is only used with strategy="full"')
        u, score, status, _ = core.match_propagate(ref, cur, centres, *grid_shape, active, cs,
                                                   propagation_struct(m))
    if cur_mask is not None:  # a candidate block in cur could hold masked pixels: no measurement
        around = centres if search_centres is None else centres + search_centres
        hit = blocks_touching(cur_mask, around, block, search + match_margin(m.fit_window))
        status[hit & (status != int(core.Status.outside))] = \
            int(core.Status.outside)

    extra, noise, recovered_small = {}, None, 0
    if refining:
        rs = refine_struct_for(s.refine, block, threads)
        rs.min_std = min_std
        spline = core.BSplineImage(cur, rs.threads)
        in_tiles = None if client is None else functools.partial(refine_in_tiles, client, grid_shape=grid_shape,
                                                                 tiles=tiles)
        seeds = u.copy()
        grad, iterations, zncc, _ = refine_icgn(ref, spline, centres, u, status, rs, refine_points=in_tiles)
        noise = noise_estimate(ref, centres, block, zncc, iterations > 0)
        capture = capture_radius(texture_frequency(ref, noise.sigma))
        far_seeds = far_seed_fraction(seeds, u, (iterations > 0) & (status == int(core.Status.ok)), capture)
        if s.refine.refine_retry:
            retry_from_neighbours(u, status, grad, grid_shape, icgn_attempt(ref, spline, centres, rs, in_tiles),
                                  dict(iterations=iterations, zncc=zncc))
        if s.refine.shape == "auto":
            raise_order_where_structured(ref, spline, centres, u, status, grad, iterations, zncc, rs, grid_shape,
                                         m.prefilter, refine_points=in_tiles)
        small = smaller_block(block)
        if s.refine.refine_retry and small is not None:   # after the shape choice: it refines full-size subsets
            srs = refine_struct_for(s.refine, small, threads)
            srs.min_std = min_std
            recovered_small = int(retry_smaller(u, status, grad, grid_shape,
                                                icgn_attempt(ref, spline, centres, srs, in_tiles),
                                                dict(iterations=iterations, zncc=zncc)).sum())
        extra = dict(gradient=grad, iterations=iterations, zncc=zncc)
        if m.prefilter == 0 and warn:
            warn_if_refinement_struggles(iterations, status)

    if m.outliers is not None:
        replace_outliers_arrays(u, status, grid_shape, m.outliers, factor=m.outlier_factor, floor=m.outlier_floor,
                                threshold=m.median_threshold, eps=m.median_eps)
    sigma = s.smooth_sigma() if m.smooth is not None or noise is None else noise.smooth_sigma()
    smooth_arrays(u, status, grid_shape, sigma, threads)
    smoothed_flat = None
    if m.smooth is None and noise is not None and sigma == 0:   # clean images: smooth where the field is flat
        smoothed_flat = smooth_where_flat(u, status, grid_shape, AUTO_SMOOTH, noise.flat_limit(), threads)

    record = settings_record(s, block, step, search, min_std / grey_scale, roi is not None)
    record["smooth"] = sigma
    if smoothed_flat is not None:
        record["smooth_flat"] = float(smoothed_flat.mean())   # fraction smoothed by AUTO_SMOOTH where flat
    record["calibration"] = None if calibration is None else calibration.to_dict()
    if refining:
        record["refine_retry"] = s.refine.refine_retry
        record["recovered_small"] = recovered_small   # points recovered with half-size subsets
        record["capture"] = capture       # px: IC-GN's reliable range on this texture (analysis/capture.py)
        record["far_seeds"] = far_seeds   # share of the subsets IC-GN moved beyond it
    field = Field(points=centres, u=u, score=score, status=status, grid_shape=grid_shape, settings=record, **extra)
    return field, noise


match.__doc__ += options_section(MATCH_SECTIONS, MATCH_EXTRA)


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
    block = _checked_int("block", block, 3)
    search = _checked_int("search", search, 0)
    if block > min(ref.shape):
        raise ValueError(f"block ({block} px) does not fit in the images ({ref.shape[1]} x {ref.shape[0]} px)")
    if search > max(ref.shape):  # the map has (2 search + 1)^2 entries; beyond the image size all NaN
        raise ValueError(f"search must be <= {max(ref.shape)} px (the image size), got {search}")
    try:
        x, y = (float(v) for v in point)
    except (TypeError, ValueError):
        raise TypeError(f"point must be two numbers (x, y) in pixels, got {point!r}") from None
    if not (abs(x) < 2**30 and abs(y) < 2**30):
        raise ValueError(f"point must be a finite (x, y) position in pixels, got {tuple(point)!r}")
    x0 = int(np.floor(x - (block - 1) / 2 + 0.5))
    y0 = int(np.floor(y - (block - 1) / 2 + 0.5))
    values, (dx0, dx1, dy0, dy1), status = core.csm_surface(ref, cur, x0, y0, block, -search, search,
                                                             -search, search, Settings.default().replace(k=k).match.k, 0.0)
    if status == int(core.Status.outside):
        raise ValueError(f"block of {block} px at {tuple(point)} is outside the images, "
                         f"or none of its candidates is inside {cur.shape}")
    if status == int(core.Status.low_texture):
        raise ValueError(f"block at {tuple(point)} has no texture (zero variance): CSM is undefined")
    out = np.full((2 * search + 1, 2 * search + 1), np.nan)
    out[dy0 + search:dy1 + search + 1, dx0 + search:dx1 + search + 1] = values
    return out
