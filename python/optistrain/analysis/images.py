"""Validation of input images: what the core accepts, and clear errors for everything else."""

from __future__ import annotations

import numpy as np

from .masks import filled

ACCEPTED_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)


def as_image(img, name: str = "image") -> np.ndarray:
    """Return `img` as a C-contiguous float32 2-D array, validating it.

    Parameters
    ----------
    img : array_like
        2-D grey-level image, dtype uint8, uint16, float32 or float64. float32 C-contiguous
        input is returned as is (no copy). A masked array's masked pixels are set to the mean of
        the others (:func:`optistrain.analysis.masks.filled`; the caller reads the mask first).
    name : str
        Name used in error messages.

    Raises
    ------
    TypeError
        If `img` is not a numpy array of an accepted dtype.
    ValueError
        If it is not 2-D, is empty, or holds NaN or infinite values.
    """
    if not isinstance(img, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(img).__name__}")
    if isinstance(img, np.ma.MaskedArray) and img.dtype in ACCEPTED_DTYPES and img.ndim == 2 and img.size:
        img = filled(img, name)
    if img.dtype not in ACCEPTED_DTYPES:
        raise TypeError(f"{name} must have dtype uint8, uint16, float32 or float64, got {img.dtype}")
    if img.ndim != 2:
        extra = " (colour images: convert to grey first)" if img.ndim == 3 else ""
        raise ValueError(f"{name} must be a 2-D grey-level array, got shape {img.shape}{extra}")
    if img.size == 0:
        raise ValueError(f"{name} is empty (shape {img.shape})")
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return np.ascontiguousarray(img, dtype=np.float32)


def as_pair(ref, cur) -> tuple[np.ndarray, np.ndarray]:
    """Validate a reference/current pair: both images valid and of the same shape."""
    a, b = as_image(ref, "ref"), as_image(cur, "cur")
    if a.shape != b.shape:
        raise ValueError(f"ref and cur must have the same shape, got {a.shape} and {b.shape}")
    return a, b


def as_roi(roi, shape: tuple[int, int]) -> np.ndarray | None:
    """Validate an optional region-of-interest mask: a boolean image of the given shape."""
    if roi is None:
        return None
    roi = np.asarray(roi)
    if roi.dtype != bool:
        raise TypeError(f"roi must be a boolean array, got dtype {roi.dtype}")
    if roi.shape != tuple(shape):
        raise ValueError(f"roi must have the image shape {tuple(shape)}, got {roi.shape}")
    return roi


def prepare_frame(frame, calibration, prefilter_sigma: float, name: str = "frame") -> np.ndarray:
    """A frame as matching uses it: undistorted with `calibration` (None: as it is), validated as
    float32 (:func:`as_image`, `name` in its errors), Gaussian-prefiltered (:func:`prefilter`).

    The one preparation of a sequence's frames, wherever they are read (the tracking loop, or a
    cluster worker reading them itself), so both see the same pixels."""
    if calibration is not None:
        frame = calibration.undistort(frame)
    return prefilter(as_image(frame, name), prefilter_sigma)


def brightness_map(ref: np.ndarray, cur: np.ndarray, roi: np.ndarray | None = None) -> tuple[float, float]:
    """Linear grey-level map ``b -> gain * b + offset`` that gives `cur` the mean and standard
    deviation of `ref` (over `roi` when given).

    A global lighting change (gain and offset) between the two images leaves R unchanged but
    shifts and reshapes the NMSE term of the CSM, which biases the sub-pixel peak; the core
    applies this map as it reads blocks, so the brightness-change case is as accurate as the
    plain one. A constant `cur` gives the identity.
    """
    # Every 4th pixel of each 4th row: a global mean and std need no more (relative error ~1e-3
    # for a megapixel image), at 1/16 of the memory traffic.
    sub = (slice(None, None, 4),) * 2 if ref.size >= 1_000_000 else (slice(None),) * 2
    if roi is not None and not roi[sub].any():
        sub = (slice(None),) * 2
    r = ref[sub] if roi is None else ref[sub][roi[sub]]
    c = cur[sub] if roi is None else cur[sub][roi[sub]]
    if r.size == 0:
        raise ValueError("roi selects no pixel")
    c_mean, c_std = float(c.mean(dtype=np.float64)), float(c.std(dtype=np.float64))
    if not c_std > 0:
        return 1.0, 0.0
    gain = float(r.std(dtype=np.float64)) / c_std
    return gain, float(r.mean(dtype=np.float64)) - gain * c_mean


def prefilter(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian low-pass of an image before matching (``sigma`` in pixels; 0 returns `img`).

    Very noisy images (low light, small grey-level range) slow IC-GN down and scatter its
    result, because the reference gradients then carry most of the noise; a light blur of both
    images (sigma 0.5-1.5 px) removes noise at frequencies the speckle pattern has little energy
    at. On the dark DIC Challenge Sample 2 it lets every point converge (``bench/results/real_data.md``).
    The border is reflected (no dark frame around the image).
    """
    import cv2

    sigma = float(sigma)
    if not np.isfinite(sigma) or sigma < 0:
        raise ValueError(f"prefilter must be a finite sigma >= 0 (px), got {sigma!r}")
    if sigma == 0:
        return img
    return np.ascontiguousarray(cv2.GaussianBlur(img, (0, 0), sigmaX=sigma, sigmaY=sigma,
                                                 borderType=cv2.BORDER_REFLECT), dtype=np.float32)
