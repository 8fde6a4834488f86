"""The per-point work of one frame: every point matched against the base image independently of the
others (CSM search around its own search centre, Gaussian sub-pixel fit, optional IC-GN), so the
points can be split into tiles and measured anywhere (another thread, process or machine) with the
same result bit for bit. The tracker does everything that couples points (outliers, smoothing,
filling lost points, base-image decisions) around it.

Without IC-GN a point with a sub-pixel start (``PointRequest.start``) is matched by the core from it,
without the integer search (image-shift steps from the start, kept where the CSM peaks there and the
result stays inside the search window; else the search: ``PointMatcher::match_started``).

With IC-GN a point may instead start from a sub-pixel prediction (``PointRequest.start``, what
DICe and Ncorr do between frames): IC-GN runs directly from it, without the CSM search, and the
point keeps the result where IC-GN converged (which bounds the move from the start by the refine
settings' ``max_shift``, 1 px), the result lies within the search window around its search centre
and the CSM at the nearest integer displacement is a valid peak value (it is the point's score,
as after a search). Every other such point goes through the search and IC-GN as if it had no
start, so a start never loses a point that the search would have found.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...data.status import Status
from ...native import core, struct_copy
from ..images import brightness_map
from ..masks import blocks_touching, match_margin
from ..refinement import refine_icgn

__all__ = ["PointRequest", "PointResult", "measure_points"]


@dataclass
class PointRequest:
    """What one frame's per-point matching needs besides the two images (plain arrays and structs).

    centres : (n, 2) float64
        Block-lattice centres in the base image, px.
    search_centres : (n, 2) int32
        Integer displacement each point's search window is centred on, px.
    active : (n,) uint8 or None
        Points to measure (None: all).
    seed_gradient : (n, 2, 2) float64 or None
        IC-GN seed shapes (the previous frame's gradient since the same base); None without IC-GN.
    frame_mask : (H, W) bool or None
        Masked pixels of the current frame (a masked array): a point whose search region (block,
        window and fit margin) touches one is ``outside``, whatever window it is searched with.
    block : int
        Block side, px (needed with `frame_mask`).
    normalize : bool
        Map the image's grey levels onto the base's first (:func:`~optistrain.analysis.images.brightness_map`,
        over `roi`): computed where both images are, so a cluster worker computes it itself.
    roi : (H, W) bool ndarray or None
        Region of interest of the brightness map (None: the whole image).
    start : (n, 2) float64 or None
        The sub-pixel displacement (px) a point starts from, without the integer CSM search: with
        IC-GN, IC-GN starts there directly; without, the core's image-shift steps do. NaN rows (or
        None: all) take the search.
    """

    centres: np.ndarray
    search_centres: np.ndarray | None
    active: np.ndarray | None
    seed_gradient: np.ndarray | None = None
    frame_mask: np.ndarray | None = None
    block: int = 0
    normalize: bool = False
    roi: np.ndarray | None = None
    start: np.ndarray | None = None


@dataclass
class PointResult:
    """Per-point results: displacement since the base (px), CSM score, status, and with IC-GN the
    gradient since the base and whether each point converged; `refine_seconds`: the wall time of
    the IC-GN part (0 without it; where it was measured, e.g. not a cluster's joined tiles);
    `started`: how many points kept the result from their ``start`` (no search)."""

    d: np.ndarray
    score: np.ndarray
    status: np.ndarray
    gradient: np.ndarray | None = None
    refined: np.ndarray | None = None
    refine_seconds: float = 0.0
    started: int = 0


def measure_points(base_image: np.ndarray, image: np.ndarray, request: PointRequest,
                   match_settings: core.MatchSettings, refine_settings: core.RefineSettings | None,
                   spline: core.BSplineImage | None = None) -> PointResult:
    """Match every point of `request` against `base_image` in `image` (float32 images), each
    independently of the others.

    `match_settings` carries the frame's texture threshold and, without ``request.normalize``,
    its brightness map (gain, offset; with it they are computed here, on a copy); `refine_settings`
    (None: no IC-GN) its texture threshold. `spline` is `image`'s B-spline when already prepared.
    """
    if request.normalize:
        gain, offset = brightness_map(base_image, image, request.roi)
        match_settings = struct_copy(match_settings, gain=gain, offset=offset)
    hit = None
    if request.frame_mask is not None:  # a candidate block could hold masked pixels: no measurement
        around = request.centres if request.search_centres is None else request.centres + request.search_centres
        hit = blocks_touching(request.frame_mask, around, request.block,
                              match_settings.search + match_margin(match_settings.fit_window))
    started = None
    if refine_settings is not None and request.start is not None:
        started = np.isfinite(request.start).all(axis=1)
        if request.active is not None:
            started &= request.active.astype(bool)
        if hit is not None:
            started &= ~hit
        if not started.any():
            started = None
    refine_seconds = 0.0
    if started is not None:
        if spline is None:
            clock = time.perf_counter()
            spline = core.BSplineImage(image, refine_settings.threads)
            refine_seconds += time.perf_counter() - clock
        direct, direct_seconds = _from_start(base_image, image, spline, request, np.flatnonzero(started),
                                             match_settings, refine_settings)
        refine_seconds += direct_seconds
        kept, d_kept, score_kept, gradient_kept = direct
        started[:] = False
        started[kept] = True
        active = ~started if request.active is None else (request.active.astype(bool) & ~started)
        searched = active.astype(np.uint8)
    else:
        searched = request.active
    if refine_settings is None and request.start is not None:  # CSM from the starts (the core's match_started)
        d, score, status, from_start = core.match_points(base_image, image, request.centres, request.search_centres,
                                                         searched, match_settings,
                                                         np.ascontiguousarray(request.start, dtype=np.float64))
    else:
        d, score, status = core.match_points(base_image, image, request.centres, request.search_centres, searched,
                                             match_settings)
        from_start = None
    if hit is not None:
        status[hit & (status != int(Status.outside))] = int(Status.outside)
    if refine_settings is None:
        kept = 0 if from_start is None else int(np.count_nonzero(from_start.astype(bool) & (status == int(Status.ok))))
        return PointResult(d, score, status, started=kept)
    clock = time.perf_counter()
    gradient, _, _, _ = refine_icgn(base_image, image if spline is None else spline, request.centres, d, status,
                                    refine_settings, gradient=request.seed_gradient)
    refine_seconds += time.perf_counter() - clock
    if started is not None:
        d[kept], score[kept], status[kept], gradient[kept] = d_kept, score_kept, int(Status.ok), gradient_kept
    return PointResult(d, score, status, gradient, status == int(Status.ok), refine_seconds,
                       0 if started is None else int(started.sum()))


def _from_start(base_image: np.ndarray, image: np.ndarray, spline: core.BSplineImage, request: PointRequest,
                idx: np.ndarray, match_settings: core.MatchSettings, refine_settings: core.RefineSettings):
    """IC-GN of the points `idx` from ``request.start``; returns ((kept indices, their displacements
    (px), CSM scores, gradients), the IC-GN wall seconds). Kept: converged, within ``search`` px of
    the search centre in each component, and the CSM at the nearest integer displacement a valid
    peak value (not low_score, outside or low_texture)."""
    centres = np.ascontiguousarray(request.centres[idx])
    d = np.array(request.start[idx], dtype=np.float64)
    status = np.full(len(idx), int(Status.ok), np.uint8)
    seed = None if request.seed_gradient is None else request.seed_gradient[idx]
    clock = time.perf_counter()
    gradient, _, _, _ = refine_icgn(base_image, spline, centres, d, status, refine_settings, gradient=seed)
    seconds = time.perf_counter() - clock
    converged = status == int(Status.ok)
    if request.search_centres is not None:
        converged &= (np.abs(d - request.search_centres[idx]) <= match_settings.search).all(axis=1)
    # The score a search would report: the CSM at the integer peak, here the one nearest the result
    # (the core's csm_at_points: that candidate alone, ok where it is a valid peak value).
    nearest = np.ascontiguousarray(np.rint(d), dtype=np.int32)
    score, peak = core.csm_at_points(base_image, image, centres, nearest, converged.astype(np.uint8), match_settings)
    kept = converged & (peak == int(Status.ok))
    return (idx[kept], d[kept], score[kept], gradient[kept]), seconds
