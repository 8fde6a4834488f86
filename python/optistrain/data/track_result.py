"""The result of tracking a sequence: :class:`Track`, the displacements of material points
followed through the frames (Lagrangian, method.md §6), and the frame quality measure that the
base-update policies and the results file share."""

from __future__ import annotations

from dataclasses import dataclass, field as dataclass_field

import numpy as np

from .field import Field
from .status import is_valid

__all__ = ["Track", "frame_quality"]


def frame_quality(score: np.ndarray, status: np.ndarray) -> float:
    """Median CSM of the valid points of a frame (0 when none is valid)."""
    ok = is_valid(status)
    return float(np.median(score[ok])) if ok.any() else 0.0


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
        Wall seconds of this process, summed over its frames: ``"read"`` (reading and preparing
        frames: decoding, float32, undistortion, prefilter; locally this runs one frame ahead in a
        background thread, overlapping the matching), ``"read_wait"`` (the part of it the tracking
        loop waited for), ``"match"`` (CSM matching, the re-search included; on a cluster the wait
        for the tiles, IC-GN included), ``"refine"`` (IC-GN), ``"post"`` (outliers, smoothing,
        filling, base decisions, quality) and ``"write"`` (the results file); ``"frames"``: the same
        split per frame, a (frames, 5) array with columns read, match, refine, post, write; and
        ``"researched"``: the number of points the re-search of lost points measured again (summed
        over its rounds and the frames of this process; 0 when nothing was lost); ``"started"``: the
        number of points matched from the prediction (IC-GN, or the CSM's image-shift steps) that
        kept that result without a search (``icgn_start = "prediction"``; summed over the frames of
        this process); ``"recovered"``: the number of refused points the IC-GN retry recovered
        (``refine_retry``, :mod:`optistrain.analysis.tracking.retry`; summed likewise).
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
