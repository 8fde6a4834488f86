"""Re-search of the points a frame lost, before they are given up (``research`` option).

A sequence searches each point only ±``search`` px around its predicted position, so a jump larger
than that (the first steps of a test moving 15 px per frame, a reversal, a sudden slip) loses the
point: its CSM peak lies on the edge of the window (``search_edge``), nothing in the window matches
(``low_score``), the fits fail (``fit_failed``, ``refine_failed``), or the window lies wholly outside
the current image (``outside`` for a block that is inside the base image). Those points are measured
again, through the same per-point seam as the first pass (``Tracker.measure``, so the re-search is
distributed like it), on the subset that was lost:

1. ``research = "neighbours"``: the search is centred on the displacement the trusted points
   around them predict (the local plane fit of :func:`~optistrain.analysis.tracking.fill.fill_lost`
   within :data:`REACH` grid steps), at the normal width; repeated while it finds new points (their
   neighbours' prediction then improves), at most :data:`NEIGHBOUR_ROUNDS` times, and only for
   points whose centre moved since they were last searched (the same window gives the same
   answer) that were valid in the previous frame or lie beside a trusted point now (a region lost
   for several frames, e.g. the background beside a specimen, is not searched again as a whole
   every frame).
2. Then the window widens x4 per round (±4 → ±16 → ±64), up to ``max_search`` and bounded by the
   image, centred on the neighbours' prediction, for points valid in the previous frame: those
   beside a trusted point and, in regions with none, seeds every :data:`LATTICE` grid points, from
   which the narrow rounds that follow each widening spread to the points between.
   ``"widen"`` widens every lost point around its own prediction instead, without neighbour rounds.

Predictions come from *trusted* points only: valid points that a valid 8-neighbour agrees with
(displacements within ±``search`` of each other), and the points a widened window found (their
confirmation follows). A valid point alone among lost ones may be a spurious peak that passed
``min_score`` by chance, which the outlier test cannot judge without neighbours; it would steer
the searches of the points around it away from their match.

A point takes the new result only where it is ``ok``. A wide window is more likely to hold a
spurious peak above ``min_score`` (a block whose material has left the image, a smooth background
block), so a point found by a widened search is kept only when a valid 8-neighbour agrees with it;
else it goes back to its first-pass result. The outlier test, smoothing and filling of the tracker
follow as for any other point.

Nothing is re-searched where nothing was lost, so the narrow search is not paid twice. Everything
depends on the current frame's measurements and the tracker's state (the previous frame's statuses
are stored results), so a resumed run stays bit-identical, and the result does not depend on the
thread count.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage

from ...data.status import Status, is_valid
from ...native import struct_copy
from .fill import fill_lost
from .point_matching import PointRequest, PointResult

__all__ = ["LATTICE", "NEIGHBOUR_ROUNDS", "REACH", "RESEARCH_CODES", "agreeing_neighbour", "beside", "lattice_points",
           "neighbour_centres", "research", "trusted", "widths"]

# Statuses of a point the search may have missed (low_texture is a property of the base block, and
# `outside` is only re-searched for blocks inside the base image: see `_Research.lost`).
RESEARCH_CODES = (int(Status.search_edge), int(Status.low_score), int(Status.fit_failed),
                  int(Status.refine_failed))

# Narrow rounds centred on the neighbours' prediction, at most (each needs a new point found by the
# previous one to change anything).
NEIGHBOUR_ROUNDS = 4

# Spacing (grid steps) of the lost points widened as seeds where no neighbour is trusted:
# the narrow rounds after a widening spread from them to the points between.
LATTICE = 4

# Farthest (grid steps) the neighbours' prediction reaches: beyond, a point keeps its own prediction
# (an extrapolation that far is a guess, and the widening seeds cover it).
REACH = 8

# Below this many candidate positions (points x window area) a re-search runs on one thread: a
# parallel region costs more than such a call's work (measured on 2 loaded cores: 30 points at ±4
# take 0.3 ms of CPU on one thread, 6.4 ms on two). Results do not depend on the thread count.
SERIAL_WORK = 100_000

_NEIGHBOURS = np.ones((3, 3), np.int32)


def widths(search: int, max_search: int) -> list[int]:
    """Search half-widths (px) of the widening rounds after a ±`search` search: x4 per round,
    the last one `max_search` (empty when `max_search` <= `search`)."""
    out, w = [], search
    while w < max_search:
        w = min(max(4 * w, w + 1), max_search)
        out.append(w)
    return out


def beside(mask: np.ndarray, grid_shape) -> np.ndarray:
    """(n,) bool: points with a point of `mask` among their 8 grid neighbours."""
    v = mask.reshape(grid_shape).astype(np.int32)
    around = ndimage.correlate(v, _NEIGHBOURS, mode="constant", cval=0) - v
    return (around > 0).ravel()


def lattice_points(grid_shape) -> np.ndarray:
    """(n,) bool: every :data:`LATTICE`-th grid point in each direction (the widening seeds)."""
    on = np.zeros(grid_shape, bool)
    on[::LATTICE, ::LATTICE] = True
    return on.ravel()


def agreeing_neighbour(d: np.ndarray, valid: np.ndarray, grid_shape, tolerance: float) -> np.ndarray:
    """(n,) bool: points with a `valid` 8-neighbour whose displacement differs from theirs by at
    most `tolerance` px in each component."""
    rows, cols = grid_shape
    dg = d.reshape(rows, cols, 2)
    vg = valid.reshape(rows, cols)
    out = np.zeros((rows, cols), bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == 0 and dj == 0:
                continue
            # neighbour (i + di, j + dj) of each point (i, j) that has one
            r0, r1 = max(0, -di), rows - max(0, di)
            c0, c1 = max(0, -dj), cols - max(0, dj)
            here = dg[r0:r1, c0:c1]
            there = dg[r0 + di:r1 + di, c0 + dj:c1 + dj]
            close = np.all(np.abs(here - there) <= tolerance, axis=-1) & vg[r0 + di:r1 + di, c0 + dj:c1 + dj]
            out[r0:r1, c0:c1] |= close
    return out.ravel()


def trusted(d: np.ndarray, status: np.ndarray, grid_shape, tolerance: float) -> np.ndarray:
    """(n,) bool: valid points with a valid 8-neighbour that agrees with them within `tolerance` px.
    A valid point alone among lost ones may be a spurious peak (it passed ``min_score`` by chance,
    and the outlier test has no neighbours to compare it with): it predicts nothing for others."""
    valid = is_valid(status)
    return valid & agreeing_neighbour(d, valid, grid_shape, tolerance)


def neighbour_centres(d: np.ndarray, sources: np.ndarray, d_pred: np.ndarray, grid_shape) -> np.ndarray:
    """(n, 2) int32 search centres (px, displacement since the base) predicted for every point from
    the `sources` points around it (a local plane fit, as the tracker fills lost points); the
    point's own prediction `d_pred` where no source is within :data:`REACH` grid steps."""
    guess = np.where(sources[:, None], d, d_pred)
    fill_lost(guess, sources, grid_shape, max_radius=REACH)
    return np.ascontiguousarray(np.rint(guess), dtype=np.int32)


class _Research:
    """One frame's re-search: the frame's context and the rounds (module docstring)."""

    def __init__(self, measure, base_image, image, request: PointRequest, result: PointResult, settings, refine,
                 grid_shape, d_pred, widen):
        self.measure, self.base_image, self.image = measure, base_image, image
        self.request, self.result, self.settings, self.refine = request, result, settings, refine
        self.grid_shape, self.d_pred, self.widen = grid_shape, d_pred, widen
        self.count = 0
        self.last = request.search_centres.copy()     # where each point was last searched
        self.widened = np.zeros(len(request.centres), bool)  # kept result came from a widened window
        h, w = base_image.shape
        half = (settings.block - 1) / 2.0
        c = request.centres
        in_base = (c[:, 0] - half >= 0) & (c[:, 0] + half <= w - 1) & (c[:, 1] - half >= 0) & (c[:, 1] + half <= h - 1)
        self.may_be_lost = in_base if request.active is None else in_base & request.active.astype(bool)

    def lost(self) -> np.ndarray:
        """(n,) bool: points whose status says the search may have missed them."""
        st = self.result.status
        window_outside = (st == int(Status.outside))  # the window, not the block, left the image
        return (np.isin(st, RESEARCH_CODES) | window_outside) & self.may_be_lost

    def trusted(self) -> np.ndarray:
        """Valid points that may predict others: those a neighbour agrees with, and the seeds found
        by a widened window (confirmed or given back at the end)."""
        res = self.result
        return trusted(res.d, res.status, self.grid_shape, self.settings.search) | (
            self.widened & (res.status == int(Status.ok)))

    def centres(self, sources: np.ndarray) -> np.ndarray:
        return neighbour_centres(self.result.d, sources, self.d_pred, self.grid_shape)

    def remeasure(self, todo: np.ndarray, centres: np.ndarray, search: int) -> None:
        """Measure the points of `todo` again around `centres` with ±`search`; keep the new result
        where it is ok."""
        idx = np.flatnonzero(todo)
        req, res = self.request, self.result
        seed = None if req.seed_gradient is None else req.seed_gradient[idx]
        sub = PointRequest(np.ascontiguousarray(req.centres[idx]), np.ascontiguousarray(centres[idx]), None, seed,
                           req.frame_mask, req.block)
        serial = idx.size * (2 * search + 1) ** 2 < SERIAL_WORK
        settings = struct_copy(self.settings, search=int(search), **({"threads": 1} if serial else {}))
        refine = self.refine
        if serial and refine is not None:
            refine = struct_copy(refine, threads=1)
        again = self.measure(self.base_image, self.image, sub, settings, refine)
        found = again.status == int(Status.ok)
        take = idx[found]
        res.d[take], res.score[take], res.status[take] = again.d[found], again.score[found], again.status[found]
        if res.gradient is not None:
            res.gradient[take] = again.gradient[found]
            res.refined[take] = again.refined[found]
        self.widened[take] = search > self.settings.search
        self.last[todo] = centres[todo]
        self.count += int(idx.size)

    def neighbour_rounds(self) -> None:
        for _ in range(NEIGHBOUR_ROUNDS):
            sources = self.trusted()
            centres = self.centres(sources)
            todo = self.lost() & (self.widen | beside(sources, self.grid_shape)) & np.any(centres != self.last, axis=1)
            if not todo.any():
                return
            self.remeasure(todo, centres, self.settings.search)

    def run(self, mode: str, max_search: int) -> int:
        if not self.lost().any():
            return 0
        res = self.result
        self.first = (res.d.copy(), res.score.copy(), res.status.copy(),
                      None if res.gradient is None else res.gradient.copy(),
                      None if res.refined is None else res.refined.copy())
        search = self.settings.search
        if mode == "widen":
            for w in widths(search, max_search):
                todo = self.lost() & self.widen
                if not todo.any():
                    break
                self.remeasure(todo, self.request.search_centres, w)
        else:
            self.neighbour_rounds()
            seeds = lattice_points(self.grid_shape)
            for w in widths(search, max_search):
                sources = self.trusted()
                todo = self.lost() & self.widen & (seeds | beside(sources, self.grid_shape))
                if not todo.any():
                    break
                self.remeasure(todo, self.centres(sources), w)
                self.neighbour_rounds()
        self.unconfirmed_back()
        return self.count

    def unconfirmed_back(self) -> None:
        """Points found by a widened window that no valid neighbour agrees with take their
        first-pass result again (a spurious peak of a wide window)."""
        res = self.result
        if not self.widened.any():
            return
        alone = self.widened & ~agreeing_neighbour(res.d, is_valid(res.status), self.grid_shape, self.settings.search)
        if not alone.any():
            return
        d, score, status, gradient, refined = self.first
        res.d[alone], res.score[alone], res.status[alone] = d[alone], score[alone], status[alone]
        if res.gradient is not None:
            res.gradient[alone], res.refined[alone] = gradient[alone], refined[alone]


def research(measure: Callable, base_image: np.ndarray, image: np.ndarray, request: PointRequest,
             result: PointResult, settings, refine, *, grid_shape, d_pred: np.ndarray, mode: str, max_search: int,
             widen: np.ndarray) -> int:
    """Search the lost points of one frame's `result` again (module docstring); `result` is updated
    in place.

    Parameters
    ----------
    measure : callable
        The per-point seam, ``measure(base_image, image, request, settings, refine) -> PointResult``.
    request, result : PointRequest, PointResult
        The frame's first pass (search ±``settings.search`` around ``request.search_centres``).
    settings, refine : core.MatchSettings, core.RefineSettings or None
        The frame's structs (brightness map and texture threshold set); not modified.
    grid_shape : (rows, cols)
    d_pred : (n, 2) float64
        Predicted displacement since the base, px (where no neighbour is valid).
    mode : {"neighbours", "widen"}
    max_search : int
        Largest half-width of a widening round, px.
    widen : (n,) bool
        Points valid in the previous frame (they may be widened).

    Returns
    -------
    int
        Points measured again, summed over the rounds (0 when nothing was lost).
    """
    return _Research(measure, base_image, image, request, result, settings, refine, grid_shape, d_pred,
                     widen).run(mode, max_search)
