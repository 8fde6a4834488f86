"""The client side of :func:`optistrain.track` on a Dask cluster: frames as references the workers
resolve, and the tracker's two seams (``measure``: a frame's points in tiles; ``texture``: a base
image's texture threshold) as tasks. See the package docstring for what runs where."""

from __future__ import annotations

import os
import time
import uuid

import numpy as np

from ...io.frames import FrameSource
from ...native import struct_fields
from ..images import prepare_frame
from ..tracking.point_matching import PointRequest, PointResult
from .frame_spec import FrameSpec, readable_by_workers
from .tiles import default_tiles, point_tiles
from .tracking_tasks import drop_frames, frame_shape, frame_texture, measure_tile

__all__ = ["ClusterFrames", "RemoteFrame"]

# Task retries on an exception (e.g. a transient error of shared storage). A worker that dies is
# another matter: the scheduler runs its tasks again elsewhere, whatever this says.
RETRIES = 2


class RemoteFrame:
    """A frame the workers read or were sent: its task handle, index and shape.

    ``shape`` is the sequence's shape once known (the workers check each frame against it); the
    first frame asked for its shape is read by a worker to learn it.
    """

    def __init__(self, owner: ClusterFrames, handle: tuple, index: int | None, shape=None):
        self.owner, self.handle, self.index = owner, handle, index
        self._shape = None if shape is None else tuple(shape)

    @property
    def shape(self) -> tuple[int, int]:
        if self._shape is None:
            known = self.owner.shape if self.handle[0] == "read" else None
            self._shape = known if known is not None else self.owner.shape_of(self)
        return self._shape


class _WorkerSource(FrameSource):
    """A seekable frame source whose frames are :class:`RemoteFrame` references: the client lists
    the frames (names, count) and reads no pixels."""

    seekable = True

    def __init__(self, owner: ClusterFrames, source: FrameSource):
        self.owner, self.inner = owner, source
        self.description = source.description

    def __len__(self) -> int:
        return len(self.inner)

    def read(self, index: int) -> RemoteFrame:
        return self.owner.reference(index)

    def iter_from(self, start: int = 0):
        for index in range(start, len(self.inner)):
            yield index, self.inner.name(index), float("nan"), self.owner.reference(index)


class ClusterFrames:
    """A sequence tracked on a Dask cluster (used by :func:`optistrain.track` with ``client=``).

    Parameters
    ----------
    client : distributed.Client
    frames, pattern
        What ``track`` was given; a folder, glob or TIFF stack is read by the workers (its path
        made absolute here: every machine must see it at that path).
    source : FrameSource
        ``read_frames(frames, pattern)`` on the client.
    calibration, prefilter
        The frames' preparation (:func:`~optistrain.analysis.images.prepare_frame`).
    tiles : int, optional
        Tiles per frame (default :func:`~.tiles.default_tiles`).
    timing : dict, optional
        Receives the cluster's share of the run's time, seconds: ``cluster_wall`` (the client
        waiting for a frame's tiles), ``cluster_compute``, ``cluster_compute_cpu`` and
        ``cluster_wait`` (summed over tiles: matching, its CPU time, and waiting for frames to be
        read and prepared on the workers), ``cluster_tiles`` (tasks).
    """

    def __init__(self, client, frames, pattern, source: FrameSource, calibration, prefilter: float, *,
                 tiles: int | None = None, timing: dict | None = None):
        self.client = client
        self.remote = readable_by_workers(frames, source)
        self.spec = FrameSpec(token=uuid.uuid4().hex, path=os.path.abspath(os.fspath(frames)) if self.remote else None,
                              pattern=pattern, length=source.length(),
                              calibration=None if calibration is None else calibration.to_dict(),
                              prefilter=float(prefilter))
        self.calibration, self.prefilter = calibration, float(prefilter)
        self.source = _WorkerSource(self, source) if self.remote else source
        self.tiles = tiles
        self.shape: tuple[int, int] | None = None  # the sequence's, once known
        self.timing = {} if timing is None else timing
        for key in ("cluster_wall", "cluster_compute", "cluster_compute_cpu", "cluster_wait", "cluster_tiles"):
            self.timing.setdefault(key, 0.0)
        self._held: dict = {}  # "roi", "mask": (the array, its scattered future)

    # -- frames --------------------------------------------------------------------------------
    def reference(self, index: int) -> RemoteFrame:
        """Frame `index` of a sequence the workers read."""
        return RemoteFrame(self, ("read", int(index), None), int(index), self.shape)

    def prepare(self, frame, what: str) -> RemoteFrame:
        """The tracking loop's preparation: a reference stays one; an array (a frame read here) is
        prepared here and scattered to every worker once (replicated, so it survives a worker)."""
        if isinstance(frame, RemoteFrame):
            return frame
        img = prepare_frame(frame, self.calibration, self.prefilter, what)
        future = self.client.scatter(img, broadcast=True, hash=False)
        return RemoteFrame(self, ("data", future.key, future), None, img.shape)

    def shape_of(self, frame: RemoteFrame) -> tuple[int, int]:
        shape = tuple(self._run(frame_shape, self.spec, frame.handle))
        if self.shape is None:
            self.shape = shape
        return shape

    def _run(self, task, *args):
        return self.client.submit(task, *args, pure=False, retries=RETRIES).result()

    # -- the tracker's seams ---------------------------------------------------------------------
    def seams(self) -> dict:
        """Keyword arguments of :class:`~optistrain.analysis.tracking.tracker.Tracker`."""
        return {"measure": self.measure, "texture": self.texture}

    def texture(self, frame: RemoteFrame) -> float:
        """The default texture threshold of a base image, computed by a worker."""
        return float(self._run(frame_texture, self.spec, frame.handle, self.shape))

    def measure(self, base: RemoteFrame, frame: RemoteFrame, request: PointRequest, match_settings,
                refine_settings) -> PointResult:
        """:func:`~optistrain.analysis.tracking.point_matching.measure_points` of every point, in tiles
        on the workers; the same result."""
        clock = time.perf_counter()
        n = len(request.centres)
        fields_m = struct_fields(match_settings)
        fields_r = None if refine_settings is None else struct_fields(refine_settings)
        roi = self._scattered("roi", request.roi) if request.normalize else None
        frame_mask = self._scattered("mask", request.frame_mask)
        following = None if frame.index is None else frame.index + 1
        if following is not None and (self.spec.length is None or following >= self.spec.length):
            following = None
        tiles = self.tiles or default_tiles(self.client, n)
        futures = [self.client.submit(measure_tile, self.spec, base.handle, frame.handle, _part(request, part),
                                      fields_m, fields_r, roi, frame_mask, self.shape, following, pure=False,
                                      retries=RETRIES)
                   for part in point_tiles(n, tiles)]
        parts = self.client.gather(futures)
        for _, stats in parts:
            self.timing["cluster_compute"] += stats["compute"]
            self.timing["cluster_compute_cpu"] += stats["compute_cpu"]
            self.timing["cluster_wait"] += stats["wait"]
        self.timing["cluster_tiles"] += len(parts)
        self.timing["cluster_wall"] += time.perf_counter() - clock
        return _joined([result for result, _ in parts])

    def _scattered(self, what: str, array):
        """`array` (a frame-sized roi or mask, or None) scattered to every worker, once for as long
        as the same array is asked for (the roi of a run; a frame's mask while it is matched)."""
        if array is None:
            return None
        held = self._held.get(what)
        if held is None or held[0] is not array:
            held = self._held[what] = (array, self.client.scatter(array, broadcast=True, hash=False))
        return held[1]

    def close(self) -> None:
        """Free what the workers hold of this run (frames, coefficients, brightness maps)."""
        try:
            self.client.run(drop_frames, self.spec.token)
        except (OSError, TimeoutError):  # a cluster going away frees them anyway
            pass
        self._held = {}


def _part(request: PointRequest, part: slice) -> PointRequest:
    """The tile `part` of a request (the roi and the frame's mask travel separately, scattered once)."""
    cut = lambda a: None if a is None else a[part]  # noqa: E731
    return PointRequest(request.centres[part], cut(request.search_centres), cut(request.active),
                        cut(request.seed_gradient), block=request.block, normalize=request.normalize, roi=None,
                        start=cut(request.start), only_start=request.only_start)


def _joined(results: list[PointResult]) -> PointResult:
    """Tiles' results in order, as one."""
    join = lambda name: (None if getattr(results[0], name) is None  # noqa: E731
                         else np.concatenate([getattr(r, name) for r in results]))
    return PointResult(join("d"), join("score"), join("status"), join("gradient"), join("refined"),
                       started=sum(r.started for r in results), zncc=join("zncc"))
