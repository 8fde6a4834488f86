"""Frame sources for long sequences (method.md §6): folders of images, multi-page TIFF files,
videos and in-memory sequences, read lazily so that memory stays bounded by a few frames.

Every source yields 2-D grey-level frames made by the one rule of :mod:`optistrain.io.grey`
(:func:`~optistrain.io.grey.grey_frame`: colour to BT.601 luma, grey frames keep their dtype);
image files and TIFF pages are decoded by its reader, so a frame that cannot be decoded names the
file, the codec and what to do.
In-memory frames that are numpy masked arrays stay masked arrays (a colour pixel is masked where
any channel is), so that tracking can leave the masked pixels out.
"""

from __future__ import annotations

import glob as _glob
import hashlib
import os
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .grey import (IMAGE_EXTENSIONS, TIFF_EXTENSIONS, ImageReadError, grey_frame, open_tiff, read_image,
                   read_tiff_page, to_grey)

VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".webm", ".wmv", ".mpg", ".mpeg")


class FrameError(ValueError):
    """A frame could not be read, or does not fit the sequence.

    Attributes
    ----------
    index : int
        Index of the frame in the sequence (0-based).
    name : str
        Name of the frame (file name, page or video position).
    """

    def __init__(self, index: int, name: str, reason: str):
        self.index, self.name, self.reason = int(index), str(name), str(reason)
        super().__init__(f"frame {self.index} ({self.name}): {self.reason}")

    def __reduce__(self):  # picklable (raised on a cluster worker, re-raised on the client)
        return type(self), (self.index, self.name, self.reason)


def natural_key(text: str) -> list:
    """Sort key for natural order: ``img2.png`` before ``img10.png``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", text)]


class FrameSource:
    """A sequence of grey frames, read lazily.

    Iterating yields ``(index, name, timestamp, frame)``: the 0-based index, a name (file name,
    page, or position), a timestamp in seconds (NaN where the source has none) and the 2-D frame.
    Every frame is checked against the shape of frame 0; a frame that cannot be read or has another
    shape raises :class:`FrameError` naming it.

    Attributes
    ----------
    description : str
        What the frames come from (recorded in results files).
    seekable : bool
        Whether :meth:`read` gives random access by index.
    """

    description = "frames"
    seekable = False

    def __len__(self) -> int:  # pragma: no cover - overridden where known
        raise TypeError(f"{type(self).__name__} has no known length")

    def length(self) -> int | None:
        """Number of frames, or None when unknown (an iterator)."""
        try:
            return len(self)
        except TypeError:
            return None

    def _items(self, start: int) -> Iterator[tuple[str, float, np.ndarray]]:
        raise NotImplementedError

    def read(self, index: int) -> np.ndarray:
        """Frame `index` (random access; only where `seekable`)."""
        raise TypeError(f"{type(self).__name__} has no random access")

    def iter_from(self, start: int = 0) -> Iterator[tuple[int, str, float, np.ndarray]]:
        """Iterate from frame `start` (earlier frames are skipped: read or decoded, not returned)."""
        shape = None
        for index, (name, stamp, frame) in enumerate(self._items(start), start=start):
            frame = self._check(index, name, frame)
            if shape is None:
                shape = self._shape or frame.shape
                self._shape = shape
            if frame.shape != shape:
                raise FrameError(index, name, f"shape {frame.shape} differs from the sequence's {shape}")
            yield index, name, stamp, frame

    _shape: tuple[int, int] | None = None

    def __iter__(self):
        return self.iter_from(0)

    @staticmethod
    def _check(index: int, name: str, frame) -> np.ndarray:
        if frame is None:
            raise FrameError(index, name, "could not be read")
        if isinstance(frame, np.ma.MaskedArray):
            mask = np.ma.getmaskarray(frame)
            grey = FrameSource._check(index, name, np.ma.getdata(frame))
            if mask.ndim == 3:
                mask = mask.any(axis=2)
            return np.ma.MaskedArray(grey, mask=mask) if mask.any() else grey
        try:
            return grey_frame(frame)
        except ValueError as err:
            raise FrameError(index, name, str(err)) from None


class ImageFolder(FrameSource):
    """Image files (PNG, TIFF, BMP, JPEG; 8- or 16-bit) in natural sort order.

    Parameters
    ----------
    files : list of str
        The files, in sequence order.
    description : str
        Folder or pattern they were found with.
    """

    seekable = True

    def __init__(self, files: list[str], description: str):
        if not files:
            raise ValueError(f"no image files found: {description}")
        self.files = list(files)
        self.description = description

    @classmethod
    def from_folder(cls, folder, pattern: str | None = None) -> ImageFolder:
        """Files of `folder` matching the glob `pattern` (default: every image extension)."""
        folder = str(folder)
        if pattern is None:
            names = [n for n in os.listdir(folder) if n.lower().endswith(IMAGE_EXTENSIONS)]
        else:
            names = [os.path.basename(p) for p in _glob.glob(os.path.join(_glob.escape(folder), pattern))]
        files = [os.path.join(folder, n) for n in sorted(names, key=natural_key)]
        return cls([f for f in files if os.path.isfile(f)], os.path.join(folder, pattern or "*"))

    @classmethod
    def from_glob(cls, pattern: str) -> ImageFolder:
        """Files matching a glob pattern such as ``"run3/img_*.png"``, natural order."""
        return cls(sorted((p for p in _glob.glob(pattern) if os.path.isfile(p)), key=natural_key), pattern)

    def __len__(self) -> int:
        return len(self.files)

    def name(self, index: int) -> str:
        return os.path.basename(self.files[index])

    def _load(self, index: int) -> np.ndarray:
        try:
            return read_image(self.files[index])
        except ImageReadError as err:
            raise FrameError(index, self.name(index), str(err)) from None

    def read(self, index: int) -> np.ndarray:
        return self._check(index, self.name(index), self._load(index))

    def _items(self, start):
        for index in range(start, len(self.files)):
            yield self.name(index), float("nan"), self._load(index)


class TiffStack(FrameSource):
    """The pages of a multi-page TIFF or BigTIFF file, one frame per page, decoded by
    :func:`optistrain.io.grey.read_tiff_page` (one page at a time; the file is open only while
    frames are being read)."""

    seekable = True

    def __init__(self, path):
        self.path = str(path)
        self.description = self.path
        with open_tiff(self.path) as tif:
            self._pages = len(tif.pages)

    def __len__(self) -> int:
        return self._pages

    def name(self, index: int) -> str:
        return f"{os.path.basename(self.path)}[page {index}]"

    def _page(self, tif, index: int) -> np.ndarray:
        try:
            return read_tiff_page(tif, index, self.path)
        except ImageReadError as err:
            raise FrameError(index, self.name(index), str(err)) from None

    def read(self, index: int) -> np.ndarray:
        with open_tiff(self.path) as tif:
            return self._check(index, self.name(index), self._page(tif, index))

    def _items(self, start):
        with open_tiff(self.path) as tif:
            for index in range(start, self._pages):
                yield self.name(index), float("nan"), self._page(tif, index)


class Video(FrameSource):
    """The frames of a video file, decoded in order by OpenCV (its FFmpeg backend: FFV1, MJPG,
    MPEG-4, H.264, ... as far as the OpenCV build has the decoder).

    The container's frame count is taken as the length (a container that announces none is
    decoded once through to count its frames); a video that ends before it (truncated file)
    raises :class:`FrameError` for the first missing frame. Timestamps are the decoder's positions
    in seconds. Reading from frame k decodes (and discards) the k frames before it, as seeking is
    not frame-exact for every codec. Colour frames become grey by the rule of
    :mod:`optistrain.io.grey`.
    """

    def __init__(self, path):
        import cv2

        self.path = str(path)
        self.description = self.path
        if not os.path.isfile(self.path):
            raise FileNotFoundError(f"video file not found: {self.path}")
        if os.path.getsize(self.path) == 0:
            raise ValueError(f"{self.path}: empty file (0 bytes), not a video")
        cap = cv2.VideoCapture(self.path, cv2.CAP_FFMPEG)
        try:
            if not cap.isOpened():
                raise ValueError(f"{self.path}: OpenCV cannot open it as a video (damaged, not a video, or a "
                                 f"container its FFmpeg does not read); {_CONVERT_VIDEO}")
            self.codec = _fourcc(cap)
            self._count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            ok, _ = cap.read()
            if not ok:
                raise ValueError(f"{self.path}: OpenCV opens it but cannot decode its first frame (codec "
                                 f"{self.codec!r}: no decoder for it in this OpenCV build?); {_CONVERT_VIDEO}")
            if self._count <= 0:  # no count in the container: count by decoding
                self._count = 1
                while cap.grab():
                    self._count += 1
        finally:
            cap.release()

    def __len__(self) -> int:
        return self._count

    def name(self, index: int) -> str:
        return f"{os.path.basename(self.path)}#{index}"

    def _items(self, start):
        import cv2

        cap = cv2.VideoCapture(self.path, cv2.CAP_FFMPEG)
        try:
            for index in range(self._count):
                ok = cap.grab() if index < start else None
                if ok is None:
                    ok, img = cap.read()
                if not ok:
                    raise FrameError(index, self.name(index), f"cannot be decoded (codec {self.codec!r}): the video "
                                     f"ends early (truncated?); its header announces {self._count} frames")
                if index < start:
                    continue
                stamp = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                yield self.name(index), stamp, to_grey(img, "BGR")
        finally:
            cap.release()


_CONVERT_VIDEO = ("convert it to an image folder (e.g. ffmpeg -i VIDEO frames/f_%05d.png) "
                  "or to an FFV1 or MJPG AVI")


def _fourcc(cap) -> str:
    """The codec's four-character code of an open VideoCapture (e.g. 'FFV1', 'avc1')."""
    import cv2

    code = int(cap.get(cv2.CAP_PROP_FOURCC))
    text = "".join(chr((code >> (8 * k)) & 0xFF) for k in range(4))
    return text if text.isprintable() and text.strip() else f"0x{code:08x}"


class ArraySequence(FrameSource):
    """An in-memory sequence of 2-D arrays (list, tuple or (T, H, W) array): random access."""

    seekable = True
    description = "array sequence"

    def __init__(self, frames):
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    def read(self, index: int) -> np.ndarray:
        return self._check(index, f"frame {index}", np.asanyarray(self.frames[index]))

    def _items(self, start):
        for index in range(start, len(self.frames)):
            yield f"frame {index}", float("nan"), np.asanyarray(self.frames[index])


class IteratorSource(FrameSource):
    """Frames from a Python iterable (e.g. a generator), read once, in order."""

    description = "iterator"

    def __init__(self, iterable: Iterable, length: int | None = None):
        self.iterable = iterable
        self._length = length

    def __len__(self) -> int:
        if self._length is None:
            raise TypeError("an iterator has no known length")
        return self._length

    def _items(self, start):
        for index, frame in enumerate(self.iterable):
            if index >= start:
                yield f"frame {index}", float("nan"), np.asanyarray(frame)


def frame_digest(frame: np.ndarray) -> str:
    """SHA-256 (hex) of a frame's shape, dtype and values (and mask): recorded for frame 0 in a
    results file, so that resuming on other frames is refused."""
    data = np.ascontiguousarray(np.ma.getdata(frame))
    h = hashlib.sha256(f"{data.shape}|{data.dtype.str}|".encode())
    h.update(data.reshape(-1).view(np.uint8))
    if isinstance(frame, np.ma.MaskedArray):
        h.update(np.packbits(np.ma.getmaskarray(frame)).tobytes())
    return h.hexdigest()


def read_frames(source, pattern: str | None = None) -> FrameSource:
    """Open a sequence of frames.

    Parameters
    ----------
    source : str, Path, sequence, iterable or FrameSource
        * a folder: its image files (PNG/TIFF/BMP/JPEG, 8/16-bit) in natural sort order, filtered
          by `pattern` when given (e.g. ``"cam0_*.tif"``);
        * a glob pattern (contains ``*``, ``?`` or ``[``): the matching files, natural order;
        * a ``.tif``/``.tiff`` file: its pages (a multi-page stack; one page is one frame);
        * a video file (``.avi``, ``.mp4``, ...): its frames, decoded by OpenCV;
        * a list/tuple of 2-D arrays or a (T, H, W) array: random access in memory;
        * any other iterable of 2-D arrays (a generator): read once, in order;
        * a :class:`FrameSource`: returned as is.
    pattern : str, optional
        Glob pattern inside a folder.

    Returns
    -------
    FrameSource
    """
    if isinstance(source, FrameSource):
        return source
    if isinstance(source, (str, Path)):
        text = str(source)
        if os.path.isdir(text):
            return ImageFolder.from_folder(text, pattern)
        if pattern is not None:
            raise ValueError(f"pattern is only used with a folder; {text!r} is not a folder")
        if any(c in os.path.basename(text) for c in "*?["):
            return ImageFolder.from_glob(text)
        if not os.path.exists(text):
            raise FileNotFoundError(f"no such folder or file: {text}")
        lower = text.lower()
        if lower.endswith(TIFF_EXTENSIONS):
            return TiffStack(text)
        if lower.endswith(VIDEO_EXTENSIONS):
            return Video(text)
        raise ValueError(f"{text}: not a folder, TIFF stack or video (extensions {VIDEO_EXTENSIONS})")
    if isinstance(source, np.ndarray):
        if source.ndim not in (3, 4):
            raise ValueError(f"an array of frames must be (T, H, W) or (T, H, W, C), got shape {source.shape}")
        return ArraySequence(source)
    if isinstance(source, (list, tuple)):
        return ArraySequence(source)
    if isinstance(source, Iterable):
        return IteratorSource(source)
    raise TypeError(f"frames must be a folder, file, pattern, sequence or iterable of arrays, "
                    f"got {type(source).__name__}")
