"""float32 frame buffers reused across a sequence's frames.

Converting each 8- or 16-bit frame to float32 into a fresh array costs more than the conversion:
every new array of a large frame is fresh memory the kernel must fault in and zero (at 24 Mpx,
96 MB a frame; ``perf`` showed it as 6 % of a tracking run's CPU time, see
``bench/results/track.md``). The tracking loop holds at most a base image, the frame being matched
and the one being read ahead, so a few buffers serve a whole sequence. A buffer is reused only
when nothing but this pool refers to it (its reference count), so an image the tracker keeps (a
base) or anyone else holds is never overwritten.
"""

from __future__ import annotations

import sys
import threading

import numpy as np

__all__ = ["FrameBuffers"]


class FrameBuffers:
    """Up to `capacity` float32 arrays of one shape, handed out again once no one else holds them.

    Parameters
    ----------
    shape : (rows, cols)
        The frames' shape.
    capacity : int
        Buffers kept for reuse; when all are in use a new array is made and not kept.
    """

    # Only integer frames take this path: their float32 values are exact, so converting into a
    # reused buffer gives the very pixels np.asarray(frame, np.float32) gives (as_image).
    DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16))

    def __init__(self, shape: tuple[int, int], capacity: int = 4):
        self.shape = tuple(shape)
        self.capacity = int(capacity)
        self._buffers: list[np.ndarray] = []
        self._lock = threading.Lock()
        # The reference count of a buffer that only the list holds, as _references sees it
        # (calibrated, not assumed: it differs between Python versions).
        self._unheld = _references([np.empty(0, np.float32)], 0)

    def accepts(self, frame) -> bool:
        """Whether `frame` can be converted here: a plain 2-D uint8/uint16 array of the shape."""
        return (type(frame) is np.ndarray and frame.dtype in self.DTYPES and frame.shape == self.shape)

    def converted(self, frame: np.ndarray) -> np.ndarray:
        """`frame` as C-contiguous float32, in a free buffer (or a new array if none is free)."""
        out = self._free()
        np.copyto(out, frame, casting="safe")
        return out

    def _free(self) -> np.ndarray:
        with self._lock:
            for i in range(len(self._buffers)):
                if _references(self._buffers, i) <= self._unheld:
                    return self._buffers[i]
            buffer = np.empty(self.shape, np.float32)
            if len(self._buffers) < self.capacity:
                self._buffers.append(buffer)
            return buffer


def _references(buffers: list, i: int) -> int:
    return sys.getrefcount(buffers[i])
