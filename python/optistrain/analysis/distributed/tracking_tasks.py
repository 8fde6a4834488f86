"""The tasks a cluster worker runs for :func:`optistrain.track` (submitted by :mod:`.cluster_tracking`).

A frame is named by a handle: ``("read", index, None)`` (the worker reads it from the
sequence's path, :class:`~.frame_spec.FrameSpec`) or ``("data", key, array)`` (scattered by the
client). Settings arrive as plain fields of the core structs and are rebuilt here with one
OpenMP thread: a worker's threads run tasks side by side, and results do not depend on it.
"""

from __future__ import annotations

import dataclasses
import time

from ...native import struct_from_fields
from ..tracking.point_matching import PointRequest, PointResult, measure_points
from . import frame_cache
from .frame_spec import FrameSpec

__all__ = ["drop_frames", "frame_shape", "frame_texture", "measure_tile"]


def measure_tile(spec: FrameSpec, base: tuple, cur: tuple, request: PointRequest, match_fields: dict,
                 refine_fields: dict | None, roi, frame_mask, shape, prefetch: int | None) -> tuple[PointResult, dict]:
    """:func:`measure_points` for one tile of a frame's points (`roi`: the brightness map's region,
    `frame_mask`: the frame's masked pixels, both scattered once by the client; None: none).

    Returns the tile's :class:`PointResult` and its timing on the worker, seconds: ``wait`` (the
    frames read and prepared, their B-spline and brightness map; mostly cache hits), ``compute``
    (the matching itself) and ``compute_cpu`` (its CPU time: the core runs in this thread)."""
    clock = time.perf_counter()
    if prefetch is not None:
        frame_cache.prefetch(spec, prefetch, shape)
    base_image = frame_cache.image(spec, base, shape)
    image = frame_cache.image(spec, cur, shape)
    match_settings = struct_from_fields("match", match_fields, threads=1)
    refine_settings = None if refine_fields is None else struct_from_fields("refine", refine_fields, threads=1)
    spline = None if refine_settings is None else frame_cache.spline(spec, cur, image)
    if request.normalize:  # once per worker and frame pair, not per tile
        match_settings.gain, match_settings.offset = frame_cache.brightness(spec, base, cur, base_image, image, roi)
        request = dataclasses.replace(request, normalize=False, roi=None)
    if frame_mask is not None:
        request = dataclasses.replace(request, frame_mask=frame_mask)
    ready, cpu = time.perf_counter(), time.thread_time()
    result = measure_points(base_image, image, request, match_settings, refine_settings, spline=spline)
    return result, {"wait": ready - clock, "compute": time.perf_counter() - ready, "compute_cpu": time.thread_time() - cpu}


def frame_shape(spec: FrameSpec, frame: tuple) -> tuple[int, int]:
    """Shape of a frame's prepared image (the worker keeps the image: the next tasks need it)."""
    return tuple(frame_cache.image(spec, frame, None).shape)


def frame_texture(spec: FrameSpec, frame: tuple, shape) -> float:
    """The frame's default texture threshold as a base image."""
    return frame_cache.texture(spec, frame, frame_cache.image(spec, frame, shape))


def drop_frames(token: str) -> int:
    """Forget run `token`'s frames on this worker (for ``Client.run`` at the end of a run)."""
    return frame_cache.drop(token)
