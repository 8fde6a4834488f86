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

With ``PointRequest.only_start`` the points are tried from their starts only (the recovery of
refused points, :mod:`optistrain.analysis.tracking.retry`): the same IC-GN and CSM test, without a
search window to stay in, and nothing else; a point not kept is ``refine_failed``.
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
    only_start : bool
        Try the points from `start` only (IC-GN needed; module docstring): no search, no window to
        stay in; rows with a NaN start, or not `active`, are not measured.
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
    only_start: bool = False


@dataclass
class PointResult:
    """Per-point results: displacement since the base (px), CSM score, status, and with IC-GN the
    gradient since the base and whether each point converged; `refine_seconds`: the wall time of
    the IC-GN part (0 without it; where it was measured, e.g. not a cluster's joined tiles);
    `started`: how many points kept the result from their ``start`` (no search); `zncc`: with
    ``only_start``, each point's final IC-GN ZNCC (0 where not tried)."""

    d: np.ndarray
    score: np.ndarray
    status: np.ndarray
    gradient: np.ndarray | None = None
    refined: np.ndarray | None = None
    refine_seconds: float = 0.0
    started: int = 0
    zncc: np.ndarray | None = None


def measure_points(base_image: np.ndarray, image: np.ndarray, request: PointRequest,
                   match_settings: core.MatchSettings, refine_settings: core.RefineSettings | None,
                   spline: core.BSplineImage | None = None,
                   grey_map: tuple[float, float] | None = None) -> PointResult:
    """Match every point of `request` against `base_image` in `image` (float32 images), each
    independently of the others.

    `match_settings` carries the frame's texture threshold and, without ``request.normalize``,
    its brightness map (gain, offset; with it they are computed here, on a copy); `refine_settings`
    (None: no IC-GN) its texture threshold. `spline` is `image`'s B-spline when already prepared,
    `grey_map` the brightness map of these two images over ``request.roi`` when already computed.
    """
    if request.normalize:
        gain, offset = brightness_map(base_image, image, request.roi) if grey_map is None else grey_map
        match_settings = struct_copy(match_settings, gain=gain, offset=offset)
    if request.only_start:
        return _only_start(base_image, image, spline, request, match_settings, refine_settings)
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
        direct, direct_seconds, _ = _from_start(base_image, image, spline, request, np.flatnonzero(started),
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
    (px), CSM scores, gradients), the IC-GN wall seconds, the final ZNCC of each of `idx`). Kept:
    converged, within ``search`` px of the search centre in each component (where
    ``request.search_centres`` is given), and the CSM at the nearest integer displacement a valid
    peak value (not low_score, outside or low_texture)."""
    centres = np.ascontiguousarray(request.centres[idx])
    d = np.array(request.start[idx], dtype=np.float64)
    status = np.full(len(idx), int(Status.ok), np.uint8)
    seed = None if request.seed_gradient is None else request.seed_gradient[idx]
    clock = time.perf_counter()
    gradient, _, zncc, _ = refine_icgn(base_image, spline, centres, d, status, refine_settings, gradient=seed)
    seconds = time.perf_counter() - clock
    converged = status == int(Status.ok)
    if request.search_centres is not None:
        converged &= (np.abs(d - request.search_centres[idx]) <= match_settings.search).all(axis=1)
    # The score a search would report: the CSM at the integer peak, here the one nearest the result
    # (the core's csm_at_points: that candidate alone, ok where it is a valid peak value).
    nearest = np.ascontiguousarray(np.rint(d), dtype=np.int32)
    score, peak = core.csm_at_points(base_image, image, centres, nearest, converged.astype(np.uint8), match_settings)
    kept = converged & (peak == int(Status.ok))
    return (idx[kept], d[kept], score[kept], gradient[kept]), seconds, zncc


def _only_start(base_image: np.ndarray, image: np.ndarray, spline: core.BSplineImage | None, request: PointRequest,
                match_settings: core.MatchSettings, refine_settings: core.RefineSettings) -> PointResult:
    """``request.only_start``: every active point with a start tried by :func:`_from_start` with no
    search window (a point whose block at its start, with the fit margin, touches a masked pixel of
    the frame is not tried: ``outside``); the others ``refine_failed`` at their start."""
    if refine_settings is None:
        raise ValueError("PointRequest.only_start needs IC-GN settings (it tries IC-GN from the starts)")
    n = len(request.centres)
    start = np.asarray(request.start, dtype=np.float64)
    tried = np.isfinite(start).all(axis=1)
    d = np.where(tried[:, None], start, 0.0)
    if request.active is not None:
        tried &= request.active.astype(bool)
    status = np.full(n, int(Status.refine_failed), np.uint8)
    if request.frame_mask is not None:
        hit = tried & blocks_touching(request.frame_mask, request.centres + np.rint(d), request.block,
                                      match_margin(match_settings.fit_window))
        status[hit], tried = int(Status.outside), tried & ~hit
    if tried.any():
        tried &= ~_cannot_score(base_image, image, request.centres, d, tried, match_settings, refine_settings)
    score = np.zeros(n)
    gradient = np.zeros((n, 2, 2)) if request.seed_gradient is None else np.array(request.seed_gradient, np.float64)
    zncc = np.zeros(n)
    idx = np.flatnonzero(tried)
    seconds = 0.0
    if idx.size:
        if spline is None:
            clock = time.perf_counter()
            spline = core.BSplineImage(image, refine_settings.threads)
            seconds += time.perf_counter() - clock
        unbounded = PointRequest(request.centres, None, None, request.seed_gradient, start=d)
        (kept, d_kept, score_kept, gradient_kept), direct_seconds, rho = _from_start(
            base_image, image, spline, unbounded, idx, match_settings, refine_settings)
        seconds += direct_seconds
        zncc[idx] = rho
        d[kept], score[kept], status[kept], gradient[kept] = d_kept, score_kept, int(Status.ok), gradient_kept
    return PointResult(d, score, status, gradient, status == int(Status.ok), seconds, 0, zncc)


def _cannot_score(base_image: np.ndarray, image: np.ndarray, centres: np.ndarray, start: np.ndarray, tried: np.ndarray,
                  match_settings: core.MatchSettings, refine_settings: core.RefineSettings) -> np.ndarray:
    """(n,) bool: tried points whose IC-GN result could not pass :func:`_from_start`'s CSM test,
    known before IC-GN runs. IC-GN accepts no result farther than ``max_shift`` px from its start,
    so the result's nearest integer displacement lies within ``floor(max_shift) + 1`` px of the
    start's (each rounding moves by 0.5 px at most); where the CSM peak over that window is
    ``low_score`` (or the block ``low_texture``), so is the CSM there. Skipping those points
    (on a specimen's background, most of those tried) changes no result and saves their IC-GN."""
    reach = refine_settings.max_shift
    if not np.isfinite(reach) or reach > 8:   # no useful bound: try them all
        return np.zeros(len(centres), bool)
    window = int(np.floor(reach)) + 1
    nearest = np.ascontiguousarray(np.rint(start), dtype=np.int32)
    _, _, peak = core.match_points(base_image, image, np.ascontiguousarray(centres), nearest, tried.astype(np.uint8),
                                   struct_copy(match_settings, search=window))
    return tried & np.isin(peak, (int(Status.low_score), int(Status.low_texture)))
