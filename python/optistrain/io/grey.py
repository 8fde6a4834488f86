"""Image files to grey levels: the one image reader and the one colour-to-grey rule of optistrain.

Every image that enters optistrain (frames of a sequence, the two images of ``optistrain match``,
calibration views, ROI masks, video frames) is decoded by a well-kept library and converted by
:func:`grey_frame`:

* a frame whose colour channels are all equal (a grey image stored as colour, e.g. by a video
  codec) is taken as that channel, exactly, in its own dtype;
* otherwise grey = 0.299 R + 0.587 G + 0.114 B (ITU-R BT.601 luma, OpenCV's ``COLOR_BGR2GRAY``
  weights), returned as float32 on the frame's grey-level scale (0-255 for 8-bit, 0-65535 for
  16-bit). An alpha channel is ignored.

Grey frames keep their dtype (uint8, uint16, float32 or float64); 12-bit data (in 16-bit containers
or packed 12-bit TIFF) keeps its full precision. Other integer dtypes (int16, int32, 1-bit) become
float32. Which library decodes a file is decided by its content, not its name:

* TIFF (classic and BigTIFF; any compression imagecodecs decodes: LZW, Deflate, ZSTD, PackBits,
  JPEG, ...; strips or tiles; palette, planar RGB) by tifffile;
* everything else (PNG, JPEG, BMP, ...) by OpenCV, and by Pillow where OpenCV cannot (Pillow also
  says why a file is damaged).

A file that cannot be decoded raises :class:`ImageReadError` naming the file, its format or codec,
and what to install or convert.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["IMAGE_EXTENSIONS", "TIFF_EXTENSIONS", "ImageReadError", "grey_frame", "is_tiff", "open_tiff",
           "read_image", "read_tiff_page", "to_grey"]

IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")
TIFF_EXTENSIONS = (".tif", ".tiff")
_LUMA_RGB = np.array([0.299, 0.587, 0.114], dtype=np.float32)
_TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")   # classic and BigTIFF, both byte orders
_CONVERT = "convert it to an uncompressed TIFF or a PNG"
# First bytes of the formats a lab gives (to name the format of a file no decoder can read).
_SIGNATURES = {b"\x89PNG": "PNG", b"\xff\xd8\xff": "JPEG", b"BM": "BMP", b"GIF8": "GIF", b"RIFF": "RIFF (WebP?)"}


class ImageReadError(ValueError):
    """An image file that does not exist or cannot be decoded; the message names the file, the
    format or codec, and what to do."""


def to_grey(img: np.ndarray, channel_order: str = "RGB") -> np.ndarray:
    """Convert a frame to 2-D grey levels by the module's rule (see the module docstring).

    Parameters
    ----------
    img : ndarray
        (H, W) grey, (H, W, 2) grey + alpha or (H, W, 3|4) colour (+ alpha) frame.
    channel_order : {"RGB", "BGR"}
        Order of the colour channels (OpenCV decodes to BGR).
    """
    img = np.asarray(img)
    if img.ndim == 2:
        return img
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"expected a (H, W) grey or (H, W, 3|4) colour frame, got shape {img.shape}")
    if img.shape[2] <= 2:  # grey, or grey + alpha
        return np.ascontiguousarray(img[:, :, 0])
    colour = img[:, :, :3]
    if np.array_equal(colour[:, :, 0], colour[:, :, 1]) and np.array_equal(colour[:, :, 0], colour[:, :, 2]):
        return np.ascontiguousarray(colour[:, :, 0])
    weights = _LUMA_RGB if channel_order == "RGB" else _LUMA_RGB[::-1]
    return np.tensordot(colour.astype(np.float32), weights, axes=([2], [0]))


def grey_frame(img, channel_order: str = "RGB") -> np.ndarray:
    """A decoded image as the 2-D grey frame optistrain computes on: :func:`to_grey`, then the
    dtype rule (uint8, uint16, float32, float64 kept; other integers and booleans to float32, exact
    up to 2**24).

    Raises
    ------
    ValueError
        If it is not a non-empty 2-D grey or colour image of a real dtype.
    """
    if img is None:
        raise ValueError("no image data")
    frame = to_grey(img, channel_order)
    if not frame.dtype.isnative:  # e.g. big-endian data: the same values in the machine's byte order
        frame = frame.astype(frame.dtype.newbyteorder("="))
    if frame.size == 0:
        raise ValueError(f"is empty (shape {frame.shape})")
    if frame.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        if frame.dtype.kind in "iub" or frame.dtype == np.float16:
            frame = frame.astype(np.float32)
        else:
            raise ValueError(f"unsupported dtype {frame.dtype} (expected integer or real grey levels)")
    return frame


def is_tiff(path) -> bool:
    """Whether the file starts like a TIFF or BigTIFF file (whatever its name)."""
    with open(path, "rb") as f:
        return f.read(4) in _TIFF_MAGIC


def read_image(path) -> np.ndarray:
    """Read one image file as a 2-D grey-level array (the first page of a multi-page TIFF).

    Parameters
    ----------
    path : str or PathLike
        TIFF (see the module docstring), PNG (8/16-bit), JPEG, BMP, or any other format OpenCV or
        Pillow decodes; the decoder is chosen by the file's content.

    Returns
    -------
    (H, W) ndarray
        Grey levels (see :func:`grey_frame`).

    Raises
    ------
    ImageReadError
        If the file does not exist or cannot be decoded (the message says why and what to do).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageReadError(f"{path}: no such image file")
    if os.path.getsize(path) == 0:
        raise ImageReadError(f"{path}: empty file (0 bytes), not an image")
    if is_tiff(path):
        with open_tiff(path) as tif:
            return read_tiff_page(tif, 0, path)
    img, order, decoder = _decode_other(path)
    try:
        return grey_frame(img, order)
    except ValueError as err:
        raise ImageReadError(f"{path}: {decoder} decoded it, but {err}") from None


# ---------------------------------------------------------------------------------------------
# TIFF: tifffile, with imagecodecs for the compressed ones
# ---------------------------------------------------------------------------------------------

def open_tiff(path):
    """A ``tifffile.TiffFile`` of `path` (a context manager), or an :class:`ImageReadError`
    naming the file."""
    import tifffile

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ImageReadError(f"{path}: no such TIFF file")
    if os.path.getsize(path) == 0:
        raise ImageReadError(f"{path}: empty file (0 bytes), not a TIFF file")
    try:
        tif = tifffile.TiffFile(path)
    except Exception as exc:  # noqa: BLE001 - every header failure gets a message of its own
        with open(path, "rb") as f:
            head = f.read(8)
        if head[:4] not in _TIFF_MAGIC:
            raise ImageReadError(f"{path}: not a TIFF file (it starts with {head!r}; a TIFF starts with "
                                 "b'II*\\x00' or b'MM\\x00*')") from None
        raise ImageReadError(f"{path}: damaged TIFF header ({type(exc).__name__}: {exc})") from None
    if len(tif.pages) == 0:
        tif.close()
        raise ImageReadError(f"{path}: TIFF file without a readable page (truncated or damaged)")
    return tif


def read_tiff_page(tif, index: int, path=None) -> np.ndarray:
    """Page `index` of an open TIFF file as a 2-D grey frame (:func:`grey_frame`).

    Palette pages are looked up in their colour map (8-bit when the map holds 8-bit levels),
    planar (separate-plane) RGB is interleaved, MINISWHITE is inverted to grey levels; 3-D volume
    pages, CMYK and raw colour-filter-array pages are refused.

    Raises
    ------
    ImageReadError
        Naming the file, the page, its compression, and what to install or convert.
    """
    path = os.fspath(path if path is not None else tif.filehandle.path)
    where = f"{path}" + (f" (page {index})" if len(tif.pages) > 1 else "")
    try:
        page = tif.pages[index]
    except Exception as exc:  # noqa: BLE001 - a damaged page chain
        raise ImageReadError(f"{where}: damaged TIFF, the page cannot be read ({type(exc).__name__}: {exc})") from None
    key = page.keyframe
    compression = _name(key.compression).replace("NONE", "no")
    photometric = _name(key.photometric)
    if getattr(key, "imagedepth", 1) > 1:
        raise ImageReadError(f"{where}: a 3-D volume page (depth {key.imagedepth}, shape {key.shape}), not a 2-D "
                             "image; save the slices as separate pages or files")
    if photometric in ("SEPARATED", "CFA", "CIELAB", "ICCLAB", "ITULAB", "LOGL", "LOGLUV"):
        what = {"SEPARATED": "CMYK", "CFA": "raw colour-filter-array (Bayer)"}.get(photometric, photometric)
        raise ImageReadError(f"{where}: {what} TIFF data cannot be taken as grey levels; "
                             "export grey (or RGB) images from the camera software")
    try:
        img = page.asarray()
    except Exception as exc:  # noqa: BLE001 - every decoding failure gets a message of its own
        raise ImageReadError(_tiff_failure(where, compression, exc)) from None
    samples = int(getattr(key, "samplesperpixel", 1))
    if photometric == "PALETTE" and key.colormap is not None:
        img = np.moveaxis(np.take(_palette_levels(key.colormap), img, axis=1), 0, -1)  # (H, W, 3)
    elif samples > 1 and _name(key.planarconfig) == "SEPARATE" and img.ndim == 3 and img.shape[0] == samples:
        img = np.moveaxis(img, 0, -1)
    elif photometric == "MINISWHITE" and img.dtype.kind == "u":
        img = (2 ** int(key.bitspersample) - 1 - img).astype(img.dtype)
    try:
        return grey_frame(img, "RGB")
    except ValueError as err:
        raise ImageReadError(f"{where}: {compression} TIFF page of shape {img.shape} {img.dtype}: {err}") from None


def _name(value) -> str:
    return getattr(value, "name", str(value))


def _palette_levels(colormap: np.ndarray) -> np.ndarray:
    """A TIFF colour map (always 16-bit in the file) as the 8-bit levels it was made from, when it
    holds 8-bit levels scaled by 257 or 256 (or stored unscaled); else as is."""
    cm = np.asarray(colormap)
    for factor in (257, 256, 1):
        if cm.max() <= 255 * factor and not np.any(cm % factor):
            return (cm // factor).astype(np.uint8)
    return cm


def _tiff_failure(where: str, compression: str, exc: Exception) -> str:
    """Why tifffile could not decode a page, in words a user can act on."""
    codec_missing = isinstance(exc, ImportError) or "imagecodecs" in str(exc)
    if codec_missing:
        try:
            import imagecodecs
        except ImportError:
            return (f"{where}: TIFF with {compression} compression; decoding it needs the imagecodecs package, "
                    f"which is not installed (pip install imagecodecs), or {_CONVERT}")
        return (f"{where}: TIFF with {compression} compression; this imagecodecs ({imagecodecs.__version__}) has "
                f"no decoder for it ({type(exc).__name__}: {exc}); upgrade imagecodecs or {_CONVERT}")
    return (f"{where}: cannot decode this TIFF ({compression} compression; truncated or damaged?): "
            f"{type(exc).__name__}: {exc}")


# ---------------------------------------------------------------------------------------------
# Everything else: OpenCV, then Pillow
# ---------------------------------------------------------------------------------------------

def _decode_other(path: str) -> tuple[np.ndarray, str, str]:
    """(image, channel order, decoder name) of a non-TIFF file, or an ImageReadError."""
    import cv2

    data = np.fromfile(path, dtype=np.uint8)   # imdecode: no trouble with non-ASCII paths
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is not None:
        return img, "BGR", "OpenCV"
    from PIL import Image, UnidentifiedImageError

    kind = os.path.splitext(path)[1].lstrip(".").upper() or "image"
    try:
        with Image.open(path) as im:
            im.load()
            fmt = im.format or kind
            return _pillow_array(im), "RGB", f"Pillow ({fmt})"
    except UnidentifiedImageError:
        head = bytes(data[:8])
        fmt = next((name for sig, name in _SIGNATURES.items() if head.startswith(sig)), None)
        if fmt is not None:
            raise ImageReadError(f"{path}: damaged {fmt} file: OpenCV and Pillow cannot decode it; re-export it, "
                                 f"or {_CONVERT}") from None
        raise ImageReadError(f"{path}: not an image file that OpenCV or Pillow can decode (it starts with "
                             f"{head!r}); give PNG, TIFF, BMP or JPEG files") from None
    except Exception as exc:  # noqa: BLE001 - Pillow says why (e.g. "image file is truncated")
        raise ImageReadError(f"{path}: cannot decode this {kind} file (damaged or truncated?): "
                             f"{type(exc).__name__}: {exc}; re-export it, or {_CONVERT}") from None


def _pillow_array(im) -> np.ndarray:
    """A Pillow image as an array of its grey levels or RGB(A) colours."""
    if im.mode in ("1", "L", "LA", "I", "F", "RGB", "RGBA") or im.mode.startswith("I;16"):
        return np.asarray(im)
    return np.asarray(im.convert("RGBA" if "A" in im.mode or "transparency" in im.info else "RGB"))
