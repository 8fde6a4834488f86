"""The per-point work of one frame: every point matched against the base image independently of the
others (CSM search around its own search centre, Gaussian sub-pixel fit, optional IC-GN), so the
points can be split into tiles and measured anywhere (another thread, process or machine) with the
same result bit for bit. The tracker does everything that couples points (outliers, smoothing,
filling lost points, base-image decisions) around it.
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
    """

    centres: np.ndarray
    search_centres: np.ndarray | None
    active: np.ndarray | None
    seed_gradient: np.ndarray | None = None
    frame_mask: np.ndarray | None = None
    block: int = 0
    normalize: bool = False
    roi: np.ndarray | None = None


@dataclass
class PointResult:
    """Per-point results: displacement since the base (px), CSM score, status, and with IC-GN the
    gradient since the base and whether each point converged; `refine_seconds`: the wall time of
    the IC-GN part (0 without it; where it was measured, e.g. not a cluster's joined tiles)."""

    d: np.ndarray
    score: np.ndarray
    status: np.ndarray
    gradient: np.ndarray | None = None
    refined: np.ndarray | None = None
    refine_seconds: float = 0.0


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
    d, score, status = core.match_points(base_image, image, request.centres, request.search_centres, request.active,
                                         match_settings)
    if request.frame_mask is not None:  # a candidate block could hold masked pixels: no measurement
        around = request.centres if request.search_centres is None else request.centres + request.search_centres
        hit = blocks_touching(request.frame_mask, around, request.block,
                              match_settings.search + match_margin(match_settings.fit_window))
        status[hit & (status != int(Status.outside))] = int(Status.outside)
    if refine_settings is None:
        return PointResult(d, score, status)
    clock = time.perf_counter()
    gradient, _, _, _ = refine_icgn(base_image, image if spline is None else spline, request.centres, d, status,
                                    refine_settings, gradient=request.seed_gradient)
    return PointResult(d, score, status, gradient, status == int(Status.ok), time.perf_counter() - clock)
