"""What a cluster worker keeps between tasks: the frames it has read and prepared, and what is
computed from them once per frame (B-spline coefficients, brightness maps, texture thresholds).

One cache per worker process, filled by the tasks of :mod:`.tracking_tasks`. Each entry is a
future, so two tasks wanting the same frame read it once, and a frame can be read by a background
thread (:func:`prefetch`: frame t + 1 is read and decoded while the tiles of frame t are matched;
readers such as OpenCV and tifffile release the GIL). Entries are evicted least recently used
first; a failed read is not kept, so that a retried task reads again.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from ...native import core
from ..images import brightness_map
from ..matching import default_min_std
from .frame_spec import FrameSpec, OpenSequence

__all__ = ["Memo", "brightness", "drop", "image", "prefetch", "spline", "texture", "tokens"]


class Memo:
    """A small thread-safe LRU of values computed on demand, each held as a future."""

    def __init__(self, capacity: int):
        self.capacity = int(capacity)
        self._lock = threading.Lock()
        self._entries: OrderedDict[tuple, Future] = OrderedDict()
        self._reader: ThreadPoolExecutor | None = None

    def get(self, key: tuple, compute: Callable[[], object], background: bool = False) -> Future:
        """The future of `key`'s value, computing it (here, or in the background thread) if absent."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None:
                self._entries.move_to_end(key)
                return entry
            entry = Future()
            self._entries[key] = entry
            self._evict()
            if background and self._reader is None:
                self._reader = ThreadPoolExecutor(1, thread_name_prefix="optistrain-prefetch")
        if background:
            self._reader.submit(self._fill, key, entry, compute)
        else:
            self._fill(key, entry, compute)
        return entry

    def _fill(self, key: tuple, entry: Future, compute) -> None:
        try:
            entry.set_result(compute())
        except BaseException as exc:  # noqa: BLE001 - handed to whoever waits on the entry
            with self._lock:
                if self._entries.get(key) is entry:
                    del self._entries[key]
            entry.set_exception(exc)

    def _evict(self) -> None:
        # Oldest finished entries first; entries still being computed are never dropped.
        for key in [k for k, e in self._entries.items() if e.done()]:
            if len(self._entries) <= self.capacity:
                break
            del self._entries[key]

    def tokens(self) -> set[str]:
        with self._lock:
            return {k[1] for k in self._entries if len(k) > 1}

    def drop(self, token: str) -> int:
        """Forget every entry of run `token` (the second item of its keys); returns how many."""
        with self._lock:
            keys = [k for k in self._entries if len(k) > 1 and k[1] == token]
            for k in keys:
                del self._entries[k]
        return len(keys)


# Frames and B-spline coefficients (a few frames' worth of memory: a base, the current frame, the
# next one, the current frame's coefficients); small values separately.
IMAGES = Memo(capacity=6)
VALUES = Memo(capacity=256)


def _opened(spec: FrameSpec) -> OpenSequence:
    return VALUES.get(("open", spec.token), spec.open).result()


def image(spec: FrameSpec, frame: tuple, shape: tuple[int, int] | None) -> np.ndarray:
    """The prepared image of `frame`: ``("read", index, None)`` is read here from ``spec.path``;
    ``("data", key, array)`` was sent by the client (Dask resolved it to the array)."""
    kind, ident, payload = frame
    if kind == "data":
        return payload
    return IMAGES.get(("frame", spec.token, ident), lambda: _opened(spec).read(ident, shape)).result()


def prefetch(spec: FrameSpec, index: int, shape: tuple[int, int] | None) -> None:
    """Start reading frame `index` in the background (no-op when it is cached or being read)."""
    IMAGES.get(("frame", spec.token, index), lambda: _opened(spec).read(index, shape), background=True)


def spline(spec: FrameSpec, frame: tuple, img: np.ndarray) -> core.BSplineImage:
    """Cubic B-spline coefficients of `frame`'s image `img`, prepared once per worker."""
    return IMAGES.get(("spline", spec.token, frame[1]), lambda: core.BSplineImage(img, 1)).result()


def brightness(spec: FrameSpec, base: tuple, cur: tuple, base_img: np.ndarray, cur_img: np.ndarray,
               roi: np.ndarray | None) -> tuple[float, float]:
    """Gain and offset mapping `cur`'s grey levels onto `base`'s (:func:`brightness_map`), once per pair."""
    return VALUES.get(("brightness", spec.token, base[1], cur[1]),
                      lambda: brightness_map(base_img, cur_img, roi)).result()


def texture(spec: FrameSpec, frame: tuple, img: np.ndarray) -> float:
    """The default texture threshold of `frame` as a base image (:func:`default_min_std`)."""
    return VALUES.get(("texture", spec.token, frame[1]), lambda: default_min_std(img)).result()


def drop(token: str) -> int:
    """Forget everything of run `token` (run on every worker by ``Client.run`` when a run ends)."""
    return IMAGES.drop(token) + VALUES.drop(token)


def tokens() -> set[str]:
    """The runs this worker holds something of (what :func:`drop` has not freed yet)."""
    return IMAGES.tokens() | VALUES.tokens()
