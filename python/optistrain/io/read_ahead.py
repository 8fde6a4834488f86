"""Read one item ahead in a background thread: while the caller works on item t (matching a frame,
in a native core that releases the GIL), item t + 1 is read and prepared (decoded, converted to
float32, undistorted, prefiltered: file readers, numpy and OpenCV release the GIL too).

At most one item is ahead of the caller, so memory holds one more prepared frame than without it,
whatever the length of the sequence. Items come in order and each is made by the same function as
without read-ahead, so results are unchanged bit for bit. The cluster path reads ahead on its
workers instead (:func:`optistrain.analysis.distributed.frame_cache.prefetch`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Generic, TypeVar

__all__ = ["ReadAhead"]

T = TypeVar("T")


class ReadAhead(Generic[T]):
    """Calls ``produce()`` in a background thread, one call ahead of :meth:`next`.

    Parameters
    ----------
    produce : callable
        Returns the next item, or None at the end; what it raises is raised by the :meth:`next`
        that would have returned its item (nothing more is produced after it).
    background : bool
        False: no thread, :meth:`next` calls `produce` itself (same items, same errors).

    Attributes
    ----------
    waited : float
        Seconds :meth:`next` spent waiting for items (the production time that was not hidden).
    """

    def __init__(self, produce: Callable[[], T | None], background: bool = True, name: str = "optistrain-read-ahead"):
        self._produce = produce
        self._pool = ThreadPoolExecutor(1, thread_name_prefix=name) if background else None
        self._done = False
        self.waited = 0.0
        self._pending: Future | None = self._pool.submit(produce) if background else None

    def next(self) -> T | None:
        """The next item (None at the end); starts producing the one after it."""
        if self._done:
            return None
        clock = time.perf_counter()
        try:
            if self._pool is None:
                item = self._produce()
            else:
                pending, self._pending = self._pending, None
                item = pending.result()
        except BaseException:
            self._done = True
            raise
        finally:
            self.waited += time.perf_counter() - clock
        if item is None:
            self._done = True
        elif self._pool is not None:
            self._pending = self._pool.submit(self._produce)
        return item

    def close(self) -> None:
        """Stop: an item being produced is finished and dropped, none is started after it."""
        self._done = True
        if self._pool is not None:
            if self._pending is not None:
                self._pending.cancel()
                self._pending = None
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> ReadAhead[T]:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
