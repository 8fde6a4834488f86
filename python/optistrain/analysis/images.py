"""Validation of input images: what the core accepts, and clear errors for everything else."""

from __future__ import annotations

import numpy as np

from .masks import filled

ACCEPTED_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
# float64 grey levels whose largest magnitude lies outside [2^-100, 2^100] are multiplied by a
# power of two before the float32 conversion (which would overflow to inf or flush to 0).
_FLOAT32_SAFE = 2.0 ** 100
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def float32_scale(*images) -> float:
    """The exact power of two by which images are multiplied before their float32 conversion.

    1.0 (no change) unless a float64 image holds grey levels beyond float32's comfortable range
    (largest magnitude above 2^100, or all below 2^-100); then the power of two that brings the
    bulk of the grey levels (the 99.9th percentile of their magnitude) to [1, 2). Matching results
    do not depend on a common grey-level scale (CSM and ZNCC are scale-free), so one scale must
    serve all images compared with each other: pass them together (or reuse the first frame's).
    Values still beyond float32 after it (only isolated hot pixels can be) saturate at +-3.4e38.
    """
    floats = [img for img in images if isinstance(img, np.ndarray) and img.dtype == np.float64 and img.size]
    peak = max((float(np.abs(img).max()) for img in floats), default=0.0)
    if not np.isfinite(peak) or peak == 0.0 or 1.0 / _FLOAT32_SAFE <= peak <= _FLOAT32_SAFE:
        return 1.0  # every uint8, uint16 and float32 image, and float64 ones float32 holds
    bulk = max(float(np.percentile(np.abs(img[::4, ::4] if img.ndim == 2 and img.size >= 1_000_000 else img), 99.9))
               for img in floats)
    return float(np.ldexp(1.0, 1 - np.frexp(bulk if bulk > 0.0 else peak)[1]))


def as_image(img, name: str = "image", scale: float | None = None) -> np.ndarray:
    """Return `img` as a C-contiguous float32 2-D array, validating it.

    Parameters
    ----------
    img : array_like
        2-D grey-level image, dtype uint8, uint16, float32 or float64. float32 C-contiguous
        input is returned as is (no copy). A masked array's masked pixels are set to the mean of
        the others (:func:`optistrain.analysis.masks.filled`; the caller reads the mask first).
    name : str
        Name used in error messages.
    scale : float, optional
        Power of two the grey levels are multiplied by (:func:`float32_scale`); default that of
        `img` alone, which is 1.0 for every image that float32 holds.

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
    scale = float32_scale(img) if scale is None else scale
    if scale != 1.0:
        return np.ascontiguousarray(np.clip(img * scale, -_FLOAT32_MAX, _FLOAT32_MAX), dtype=np.float32)
    return np.ascontiguousarray(img, dtype=np.float32)


def as_pair(ref, cur, scale: float | None = None, threads: int | None = 1) -> tuple[np.ndarray, np.ndarray]:
    """Validate a reference/current pair: both images valid and of the same shape, converted with
    one grey-level scale (default :func:`float32_scale` of both).

    `threads`: with more than one (None: all CPUs), two large images (1 Mpx or more) are
    validated and converted at the same time, in two threads (numpy releases the GIL while it
    converts; the 2048² uint8 pair of bench_match took 17 ms one after the other, about half that
    at once). The arrays are the same either way, and so is the error: `ref`'s first.
    """
    if scale is None:
        scale = float32_scale(ref, cur)
    images = ((ref, "ref"), (cur, "cur"))
    if _convert_together(ref, cur, threads):
        a, b = _pair_pool().map(lambda item: as_image(item[0], item[1], scale), images)
    else:
        a, b = (as_image(img, name, scale) for img, name in images)
    if a.shape != b.shape:
        raise ValueError(f"ref and cur must have the same shape, got {a.shape} and {b.shape}")
    return a, b


_PAIR_POOL = None


def _pair_pool():
    """Two worker threads for :func:`as_pair`, started on first use and kept."""
    global _PAIR_POOL
    if _PAIR_POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        _PAIR_POOL = ThreadPoolExecutor(2, thread_name_prefix="optistrain-as-pair")
    return _PAIR_POOL


def _convert_together(ref, cur, threads: int | None) -> bool:
    """Whether :func:`as_pair` converts both images at once: allowed more than one thread, on a
    machine with more than one CPU, both large numpy arrays that need a copy."""
    import os

    allowed = (os.cpu_count() or 1) if threads in (None, 0) else threads
    if allowed < 2 or (os.cpu_count() or 1) < 2:
        return False
    return all(isinstance(img, np.ndarray) and img.size >= 1_000_000 and
               not (img.dtype == np.float32 and img.flags.c_contiguous) for img in (ref, cur))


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


def brightness_map(ref: np.ndarray, cur: np.ndarray, roi: np.ndarray | None = None,
                   ref_statistics: tuple[float, float] | None = None) -> tuple[float, float]:
    """Linear grey-level map ``b -> gain * b + offset`` that gives `cur` the mean and standard
    deviation of `ref` (over `roi` when given).

    A global lighting change (gain and offset) between the two images leaves R unchanged but
    shifts and reshapes the NMSE term of the CSM, which biases the sub-pixel peak; the core
    applies this map as it reads blocks, so the brightness-change case is as accurate as the
    plain one. A constant `cur` gives the identity. `ref_statistics`: ``grey_statistics(ref, roi)``
    when already known (a sequence's base image serves many frames).
    """
    r_mean, r_std = grey_statistics(ref, roi) if ref_statistics is None else ref_statistics
    c_mean, c_std = grey_statistics(cur, roi)
    if not c_std > 0:
        return 1.0, 0.0
    gain = r_std / c_std
    return gain, r_mean - gain * c_mean


SAMPLES = 65536  # pixels that a global grey-level statistic of an image reads at least (from 1 Mpx on)


def sample_stride(shape: tuple[int, ...], minimum: int = 1) -> int:
    """The step of the regular subsample ``img[::k, ::k]`` that global grey-level statistics
    read: the largest k (at least `minimum`) that keeps ~65 536 pixels or more (4 at 1 Mpx, 8 at
    4 Mpx, 19 at 24 Mpx), so they cost the same whatever the frame size."""
    return max(int(minimum), int(np.sqrt(np.prod(shape) / SAMPLES)))


def grey_statistics(img: np.ndarray, roi: np.ndarray | None = None) -> tuple[float, float]:
    """Mean and standard deviation (float64) of an image's grey levels over `roi` (None: all),
    without gross outliers (hot or dead pixels; see :func:`_without_gross_outliers`): the two
    figures :func:`brightness_map` matches."""
    # A regular subsample of ~65 000 pixels or more (every 4th pixel of each 4th row at 1 Mpx):
    # a global mean and std need no more (relative error ~1e-3), and it costs the same at 24 Mpx.
    sub = (slice(None, None, sample_stride(img.shape)),) * 2 if img.size >= 1_000_000 else (slice(None),) * 2
    if roi is not None and not roi[sub].any():
        sub = (slice(None),) * 2
    x = img[sub] if roi is None else img[sub][roi[sub]]
    if x.size == 0:
        raise ValueError("roi selects no pixel")
    x, std = _without_gross_outliers(x)
    return float(x.mean(dtype=np.float64)), std


def _without_gross_outliers(x: np.ndarray) -> tuple[np.ndarray, float]:
    """The grey levels of `x` without gross outliers (hot or dead pixels): those more than 100
    times the 1-99 % range outside it, and their standard deviation (float64). A normal image loses
    none (its statistics stay exactly those of all pixels, and (max - min) <= 50 std is checked
    first, cheaply: that std is then the one returned, not computed twice); one hot pixel of 1e30
    can no longer set the global map (it would make gain ~1e-27 and flatten every block)."""
    x = np.ravel(x)
    std = float(x.std(dtype=np.float64)) if x.size else float("nan")
    if x.size < 2 or float(x.max()) - float(x.min()) <= 50.0 * std:
        return x, std
    lo, hi = np.percentile(x, [1, 99])
    width = float(hi - lo)
    if not width > 0:
        return x, std
    keep = (x >= lo - 100.0 * width) & (x <= hi + 100.0 * width)
    if keep.all():
        return x, std
    x = x[keep]
    return x, float(x.std(dtype=np.float64))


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
