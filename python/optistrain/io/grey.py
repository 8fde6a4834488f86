"""Image files to grey levels: the one image reader and the one colour-to-grey rule of optistrain.

Every image that enters optistrain (frames of a sequence, the two images of ``optistrain match``,
calibration views, ROI masks) is read by :func:`read_image` and converted by :func:`to_grey`:

* a frame whose colour channels are all equal (a grey image stored as colour, e.g. by a video
  codec) is taken as that channel, exactly, in its own dtype;
* otherwise grey = 0.299 R + 0.587 G + 0.114 B (ITU-R BT.601 luma, OpenCV's ``COLOR_BGR2GRAY``
  weights), returned as float32 on the frame's grey-level scale (0-255 for 8-bit, 0-65535 for
  16-bit). An alpha channel is ignored.

Grey frames keep their dtype (uint8, uint16, float32 or float64); 12-bit data in 16-bit containers
keeps its full precision. TIFF files are decoded by tifffile (compressed ones through imagecodecs),
everything else by OpenCV.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["IMAGE_EXTENSIONS", "TIFF_EXTENSIONS", "ImageReadError", "read_image", "to_grey"]

IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")
TIFF_EXTENSIONS = (".tif", ".tiff")
_LUMA_RGB = np.array([0.299, 0.587, 0.114], dtype=np.float32)


class ImageReadError(ValueError):
    """An image file that does not exist or cannot be decoded; the message names the file, the
    format or codec, and what to do."""


def to_grey(img: np.ndarray, channel_order: str = "RGB") -> np.ndarray:
    """Convert a frame to 2-D grey levels by the module's rule (see the module docstring).

    Parameters
    ----------
    img : ndarray
        (H, W) grey or (H, W, C) colour frame, C = 1, 3 or 4.
    channel_order : {"RGB", "BGR"}
        Order of the colour channels (OpenCV decodes to BGR).
    """
    img = np.asarray(img)
    if img.ndim == 2:
        return img
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4):
        raise ValueError(f"expected a (H, W) grey or (H, W, 3|4) colour frame, got shape {img.shape}")
    if img.shape[2] == 1:
        return img[:, :, 0]
    colour = img[:, :, :3]
    if np.array_equal(colour[:, :, 0], colour[:, :, 1]) and np.array_equal(colour[:, :, 0], colour[:, :, 2]):
        return np.ascontiguousarray(colour[:, :, 0])
    weights = _LUMA_RGB if channel_order == "RGB" else _LUMA_RGB[::-1]
    return np.tensordot(colour.astype(np.float32), weights, axes=([2], [0]))


def read_image(path) -> np.ndarray:
    """Read one image file as a 2-D grey-level array (the first page of a multi-page TIFF).

    Parameters
    ----------
    path : str or PathLike
        PNG, TIFF (any compression imagecodecs decodes: LZW, Deflate, ZSTD, PackBits, JPEG), BMP
        or JPEG file.

    Returns
    -------
    (H, W) ndarray
        Grey levels in the file's dtype (colour converted by :func:`to_grey`).

    Raises
    ------
    ImageReadError
        If the file does not exist or cannot be decoded (the message says why and what to do).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageReadError(f"{path}: no such image file")
    if path.lower().endswith(TIFF_EXTENSIONS):
        img = _read_tiff(path)
        return to_grey(img, "RGB")
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        kind = os.path.splitext(path)[1].lstrip(".").upper() or "image"
        raise ImageReadError(f"{path}: OpenCV cannot decode it as {kind} (damaged, empty or not an image file); "
                             "convert it to PNG or TIFF")
    return to_grey(img, "BGR")


def _read_tiff(path: str) -> np.ndarray:
    import tifffile

    try:
        return tifffile.imread(path, key=0)
    except Exception as exc:  # noqa: BLE001 - every decoding failure gets a message of its own
        raise ImageReadError(_tiff_failure(path, exc)) from None


def _tiff_failure(path: str, exc: Exception) -> str:
    """Why tifffile could not decode `path`, in words a user can act on."""
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            compression = getattr(page.compression, "name", str(page.compression))
    except Exception:  # noqa: BLE001 - not even the header is readable
        return f"{path}: not a readable TIFF file ({type(exc).__name__}: {exc})"
    if "imagecodecs" in str(exc):
        return (f"{path}: TIFF with {compression} compression needs the imagecodecs package to decode "
                "(pip install imagecodecs)")
    return f"{path}: cannot decode this TIFF ({compression} compression): {type(exc).__name__}: {exc}"
