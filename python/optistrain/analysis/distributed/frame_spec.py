"""Where a cluster worker finds a sequence's frames and how it prepares them: plain, picklable
data sent with every task instead of pixels."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ...io.frames import FrameError, FrameSource, ImageFolder, TiffStack, read_frames
from ..calibration import Calibration
from ..images import prepare_frame

__all__ = ["FrameSpec", "OpenSequence", "readable_by_workers"]


def readable_by_workers(frames, source: FrameSource) -> bool:
    """Whether the workers can read `frames` themselves: a path (folder, glob or TIFF stack: random
    access by index), as opposed to arrays, iterators or a video (decoded in order)."""
    return isinstance(frames, (str, os.PathLike)) and isinstance(source, (ImageFolder, TiffStack))


@dataclass(frozen=True)
class FrameSpec:
    """A sequence as the workers see it.

    Attributes
    ----------
    token : str
        Identifies the run (the key of its frames in the workers' caches).
    path : str or None
        Folder, glob or TIFF stack the workers read (``read_frames(path, pattern)``); None when
        the client sends the frames.
    pattern : str or None
        Glob inside the folder.
    length : int or None
        Number of frames (a worker that finds another number refuses: the folder changed).
    calibration : dict or None
        :meth:`Calibration.to_dict` of the undistortion applied to every frame.
    prefilter : float
        Gaussian prefilter sigma, px.
    """

    token: str
    path: str | None
    pattern: str | None
    length: int | None
    calibration: dict | None
    prefilter: float

    def open(self) -> OpenSequence:
        """The sequence on this machine (its frame source checked against the client's)."""
        source = read_frames(self.path, self.pattern)
        if self.length is not None and source.length() != self.length:
            raise FrameError(0, str(self.path), f"this worker finds {source.length()} frames, the client "
                             f"{self.length} (is the storage shared, and unchanged during the run?)")
        calibration = None if self.calibration is None else Calibration.from_dict(self.calibration)
        return OpenSequence(self, source, calibration)


@dataclass
class OpenSequence:
    """A :class:`FrameSpec` opened on a worker: its frame source and calibration (whose
    undistortion maps are computed once)."""

    spec: FrameSpec
    source: FrameSource
    calibration: Calibration | None

    def read(self, index: int, shape: tuple[int, int] | None) -> np.ndarray:
        """Frame `index`, prepared as the tracking loop prepares it
        (:func:`~optistrain.analysis.images.prepare_frame`), checked against the sequence's
        `shape` (None: not known yet)."""
        frame = self.source.read(index)
        name = self.source.name(index)
        if shape is not None and frame.shape != tuple(shape):
            raise FrameError(index, name, f"shape {frame.shape} differs from the sequence's {tuple(shape)}")
        return prepare_frame(frame, self.calibration, self.spec.prefilter, f"frame {index} ({name})")
