"""Lagrangian tracking through long sequences with base-image updates (method.md §6, the paper's
§3.3, eq. 7-9).

Each point of a block grid laid on frame 0 is followed through the sequence. Frame t is matched
against a *base* image (an earlier frame), with every point's search window centred on its
predicted position, so a small search range suffices for any total motion. When the base is
updated, blocks are re-extracted from the new base at the points' current positions, so the
accumulated error grows with the number of updates, not of frames.

Sub-pixel base positions ("carry the fraction")
-----------------------------------------------
The core matches blocks whose top-left pixel is an integer. On a base update each point's block is
taken at the integer block-lattice position C nearest to its current sub-pixel position P in the
new base, and the offset f = P - C (|f_x|, |f_y| <= 0.5 px) is remembered. The displacement d
measured for the block at C is moved to P to first order, d(P) = d(C) + grad(d) f, with grad(d)
(the displacement gradient *since the base*, with respect to base-image positions) estimated by
finite differences of d on the grid. No image is interpolated, so no interpolation bias enters.
Without the gradient term the error would be |grad(d)| |f| <= 0.5 px x (strain since the base);
with it what remains is second order plus the finite-difference noise (measured in
``bench/results/track.md``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field as dataclass_field

import numpy as np
from scipy import ndimage

from . import _core
from .field import Field
from .filters import replace_outliers_arrays
from .frames import FrameError, read_frames
from .grid import block_grid, default_block, inside_roi
from .images import as_image, as_roi, brightness_map, prefilter as gaussian_prefilter
from .matching import OUTLIERS, REFINE, _finite, _positive_int, _settings, default_min_std, refine_icgn, refine_settings
from .status import Status, is_valid

UPDATE_POLICIES = ("first", "previous", "every", "displacement", "auto")
PREDICTIONS = ("velocity", "previous")


@dataclass
class Track:
    """Displacements of material points followed through a sequence (Lagrangian).

    Attributes
    ----------
    points : (n, 2) float64
        Reference positions (x, y) of the points in frame 0, pixels (x = column, y = row, origin
        at the centre of the top-left pixel): the centres of a block grid.
    u : (T, n, 2) float64
        Total displacement (ux, uy) = position in frame t - position in frame 0, pixels; frame 0
        is zero. Never NaN: a point that is not valid in a frame holds the estimate predicted from
        its valid neighbours' motion and `status` says why it was lost.
    score : (T, n) float64
        CSM at the peak against the frame's base image (frame 0: against itself).
    status : (T, n) uint8
        :class:`optistrain.Status` codes.
    base : (T,) int64
        Index of the base image each frame was matched against.
    updated : (T,) bool
        True where the base moved to this frame after it was measured (it is the base of the
        next frame).
    names : list of str
        Frame names (file names, pages, video positions).
    timestamps : (T,) float64
        Frame times in seconds where the source has them (videos), else NaN.
    grid_shape : (rows, cols)
        Points reshape to this grid, row-major.
    image_shape : (rows, cols)
        Frame shape, pixels.
    active : (n,) bool
        Points inside the region of interest (all when no ROI was given).
    settings : dict
        The settings of the run (see :func:`track`).
    units : str
        Unit of `points` and `u`: "px".
    scale : float or None
        Millimetres per pixel when known (then ``u * scale`` is in mm).
    version : str
        optistrain version that computed it.
    complete : bool
        False for a run that stopped before the end of its sequence (interrupted, or an error).
    timing : dict
        Seconds spent reading frames, matching and writing the results file (this process only).
    gradient : (T, n, 2, 2) float64 or None
        With ``refine="icgn"``: the total displacement gradient since frame 0,
        ``[[dux/dX, dux/dY], [duy/dX, duy/dY]]`` with respect to frame-0 positions (dimensionless),
        composed from each frame's IC-GN shape function against its base and the base's own
        gradient (``F = (I + G_base->t) F_0->base``). Where a point was not refined in a frame
        (see `status`) it holds the finite-difference gradient of the final field there. ``None``
        without refinement. ``strain(track, method="shape")`` uses it.
    """

    points: np.ndarray
    u: np.ndarray
    score: np.ndarray
    status: np.ndarray
    base: np.ndarray
    updated: np.ndarray
    names: list
    timestamps: np.ndarray
    grid_shape: tuple[int, int]
    image_shape: tuple[int, int]
    active: np.ndarray
    settings: dict = dataclass_field(default_factory=dict)
    units: str = "px"
    scale: float | None = None
    version: str = ""
    complete: bool = True
    timing: dict = dataclass_field(default_factory=dict)
    gradient: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(T, n) bool: status ``ok`` or ``replaced``."""
        return is_valid(self.status)

    @property
    def positions(self) -> np.ndarray:
        """(T, n, 2) current positions points + u, pixels."""
        return self.points[None] + self.u

    def __len__(self) -> int:
        return len(self.u)

    def field(self, t: int) -> Field:
        """The displacement field of frame `t` (total displacement since frame 0)."""
        return Field(points=self.points, u=self.u[t], score=self.score[t], status=self.status[t],
                     grid_shape=self.grid_shape, settings=dict(self.settings), units=self.units,
                     gradient=None if self.gradient is None else self.gradient[t])

    def __repr__(self) -> str:
        rows, cols = self.grid_shape
        last = int(np.count_nonzero(self.valid[-1])) if len(self) else 0
        updates = int(np.count_nonzero(self.updated))
        return (f"Track({len(self)} frames, {rows}x{cols} points, {last}/{rows * cols} valid in the last frame, "
                f"{updates} base updates, units={self.units!r})")


# ---------------------------------------------------------------------------------------------
# Per-frame helpers
# ---------------------------------------------------------------------------------------------


def _lattice(positions: np.ndarray, block: int) -> np.ndarray:
    """Nearest block-lattice centres (top-left pixel integer) to sub-pixel block centres."""
    half = (block - 1) / 2.0
    return np.floor(positions - half + 0.5) + half


def _window_sums(values: np.ndarray, radius: int) -> np.ndarray:
    """Sum of `values` (rows, cols) over a (2 radius + 1)^2 window around each grid point."""
    return ndimage.uniform_filter(values, size=2 * radius + 1, mode="constant", cval=0.0) * (2 * radius + 1) ** 2


def fill_lost(d: np.ndarray, valid: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """Estimate the displacement of invalid grid points from their valid neighbours.

    Each invalid point gets the value at its own grid position of a plane (in grid coordinates)
    fitted by least squares to the valid points in the smallest window of half-width 2, 4, 8, ...
    grid steps that holds at least 3 of them spread in two directions (exact for an affine field,
    also when extrapolating at a border); their mean where they are all on a line. Valid points are
    unchanged; with no valid point at all, nothing changes.

    Parameters
    ----------
    d : (n, 2) float64
        Displacements on the grid, row-major; modified in place and returned.
    valid : (n,) bool
        Points whose value is measured.
    grid_shape : (rows, cols)
    """
    rows, cols = grid_shape
    todo = ~valid.reshape(rows, cols)
    if not todo.any() or not valid.any():
        return d
    w = valid.reshape(rows, cols).astype(np.float64)
    jj, ii = np.meshgrid(np.arange(cols, dtype=np.float64), np.arange(rows, dtype=np.float64))
    dg = d.reshape(rows, cols, 2)
    radius = 2
    while todo.any():
        s = _window_sums(w, radius)
        sel = todo & (s >= 1)
        if sel.any():
            sx, sy = _window_sums(w * jj, radius)[sel], _window_sums(w * ii, radius)[sel]
            sxx, syy = _window_sums(w * jj * jj, radius)[sel], _window_sums(w * ii * ii, radius)[sel]
            sxy = _window_sums(w * jj * ii, radius)[sel]
            n = s[sel]
            mx, my = sx / n, sy / n
            cxx, cyy, cxy = sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my
            det = cxx * cyy - cxy * cxy
            plane = (n >= 3) & (det > 0.05)
            x0, y0 = jj[sel], ii[sel]
            for c in range(2):
                v = dg[..., c] * w
                sd = _window_sums(v, radius)[sel]
                sxd, syd = _window_sums(v * jj, radius)[sel], _window_sums(v * ii, radius)[sel]
                md = sd / n
                cxd, cyd = sxd / n - mx * md, syd / n - my * md
                safe = np.where(plane, det, 1.0)
                gx = np.where(plane, (cyy * cxd - cxy * cyd) / safe, 0.0)
                gy = np.where(plane, (cxx * cyd - cxy * cxd) / safe, 0.0)
                dg[..., c][sel] = md + gx * (x0 - mx) + gy * (y0 - my)
            todo &= ~sel
        if radius > max(rows, cols):
            break
        radius *= 2
    return d


def _grid_gradient(d: np.ndarray, base_positions: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """(n, 2, 2) gradient of d with respect to base-image positions (finite differences on the grid);
    the grid needs at least 2 rows and 2 columns."""
    rows, cols = grid_shape
    dg = d.reshape(rows, cols, 2)
    pg = base_positions.reshape(rows, cols, 2)
    dd_di, dd_dj = np.gradient(dg, axis=(0, 1))   # (rows, cols, 2) per grid axis
    dp_di, dp_dj = np.gradient(pg, axis=(0, 1))
    jd = np.stack([dd_dj, dd_di], axis=-1)         # [..., component, grid axis (j, i)]
    jp = np.stack([dp_dj, dp_di], axis=-1)
    return (jd @ np.linalg.inv(jp)).reshape(-1, 2, 2)  # d(d)/d(base position)


def _gradient_correction(d: np.ndarray, base_positions: np.ndarray, frac: np.ndarray,
                         grid_shape: tuple[int, int]) -> np.ndarray:
    """grad(d) . frac per point, grad(d) with respect to base-image positions (finite differences)."""
    rows, cols = grid_shape
    if rows < 2 or cols < 2 or not np.any(frac):
        return np.zeros_like(d)
    return (_grid_gradient(d, base_positions, grid_shape) @ frac[..., None])[..., 0]


@dataclass
class _State:
    """Everything the next frame depends on; rebuilt exactly from the results on resume."""

    base_index: int
    base_image: np.ndarray        # float32
    base_u: np.ndarray            # (n, 2) total displacement of the points in the base frame
    centres: np.ndarray           # (n, 2) block-lattice centres in the base image
    frac: np.ndarray              # (n, 2) point position in the base - centre
    min_std: float
    base_quality: float | None    # quality of the first frame matched against this base
    u_prev: np.ndarray
    u_prev2: np.ndarray | None
    base_gradient: np.ndarray | None = None  # (n, 2, 2) total gradient of the base frame (IC-GN runs)
    gradient_prev: np.ndarray | None = None  # (n, 2, 2) total gradient of the previous frame


def _quality(score: np.ndarray, status: np.ndarray) -> float:
    """Median CSM of the valid points (0 when none is valid)."""
    ok = is_valid(status)
    return float(np.median(score[ok])) if ok.any() else 0.0


class _Tracker:
    """The tracking loop's state machine; one call of :meth:`step` per frame."""

    def __init__(self, points, grid_shape, active, cfg: dict, settings: _core.MatchSettings, roi,
                 fraction_gradient: bool = True, refine: _core.RefineSettings | None = None):
        self.points, self.grid_shape, self.active = points, grid_shape, active
        self.cfg, self.settings, self.roi = cfg, settings, roi
        self.refine = refine
        self.fraction_gradient = fraction_gradient
        self.active_u8 = None if active.all() else active.astype(np.uint8)
        self.state: _State | None = None

    # -- base images --------------------------------------------------------------------------
    def set_base(self, index: int, image: np.ndarray, u: np.ndarray, u_prev2: np.ndarray | None,
                 base_quality: float | None = None, gradient: np.ndarray | None = None) -> None:
        block = self.cfg["block"]
        position = self.points + u
        centres = _lattice(position, block)
        min_std = self.cfg["min_std"]
        self.state = _State(base_index=index, base_image=image, base_u=u.copy(), centres=centres,
                            frac=position - centres,
                            min_std=default_min_std(image) if min_std is None else float(min_std),
                            base_quality=base_quality, u_prev=u.copy(), u_prev2=u_prev2,
                            base_gradient=gradient, gradient_prev=gradient)

    def first_frame(self, image: np.ndarray):
        """Frame 0: its own base; statuses from matching it against itself, u = 0 exactly."""
        n = len(self.points)
        zero = np.zeros((n, 2))
        self.set_base(0, image, zero, None, gradient=np.zeros((n, 2, 2)) if self.refine is not None else None)
        self.settings.min_std = self.state.min_std
        self.settings.gain, self.settings.offset = 1.0, 0.0
        _, score, status = _core.match_points(image, image, self.state.centres, None, self.active_u8, self.settings)
        status = np.where(np.isin(status, (int(Status.low_texture), int(Status.outside))), status,
                          np.uint8(Status.ok)).astype(np.uint8)
        return zero, score, status, False, self.state.base_gradient

    def step(self, t: int, image: np.ndarray):
        """Match frame t; returns (u, score, status, updated, gradient) and advances the state
        (gradient: the total IC-GN gradient, None without refinement)."""
        st, cfg = self.state, self.cfg
        pred = st.u_prev.copy()
        if cfg["predict"] == "velocity" and st.u_prev2 is not None:
            pred += st.u_prev - st.u_prev2
        d_pred = pred - st.base_u
        search_centres = np.ascontiguousarray(np.rint(d_pred), dtype=np.int32)
        s = self.settings
        s.min_std = st.min_std
        if cfg["normalize"]:
            s.gain, s.offset = brightness_map(st.base_image, image, self.roi)
        else:
            s.gain, s.offset = 1.0, 0.0
        d, score, status = _core.match_points(st.base_image, image, st.centres, search_centres, self.active_u8, s)
        grad_b = None
        if self.refine is not None:
            grad_b = self.refine_step(image, d, status)
            refined = status == int(Status.ok)
        if cfg["outliers"] is not None:
            replace_outliers_arrays(d, status, self.grid_shape, cfg["outliers"], factor=cfg["outlier_factor"],
                                    floor=cfg["outlier_floor"], threshold=cfg["median_threshold"],
                                    eps=cfg["median_eps"])
        _core.gaussian_smooth(d, status, *self.grid_shape, cfg["smooth"])
        valid = is_valid(status)
        d[~valid] = d_pred[~valid]
        fill_lost(d, valid, self.grid_shape)
        if self.fraction_gradient:
            d += _gradient_correction(d, st.centres + st.frac, st.frac, self.grid_shape)
        u = st.base_u + d
        gradient = None
        if grad_b is not None:
            gradient = self.total_gradient(d, grad_b, refined & (status == int(Status.ok)))
        quality = _quality(score, status)
        if st.base_quality is None:
            st.base_quality = quality
        updated = self.decide(t, u, valid, quality)
        if updated:
            self.set_base(t, image, u, st.u_prev, gradient=gradient)
        else:
            st.u_prev2, st.u_prev = st.u_prev, u
            st.gradient_prev = gradient
        return u, score, status, updated, gradient

    def total_gradient(self, d: np.ndarray, grad_b: np.ndarray, refined: np.ndarray) -> np.ndarray:
        """Total gradient since frame 0 from the gradient since the base: F = (I + G_b) F_base.

        Points not refined (or replaced afterwards) take the finite-difference gradient of the final
        displacement field since the base (zero on a grid of a single row or column)."""
        st = self.state
        rows, cols = self.grid_shape
        grad = grad_b.copy()
        if not refined.all():
            fd = (_grid_gradient(d, st.centres + st.frac, self.grid_shape) if rows >= 2 and cols >= 2
                  else np.zeros_like(grad))
            grad[~refined] = fd[~refined]
        eye = np.eye(2)
        return (eye + grad) @ (eye + st.base_gradient) - eye

    def refine_step(self, image: np.ndarray, d: np.ndarray, status: np.ndarray) -> None:
        """IC-GN refinement of the CSM displacements d of the lattice blocks against the base, in place.

        The shape parameters carry over from the previous frame: its gradient since the same base,
        ``(I + G_prev)(I + G_base)^-1 - I`` from the stored total gradients (zero right after an
        update), seeds each subset's shape, so the seed depends on stored results only and a resumed
        run is identical. Returns the (n, 2, 2) gradient since the base (the seed where not refined).
        """
        st = self.state
        eye = np.eye(2)
        seed = (eye + st.gradient_prev) @ np.linalg.inv(eye + st.base_gradient) - eye
        self.refine.min_std = st.min_std
        grad, _, _, _ = refine_icgn(st.base_image, image, st.centres, d, status, self.refine, gradient=seed)
        return grad

    def restore(self, previous: Track, base_index: int, base_image: np.ndarray) -> None:
        """Rebuild the tracker state after frame len(previous) - 1 from the stored results."""
        from .results import base_quality

        T = len(previous)
        u_b = previous.u[base_index]
        u_prev2_at_base = previous.u[base_index - 1] if base_index >= 1 else None
        g = previous.gradient
        if self.refine is not None and g is None:
            raise ValueError("the stored run has no IC-GN gradient to resume a refine='icgn' run from")
        self.set_base(base_index, base_image, u_b, u_prev2_at_base, base_quality(previous, base_index),
                      gradient=None if self.refine is None else g[base_index].copy())
        st = self.state
        if T - 1 > base_index:
            st.u_prev = previous.u[T - 1].copy()
            st.u_prev2 = previous.u[T - 2].copy()
            if self.refine is not None:
                st.gradient_prev = g[T - 1].copy()


    def decide(self, t: int, u: np.ndarray, valid: np.ndarray, quality: float) -> bool:
        """Base-update policy: whether frame t becomes the base of the frames after it."""
        st, cfg = self.state, self.cfg
        policy = cfg["update"]
        if policy == "first":
            return False
        if policy == "previous":
            return True
        if policy == "every":
            return t - st.base_index >= cfg["every"]
        far = False
        if cfg["max_displacement"] is not None:
            moved = np.linalg.norm(u - st.base_u, axis=1)[valid & self.active]
            far = moved.size > 0 and float(moved.max()) * cfg["px_scale"] >= cfg["max_displacement"]
        if policy == "displacement":
            return bool(far)
        # "auto": quality drop against the current base, or the displacement threshold
        dropped = quality < cfg["min_quality"] * st.base_quality
        return bool(far or dropped)


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def _calibration_scale(calibration, shape, source) -> float:
    """Mean mm/px of a calibration's plane mapping at the image centre (or the origin if unknown)."""
    size = getattr(calibration, "image_size", None)
    if size is not None:
        centre = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0])
    elif shape is not None:
        centre = np.array([(shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0])
    else:
        centre = np.zeros(2)
    p = calibration.to_plane(np.array([centre, centre + (1.0, 0.0), centre + (0.0, 1.0)]))
    return float(0.5 * (np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[0])))


def _config(shape, block, step, search, update, every, max_displacement, min_quality, predict, scale, k, subpixel,
            fit_window, shift_iterations, normalize, outliers, outlier_factor, outlier_floor, median_threshold,
            median_eps, smooth, min_std, min_score, roi, refine=None, shape_function="affine", refine_tolerance=1e-3,
            max_iterations=50, min_zncc=0.5, prefilter=0.0) -> dict:
    block = default_block(shape) if block is None else _positive_int("block", block, 3)
    step = max(1, block // 2) if step is None else _positive_int("step", step)
    if isinstance(update, (int, np.integer)) and not isinstance(update, bool):
        every, update = _positive_int("update", update), "every"
    if update not in UPDATE_POLICIES:
        raise ValueError(f"update must be one of {UPDATE_POLICIES} or an int (every N frames), got {update!r}")
    if predict not in PREDICTIONS:
        raise ValueError(f"predict must be one of {PREDICTIONS}, got {predict!r}")
    if outliers not in OUTLIERS:
        raise ValueError(f"outliers must be one of {OUTLIERS}, got {outliers!r}")
    if update == "displacement" and max_displacement is None:
        raise ValueError('update="displacement" needs max_displacement (pixels, or mm with scale=)')
    if refine not in REFINE:
        raise ValueError(f"refine must be one of {REFINE}, got {refine!r}")
    if refine is None and shape_function != "affine":
        raise ValueError(f"shape={shape_function!r} only applies with refine='icgn'")
    scale = None if scale is None else _finite("scale", scale, 0.0)
    if scale == 0.0:
        raise ValueError("scale (mm/px) must be > 0")
    icgn = {}
    if refine is not None:
        r = refine_settings(block, shape_function, refine_tolerance, max_iterations, 0.0, min_zncc)  # validates
        icgn = dict(shape=shape_function, refine_tolerance=r.tolerance, max_iterations=r.max_iterations, min_zncc=r.min_zncc)
    return dict(
        block=block, step=step, search=_positive_int("search", search, 0), update=update,
        every=_positive_int("every", every),
        max_displacement=None if max_displacement is None else _finite("max_displacement", max_displacement, 0.0),
        min_quality=_finite("min_quality", min_quality, 0.0), predict=predict, scale=scale,
        px_scale=1.0 if scale is None else scale, k=_finite("k", k, 0.0), subpixel=subpixel,
        fit_window=int(fit_window), shift_iterations=int(shift_iterations), normalize=bool(normalize),
        outliers=outliers, outlier_factor=float(outlier_factor), outlier_floor=float(outlier_floor),
        median_threshold=float(median_threshold), median_eps=float(median_eps),
        smooth=_finite("smooth", smooth, 0.0), min_std=None if min_std is None else _finite("min_std", min_std, 0.0),
        min_score=_finite("min_score", min_score), roi=roi is not None, refine=refine,
        prefilter=_finite("prefilter", prefilter, 0.0), **icgn)


def track(frames, block: int | None = 32, step: int | None = None, search: int = 4, update="auto", *,
          every: int = 10, max_displacement: float | None = None, min_quality: float = 0.9, predict: str = "velocity",
          scale: float | None = None, roi=None, k: float = 0.2, subpixel: str = "gaussian", fit_window: int = 3,
          shift_iterations: int = 2, normalize: bool = True, outliers: str | None = "rms",
          outlier_factor: float = 0.5, outlier_floor: float = 1.0, median_threshold: float = 2.0,
          median_eps: float = 0.1, smooth: float = 0.5, min_std: float | None = None, min_score: float = 0.5,
          refine: str | None = None, shape: str = "affine", refine_tolerance: float = 1e-3,
          max_iterations: int = 50, min_zncc: float = 0.5, prefilter: float = 0.0,
          threads: int | None = None, out=None, resume: bool = False, overwrite: bool = False,
          progress: bool = True, callback: Callable | None = None, pattern: str | None = None,
          calibration=None) -> Track:
    """Follow the points of a block grid through a sequence of frames (Lagrangian tracking).

    A grid of blocks (``block`` px, spacing ``step``) is laid on frame 0. Frame t is matched
    against the current base image: each point's block is taken from the base at the point's
    position there, and searched in frame t over ``±search`` px around its predicted position
    (its last total displacement, plus the last frame-to-frame increment with
    ``predict="velocity"``). The base is updated by the ``update`` policy; the displacement
    measured against the base is added to the points' displacement in the base frame, so the error
    accumulates over base updates only (method.md §6). Per frame, anomalous vectors are replaced
    and the field is smoothed as in :func:`optistrain.match`.

    A point whose block leaves the image, whose score falls below ``min_score``, or that is
    otherwise not valid, is flagged by its status for that frame; its displacement is predicted
    from its valid neighbours' (a local plane fit on the grid) and it is matched again in the next
    frame, where it recovers as soon as it matches.

    Parameters
    ----------
    frames : str, Path, sequence or iterable of 2-D arrays, or FrameSource
        See :func:`optistrain.frames.read_frames`: a folder of images (natural order, optional
        glob ``pattern``), a glob pattern, a multi-page TIFF, a video file, or arrays. At least
        two frames. Only the current frame and the base image are held in memory.
    block : int, optional
        Block side, pixels (None: the default by image size, method.md §2).
    step : int, optional
        Grid spacing, pixels (default ``block // 2``).
    search : int
        Integer search half-width around each point's predicted position, pixels.
    update : {"auto", "first", "previous", "every", "displacement"} or int
        Base-image policy. ``"first"``: every frame against frame 0. ``"previous"``: each frame
        against the one before (chaining). ``"every"`` (or an int N): a new base every ``every``
        frames. ``"displacement"``: a new base when some valid point has moved by
        ``max_displacement`` since the base. ``"auto"``: a new base when that happens or when the
        matching quality (median CSM of the valid points) falls below ``min_quality`` times its
        value for the first frame matched against the base. The frame just measured becomes the
        base of the next frames.
    every : int
        Frames per base for ``update="every"``.
    max_displacement : float, optional
        Displacement threshold since the last update, pixels, or millimetres when ``scale`` is given.
        Needed by ``update="displacement"``; used by ``"auto"`` only when given (a rigid motion does
        not degrade the match, and every update adds the error of one match).
    min_quality : float
        Relative quality threshold of ``update="auto"`` (dimensionless, 0..1).
    predict : {"velocity", "previous"}
        Search-centre prediction: extrapolate the last increment, or the last position only.
    scale : float, optional
        Millimetres per pixel (a known scale); makes ``max_displacement`` a length in mm. The
        displacements stay in pixels (``Track.u * Track.scale`` gives mm).
    roi : (H, W) bool ndarray, optional
        Region of interest in frame 0: only points whose centre is inside are matched; the others
        have status ``outside`` and follow their neighbours.
    k, subpixel, fit_window, shift_iterations, normalize, outliers, outlier_factor, outlier_floor,
    median_threshold, median_eps, smooth, min_score, threads
        Matching settings, as in :func:`optistrain.match`. ``normalize`` maps each frame's grey
        levels onto its base's.
    min_std : float, optional
        Texture threshold; default 0.3 % of each base image's grey-level range.
    refine, shape, refine_tolerance, max_iterations, min_zncc
        IC-GN refinement, as in :func:`optistrain.match`: with ``refine="icgn"`` each frame's CSM
        estimates (against the base, at the blocks' lattice positions there) seed an IC-GN
        refinement against the base image, before outlier replacement and smoothing; points whose
        refinement fails keep the CSM estimate and are ``refine_failed`` for that frame. Each
        subset's shape is seeded with the previous frame's gradient since the same base (from the
        stored total gradients, so a resumed run is identical). After a base update the subsets are
        square in the new base again, at the points' current positions, so the strain since the
        base stays small and the match stays locked however large the total strain; the total
        gradient (``Track.gradient``) is composed across updates.
    prefilter : float
        Gaussian blur sigma (pixels) applied to every frame after undistortion, as in
        :func:`optistrain.match` (0: off).
    out : str or Path, optional
        HDF5 results file, written and flushed frame by frame (layout: ``docs/results_file.md``).
        An existing file is never replaced unless ``overwrite=True`` (FileExistsError otherwise).
    resume : bool
        With `out`: continue the run stored there (same frames and settings) from its last complete
        frame; the result is identical to an uninterrupted run. A missing file starts a new run.
    overwrite : bool
        Replace an existing `out` file.
    progress : bool
        Show a tqdm progress bar (frames/s).
    callback : callable, optional
        ``callback(t, field)`` after each frame t is measured (and written), with the frame's
        :class:`~optistrain.Field` of total displacements; returning ``False`` stops the run
        (the result then has ``complete=False``).
    pattern : str, optional
        Glob pattern when `frames` is a folder.
    calibration : optistrain.calibration.Calibration, optional
        Every frame is undistorted with it before matching (so `points` and `u` are undistorted
        pixels; ``calibration.to_mm(track)`` converts them). Its description is stored in the
        settings; when it has a plane scale and `scale` is not given, the mean mm/px at the image
        centre is used for ``max_displacement``.

    Returns
    -------
    Track
        Reference points, per-frame total displacement (pixels), score, status and base indices;
        with ``refine="icgn"`` also the total displacement gradient per frame.

    Raises
    ------
    optistrain.frames.FrameError
        For a frame that cannot be read (or a truncated video) or that has another shape, naming
        it. Everything computed before it is already in `out`; the partial :class:`Track` is the
        exception's ``track`` attribute.
    FileExistsError
        If `out` exists and neither ``resume`` nor ``overwrite`` is set.
    """
    from . import __version__, results

    if resume and out is None:
        raise ValueError("resume=True needs out= (the results file to continue)")
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other")
    if out is not None and not resume and not overwrite and results.exists(out):
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it or resume=True to continue it")
    source = read_frames(frames, pattern)
    length = source.length()

    blur = _finite("prefilter", prefilter, 0.0)

    def prepare(frame, what: str) -> np.ndarray:
        if calibration is not None:
            frame = calibration.undistort(frame)
        return gaussian_prefilter(as_image(frame, what), blur)

    timing = {"read": 0.0, "match": 0.0, "write": 0.0}
    previous = results.load(out) if (resume and results.exists(out)) else None
    if previous is not None and len(previous) == 0:
        previous = None  # killed before frame 0 was stored: start again
    if calibration is not None and scale is None and getattr(calibration, "units", "px") == "mm":
        scale = _calibration_scale(calibration, previous.image_shape if previous is not None else None, source)
    options = (block, step, search, update, every, max_displacement, min_quality, predict, scale, k, subpixel,
               fit_window, shift_iterations, normalize, outliers, outlier_factor, outlier_floor, median_threshold,
               median_eps, smooth, min_std, min_score, roi, refine, shape, refine_tolerance, max_iterations, min_zncc,
               prefilter)
    clock = time.perf_counter()
    if previous is None:
        start = 0
        iterator = source.iter_from(0)
        first = next(iterator, None)
        if first is None:
            raise ValueError("the sequence has no frames")
        _, name0, stamp0, frame0 = first
        image0 = prepare(frame0, f"frame 0 ({name0})")
        shape = image0.shape
        cfg = _config(shape, *options)
    else:
        start = len(previous)
        shape = tuple(previous.image_shape)
        cfg = _config(shape, *options)
        results.check_resumable(previous, {key: value for key, value in cfg.items() if key != "px_scale"},
                                source.description, length)
        base_index = results.resume_base(previous)
        base_image = None
        if source.seekable:
            base_image = source.read(base_index)
            iterator = source.iter_from(start)
        else:
            iterator = source.iter_from(0)
            for index, name, stamp, frame in iterator:
                if index == base_index:
                    base_image = frame
                if index >= start - 1:
                    break
            if base_image is None:
                raise FrameError(start, f"frame {start}", "the sequence ends before the stored run's last frame")
        base_image = prepare(base_image, f"frame {base_index} (base)")
        if base_image.shape != shape:
            raise FrameError(base_index, previous.names[base_index],
                             f"shape {base_image.shape} differs from the stored run's {shape}")
    timing["read"] += time.perf_counter() - clock
    roi = as_roi(roi, shape)
    settings = _settings(np.zeros((2, 2), np.float32), cfg["block"], cfg["search"], cfg["k"], cfg["subpixel"],
                         cfg["fit_window"], cfg["shift_iterations"], 0.0, cfg["min_score"], threads)
    points, grid_shape = block_grid(shape, cfg["block"], cfg["step"])
    active = np.ones(len(points), bool) if roi is None else inside_roi(points, roi).astype(bool)
    rsettings = None
    if cfg["refine"] is not None:
        rsettings = refine_settings(cfg["block"], cfg["shape"], cfg["refine_tolerance"], cfg["max_iterations"],
                                    0.0, cfg["min_zncc"], threads=threads)  # min_std: per base image
        settings.shift_iterations = 0  # IC-GN supersedes the image-shift refinement
    tracker = _Tracker(points, grid_shape, active, cfg, settings, roi, refine=rsettings)
    record = {key: value for key, value in cfg.items() if key != "px_scale"}
    record["threads_note"] = "results do not depend on the thread count"
    record["calibration"] = None if calibration is None else calibration.to_dict()

    store = {"u": [], "score": [], "status": [], "base": [], "updated": [], "names": [], "timestamps": [],
             "gradient": []}
    with_gradient = cfg["refine"] is not None
    writer = None

    keep = out is None  # with a results file, frames go to the file only: memory stays flat

    def build(complete: bool) -> Track:
        if writer is not None:
            result = writer.track(complete)
            result.timing = dict(timing)
            return result
        n = len(points)
        return Track(points=points, u=np.array(store["u"]).reshape(-1, n, 2),
                     score=np.array(store["score"], dtype=np.float64).reshape(-1, n),
                     status=np.array(store["status"], dtype=np.uint8).reshape(-1, n),
                     base=np.array(store["base"], dtype=np.int64), updated=np.array(store["updated"], dtype=bool),
                     names=list(store["names"]), timestamps=np.array(store["timestamps"], dtype=np.float64),
                     grid_shape=grid_shape, image_shape=tuple(shape), active=active, settings=record,
                     scale=cfg["scale"], version=__version__, complete=complete, timing=dict(timing),
                     gradient=np.array(store["gradient"]).reshape(-1, n, 2, 2) if with_gradient else None)

    def emit(t, name, stamp, u, score, status, base_index, updated, gradient):
        if keep:
            for key, value in (("u", u), ("score", score), ("status", status), ("base", base_index),
                               ("updated", updated), ("names", name), ("timestamps", stamp), ("gradient", gradient)):
                store[key].append(value)
        if writer is not None:
            clock = time.perf_counter()
            writer.append(u, score, status, base_index, updated, name, stamp, gradient)
            timing["write"] += time.perf_counter() - clock
        if callback is not None:
            # copies: what the callback does to its field cannot reach the tracker's state
            f = Field(points=points, u=u.copy(), score=score.copy(), status=status.copy(), grid_shape=grid_shape,
                      settings=dict(record), gradient=None if gradient is None else gradient.copy())
            return callback(t, f) is not False
        return True

    if out is not None:
        clock = time.perf_counter()
        if previous is None:
            writer = results.Writer.create(out, points=points, grid_shape=grid_shape, image_shape=shape,
                                           active=active, settings=record, scale=cfg["scale"],
                                           source=source.description, version=__version__,
                                           length=length, overwrite=overwrite, gradient=with_gradient)
        else:
            writer = results.Writer.reopen(out)
        timing["write"] += time.perf_counter() - clock

    bar = None
    try:
        from tqdm.auto import tqdm

        bar = tqdm(total=length, initial=start, unit="frame", disable=not progress, desc="track")
        if previous is None:
            clock = time.perf_counter()
            u, score, status, upd, grad = tracker.first_frame(image0)
            timing["match"] += time.perf_counter() - clock
            keep_going = emit(0, name0, stamp0, u, score, status, 0, upd, grad)
            bar.update(1)
            start = 1
        else:
            keep_going = True
            tracker.restore(previous, base_index, base_image)
        complete = True
        t = start
        if keep_going:
            while True:
                clock = time.perf_counter()
                try:
                    item = next(iterator, None)
                except FrameError as err:
                    err.track = build(False)
                    raise
                if item is None:
                    break
                index, name, stamp, frame = item
                if index < start:
                    continue
                if frame.shape != tuple(shape):
                    err = FrameError(index, name, f"shape {frame.shape} differs from the sequence's {tuple(shape)}")
                    err.track = build(False)
                    raise err
                image = prepare(frame, f"frame {index} ({name})")
                timing["read"] += time.perf_counter() - clock
                clock = time.perf_counter()
                base_index = tracker.state.base_index
                u, score, status, upd, grad = tracker.step(index, image)
                timing["match"] += time.perf_counter() - clock
                bar.update(1)
                t = index + 1
                if not emit(index, name, stamp, u, score, status, base_index, upd, grad):
                    complete = length is not None and t >= length
                    break
        else:
            complete = length is not None and start >= length
        if t < 2 and complete:
            raise ValueError("the sequence has a single frame; tracking needs at least two")
        if writer is not None:
            writer.finish(complete)
        return build(complete)
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
