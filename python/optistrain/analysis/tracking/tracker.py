"""The tracking loop's state machine (method.md §6): one call of :meth:`Tracker.step` per frame.

Frame t is matched against the current base image with every point's search window centred on
its predicted position; the result is post-processed (IC-GN, outliers, smoothing, lost points
filled from their neighbours, the sub-pixel base position carried), and the base-update policy
decides whether frame t becomes the next base. Everything the next frame depends on is in
:class:`TrackerState`, which :meth:`Tracker.restore` rebuilds exactly from a results file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...data.status import Status, is_valid
from ...data.track_result import Track, frame_quality
from ...native import core
from ...settings import Settings
from ..filters import replace_outliers_arrays, smooth_arrays
from ..images import brightness_map, grey_statistics
from ..masks import blocks_touching, match_margin, usable_pixels
from ..matching import default_min_std
from .fill import fill_lost, gradient_correction, grid_gradient, lattice
from .point_matching import PointRequest, measure_points
from .research import research
from .retry import retry_refused

__all__ = ["Tracker", "TrackerState"]


@dataclass
class TrackerState:
    """Everything the next frame depends on; rebuilt exactly from the results on resume."""

    base_index: int
    base_image: np.ndarray        # float32 (on a cluster: the workers' reference to it)
    base_u: np.ndarray            # (n, 2) total displacement of the points in the base frame
    centres: np.ndarray           # (n, 2) block-lattice centres in the base image
    frac: np.ndarray              # (n, 2) point position in the base - centre
    min_std: float
    base_quality: float | None    # quality of the first frame matched against this base
    u_prev: np.ndarray
    u_prev2: np.ndarray | None
    base_gradient: np.ndarray | None = None  # (n, 2, 2) total gradient of the base frame (IC-GN runs)
    gradient_prev: np.ndarray | None = None  # (n, 2, 2) total gradient of the previous frame
    status_prev: np.ndarray | None = None    # (n,) statuses of the previous frame (who may be widened)
    base_mask: np.ndarray | None = None      # (H, W) masked pixels of the base image (masked arrays)
    base_active: np.ndarray | None = None    # (n,) uint8 points measured against this base (None: all)
    matched: bool = False                    # the previous frame was matched against this base


def uses_csm_start(s) -> bool:
    """Whether the CSM alone (no IC-GN) can match from a sub-pixel start: it takes image-shift
    steps there, so not with ``shift_iterations = 0`` or ``subpixel = "none"`` (the paper's
    method searches every frame)."""
    return s.match.shift_iterations > 0 and s.match.subpixel != "none"


def base_quality(previous, base_index: int) -> float | None:
    """Matching quality of the first stored frame matched against `base_index` (None: none yet)."""
    later = np.flatnonzero((previous.base == base_index) & (np.arange(len(previous)) > base_index))
    if later.size == 0:
        return None
    t = int(later[0])
    return frame_quality(previous.score[t], previous.status[t])


class Tracker:
    """The tracking loop's state machine; one call of :meth:`step` per frame."""

    def __init__(self, points, grid_shape, active, settings: Settings, block: int, policy, px_scale: float,
                 core_settings: core.MatchSettings, roi, fraction_gradient: bool = True,
                 refine: core.RefineSettings | None = None, measure=measure_points, texture=default_min_std):
        self.points, self.grid_shape, self.active = points, grid_shape, active
        self.s, self.block, self.policy, self.px_scale = settings, block, policy, px_scale
        self.settings, self.roi = core_settings, roi
        self.refine = refine
        self.measure = measure  # the per-point work of a frame (measure_points, or a cluster's tiles)
        self.threads = 0 if settings.run.threads is None else settings.run.threads
        self.texture = texture  # a base image's default min_std (default_min_std, or computed on a worker)
        self.fraction_gradient = fraction_gradient
        self.active_u8 = None if active.all() else active.astype(np.uint8)
        self.state: TrackerState | None = None
        self._spline = None  # (image, its core.BSplineImage): the frame being matched, locally
        self._grey_map = None  # ((base, image, roi), their brightness map (gain, offset)), locally
        self._base_statistics = None  # (base, roi, grey_statistics(base, roi)), locally
        self.researched = 0  # points measured again by the re-search of lost points, all frames
        self.started = 0     # points that kept the match from their predicted start (no search), all frames
        self.recovered = 0   # refused points recovered by the IC-GN retries (refine_retry), all frames
        # Wall seconds of the last frame: CSM matching (with the re-search), IC-GN, and the rest of
        # step() (outliers, smoothing, filling, fraction, gradients, base decision, a new base's
        # texture threshold). On a cluster "match" is the wait for the tiles, IC-GN included.
        self.seconds = {"match": 0.0, "refine": 0.0, "post": 0.0}

    # -- base images --------------------------------------------------------------------------
    def set_base(self, index: int, image: np.ndarray, u: np.ndarray, u_prev2: np.ndarray | None,
                 base_quality: float | None = None, gradient: np.ndarray | None = None,
                 status: np.ndarray | None = None, mask: np.ndarray | None = None) -> None:
        block = self.block
        position = self.points + u
        centres = lattice(position, block)
        min_std = self.s.match.min_std
        active = self.active_u8
        if mask is not None:  # blocks of the base holding masked pixels are not matched against it
            active = (self.active & ~blocks_touching(mask, centres, block)).astype(np.uint8)
        self.state = TrackerState(base_index=index, base_image=image, base_u=u.copy(), centres=centres,
                            frac=position - centres,
                            min_std=self.texture(image) if min_std is None else float(min_std),
                            base_quality=base_quality, u_prev=u.copy(), u_prev2=u_prev2,
                            base_gradient=gradient, gradient_prev=gradient, status_prev=status, base_mask=mask,
                            base_active=active)

    def first_frame(self, image: np.ndarray, mask: np.ndarray | None = None):
        """Frame 0: its own base; statuses from matching it against itself, u = 0 exactly."""
        clock = time.perf_counter()
        self.seconds = {"match": 0.0, "refine": 0.0, "post": 0.0}
        n = len(self.points)
        zero = np.zeros((n, 2))
        self.set_base(0, image, zero, None, gradient=np.zeros((n, 2, 2)) if self.refine is not None else None,
                      mask=mask)
        self.settings.min_std = self.state.min_std
        self.settings.gain, self.settings.offset = 1.0, 0.0
        first = self._measure(image, image, PointRequest(self.state.centres, None, self.state.base_active),
                              self.settings, None)
        score, status = first.score, first.status
        status = np.where(np.isin(status, (int(Status.low_texture), int(Status.outside))), status,
                          np.uint8(Status.ok)).astype(np.uint8)
        self.state.status_prev = status
        self.seconds["post"] = time.perf_counter() - clock - self.seconds["match"]
        return zero, score, status, False, self.state.base_gradient

    def _measure(self, base_image, image, request, settings, refine):
        """``self.measure``, its time added to ``seconds`` (its IC-GN part under "refine"). Locally,
        the calls of one frame share its B-spline coefficients (made at the first call that refines:
        the first pass, the re-search and the retries all refine against the same image) and its
        brightness map (the same two images and roi give the same map)."""
        clock = time.perf_counter()
        if self.measure is measure_points:
            spline = None
            if refine is not None:
                if self._spline is None or self._spline[0] is not image:
                    self._spline = (image, core.BSplineImage(image, refine.threads))
                made = time.perf_counter() - clock
                self.seconds["refine"] += made
                clock += made
                spline = self._spline[1]
            grey_map = None
            if request.normalize:
                grey_map = self._brightness_map(base_image, image, request.roi)
            result = measure_points(base_image, image, request, settings, refine, spline=spline, grey_map=grey_map)
        else:
            result = self.measure(base_image, image, request, settings, refine)
        self.seconds["match"] += time.perf_counter() - clock - result.refine_seconds
        self.seconds["refine"] += result.refine_seconds
        return result

    def _brightness_map(self, base_image, image, roi) -> tuple[float, float]:
        """:func:`brightness_map` of a frame against its base, the base's statistics kept while it is
        the base and the frame's map while it is matched (the same arrays and roi, the same values)."""
        if self._base_statistics is None or self._base_statistics[0] is not base_image or \
                self._base_statistics[1] is not roi:
            self._base_statistics = (base_image, roi, grey_statistics(base_image, roi))
        if self._grey_map is None or any(a is not b for a, b in zip(self._grey_map[0], (base_image, image, roi))):
            self._grey_map = ((base_image, image, roi),
                              brightness_map(base_image, image, roi, ref_statistics=self._base_statistics[2]))
        return self._grey_map[1]

    def step(self, t: int, image: np.ndarray, mask: np.ndarray | None = None):
        """Match frame t (`mask`: its masked pixels, or None); returns (u, score, status, updated,
        gradient) and advances the state (gradient: the total IC-GN gradient, None without
        refinement). ``seconds`` then holds the frame's time split."""
        clock = time.perf_counter()
        self.seconds = {"match": 0.0, "refine": 0.0, "post": 0.0}
        self._spline = None
        out = self._step(t, image, mask)
        self._spline = None
        self.seconds["post"] = time.perf_counter() - clock - self.seconds["match"] - self.seconds["refine"]
        return out

    def _step(self, t: int, image: np.ndarray, mask: np.ndarray | None):
        st, m = self.state, self.s.match
        pred = st.u_prev.copy()
        if self.s.track.predict == "velocity" and st.u_prev2 is not None:
            pred += st.u_prev - st.u_prev2
        d_pred = pred - st.base_u
        search_centres = np.ascontiguousarray(np.rint(d_pred), dtype=np.int32)
        s = self.settings
        s.min_std = st.min_std
        s.gain, s.offset = 1.0, 0.0  # with normalize, measure maps the grey levels (it has both images)
        seed = None
        if self.refine is not None:
            self.refine.min_std = st.min_std
            seed = self.seed_gradient()
        request = PointRequest(st.centres, search_centres, st.base_active, seed, frame_mask=mask, block=self.block,
                               normalize=m.normalize, roi=usable_pixels(self.roi, st.base_mask, mask),
                               start=self.icgn_start(d_pred))
        result = self._measure(st.base_image, image, request, s, self.refine)
        self.started += result.started
        if self.s.track.research is not None:
            self.researched += research(self._measure, st.base_image, image, request, result, s, self.refine,
                                        grid_shape=self.grid_shape, d_pred=d_pred, mode=self.s.track.research,
                                        max_search=self.s.track.max_search, widen=is_valid(st.status_prev))
        if self.refine is not None and self.s.refine.refine_retry:
            self.recovered += retry_refused(self._measure, st.base_image, image, request, result, s, self.refine,
                                            self.grid_shape)
        d, score, status, grad_b, refined = result.d, result.score, result.status, result.gradient, result.refined
        if m.outliers is not None:
            replace_outliers_arrays(d, status, self.grid_shape, m.outliers, factor=m.outlier_factor,
                                    floor=m.outlier_floor, threshold=m.median_threshold, eps=m.median_eps)
        smooth_arrays(d, status, self.grid_shape, self.s.smooth_sigma(), self.threads)
        valid = is_valid(status)
        d[~valid] = d_pred[~valid]
        fill_lost(d, valid, self.grid_shape, self.threads)
        if self.fraction_gradient:
            d += gradient_correction(d, st.centres + st.frac, st.frac, self.grid_shape)
        u = st.base_u + d
        gradient = None
        if grad_b is not None:
            gradient = self.total_gradient(d, grad_b, refined & (status == int(Status.ok)))
        quality = frame_quality(score, status)
        if st.base_quality is None:
            st.base_quality = quality
        updated = self.decide(t, u, valid, quality)
        if updated:
            self.set_base(t, image, u, st.u_prev, gradient=gradient, status=status, mask=mask)
        else:
            st.u_prev2, st.u_prev = st.u_prev, u
            st.gradient_prev = gradient
            st.status_prev = status
            st.matched = True
        return u, score, status, updated, gradient

    def icgn_start(self, d_pred: np.ndarray) -> np.ndarray | None:
        """Sub-pixel starts (``icgn_start = "prediction"``): the predicted displacement since the
        base of the points valid (``ok``: refined with IC-GN) in the previous frame against the same
        base, NaN elsewhere; None (every point searched) on a base's first frame, with
        ``icgn_start = "search"``, or with the CSM alone and no image-shift steps (the paper's
        method: the integer search and its fit every frame). Stored results only, so a resumed run
        is identical."""
        st = self.state
        if self.s.track.icgn_start != "prediction" or not st.matched:
            return None
        if self.refine is None and not uses_csm_start(self.s):
            return None
        start = np.full_like(d_pred, np.nan)
        refined = st.status_prev == int(Status.ok)
        start[refined] = d_pred[refined]
        return start

    def total_gradient(self, d: np.ndarray, grad_b: np.ndarray, refined: np.ndarray) -> np.ndarray:
        """Total gradient since frame 0 from the gradient since the base: F = (I + G_b) F_base.

        Points not refined (or replaced afterwards) take the finite-difference gradient of the final
        displacement field since the base (zero on a grid of a single row or column)."""
        st = self.state
        rows, cols = self.grid_shape
        grad = grad_b.copy()
        if not refined.all():
            fd = (grid_gradient(d, st.centres + st.frac, self.grid_shape) if rows >= 2 and cols >= 2
                  else np.zeros_like(grad))
            grad[~refined] = fd[~refined]
        eye = np.eye(2)
        return (eye + grad) @ (eye + st.base_gradient) - eye

    def seed_gradient(self) -> np.ndarray:
        """IC-GN seed shapes: the previous frame's gradient since the same base,
        ``(I + G_prev)(I + G_base)^-1 - I`` from the stored total gradients (zero right after an
        update), so the seed depends on stored results only and a resumed run is identical."""
        st = self.state
        eye = np.eye(2)
        return (eye + st.gradient_prev) @ np.linalg.inv(eye + st.base_gradient) - eye

    def restore(self, previous: Track, base_index: int, base_image: np.ndarray,
                base_mask: np.ndarray | None = None) -> None:
        """Rebuild the tracker state after frame len(previous) - 1 from the stored results (and the
        base image with its mask, re-read from the frames)."""
        T = len(previous)
        u_b = previous.u[base_index]
        u_prev2_at_base = previous.u[base_index - 1] if base_index >= 1 else None
        g = previous.gradient
        if self.refine is not None and g is None:
            raise ValueError("the stored run has no IC-GN gradient to resume a refine='icgn' run from")
        self.set_base(base_index, base_image, u_b, u_prev2_at_base, base_quality(previous, base_index),
                      gradient=None if self.refine is None else g[base_index].copy(),
                      status=previous.status[T - 1].copy(), mask=base_mask)
        st = self.state
        if T - 1 > base_index:
            st.u_prev = previous.u[T - 1].copy()
            st.u_prev2 = previous.u[T - 2].copy()
            st.matched = True
            if self.refine is not None:
                st.gradient_prev = g[T - 1].copy()

    def decide(self, t: int, u: np.ndarray, valid: np.ndarray, quality: float) -> bool:
        """Whether frame t becomes the base of the frames after it (the base-update policy)."""
        st = self.state
        moved = np.linalg.norm(u - st.base_u, axis=1)[valid & self.active]
        largest = float(moved.max()) * self.px_scale if moved.size else None
        return bool(self.policy.update(t, st.base_index, largest, quality, st.base_quality))
