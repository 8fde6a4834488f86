"""Masked pixels: images given as numpy masked arrays (``np.ma.MaskedArray``).

A masked pixel holds no data (a reflection, a marker, a dropout, a NaN the camera software
masked). optistrain leaves such pixels out of every measurement: a point whose block contains a
masked pixel in the reference image (or a sequence's base image, at the block's lattice position
there), or whose search region in the current image does (the block moved over every candidate
displacement, plus the sub-pixel fit's neighbourhood), is not measured in that image pair and gets
status ``outside``; in a sequence it then follows its neighbours like any lost point. The search
region, not only the matched position, must be clear: where the true match touches the mask a
false peak elsewhere in the window could otherwise win and look valid. The
global grey-level map (``normalize``) is computed over pixels unmasked in both images. Before the
images reach the C++ core the masked pixels are replaced by the mean of the others, so no NaN or
garbage value enters any sum. With a calibration the mask is undistorted with the image; with a
``prefilter`` it grows by three sigma (the blur spreads masked values that far).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["blocks_touching", "filled", "mask_of", "match_margin", "prepare_mask", "usable_pixels"]


def mask_of(img) -> np.ndarray | None:
    """The masked pixels of `img` (True = no data) if it is a masked array with any, else None."""
    if not isinstance(img, np.ma.MaskedArray):
        return None
    mask = np.ma.getmaskarray(img)
    if mask.ndim == 3:  # colour: a pixel is masked where any channel is
        mask = mask.any(axis=2)
    return mask if mask.any() else None


def filled(img, name: str = "image") -> np.ndarray:
    """The data of a masked array with its masked pixels set to the mean of the unmasked ones
    (same dtype; rounded for integer images). Any other input is returned as it is.

    Raises ValueError if every pixel is masked."""
    if not isinstance(img, np.ma.MaskedArray):
        return img
    data = np.array(np.ma.getdata(img))
    mask = np.ma.getmaskarray(img)
    if not mask.any():
        return data
    if mask.all():
        raise ValueError(f"{name}: every pixel is masked; nothing is left to match")
    if data.dtype.kind not in "uif":
        return data  # refused with its own message by the image validation
    keep = data[~mask]
    finite = keep[np.isfinite(keep)] if data.dtype.kind == "f" else keep
    value = float(finite.mean(dtype=np.float64)) if finite.size else 0.0
    data[mask] = round(value) if data.dtype.kind in "ui" else value
    return data


def prepare_mask(mask: np.ndarray | None, calibration=None, prefilter: float = 0.0) -> np.ndarray | None:
    """The mask of an image after the steps the image goes through: undistortion by `calibration`
    (a pixel is masked where any masked pixel contributes to it) and a Gaussian prefilter of
    sigma `prefilter` px (the mask grows by ceil(3 sigma))."""
    if mask is None:
        return None
    if calibration is not None and getattr(calibration, "camera_matrix", None) is not None:
        mask = calibration.undistort(mask.astype(np.float32), interpolation="linear") > 0
    if prefilter > 0:
        import cv2

        r = int(math.ceil(3 * prefilter))
        kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        mask = cv2.dilate(mask.astype(np.uint8), kernel) > 0
    return mask


def blocks_touching(mask: np.ndarray, centres: np.ndarray, block: int, margin: int = 0) -> np.ndarray:
    """(n,) bool: whether the `block` x `block` block centred at each of `centres` (x, y, px;
    top-left pixel ``round(c - (block - 1) / 2)``, the core's rule), grown by `margin` px on
    every side, contains a masked pixel. Parts of a block outside the image do not count (the
    core reports those blocks itself)."""
    h, w = mask.shape
    table = np.zeros((h + 1, w + 1), np.int64)  # summed-area table: O(1) per block
    table[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0, dtype=np.int64), axis=1)
    c = np.asarray(centres, dtype=np.float64)
    finite = np.isfinite(c).all(axis=1)
    c = np.where(finite[:, None], c, 0.0)
    x0 = np.floor(c[:, 0] - (block - 1) / 2 + 0.5) - margin
    y0 = np.floor(c[:, 1] - (block - 1) / 2 + 0.5) - margin
    block = block + 2 * margin
    xa, xb = np.clip(x0, 0, w).astype(np.int64), np.clip(x0 + block, 0, w).astype(np.int64)
    ya, yb = np.clip(y0, 0, h).astype(np.int64), np.clip(y0 + block, 0, h).astype(np.int64)
    count = table[yb, xb] - table[ya, xb] - table[yb, xa] + table[ya, xa]
    return (count > 0) & finite


def match_margin(fit_window: int) -> int:
    """Pixels beyond the search window that a match also reads: the CSM candidates of the sub-pixel
    fit window around the integer peak, and the image-shift refinement's resampling."""
    return int(fit_window) // 2 + 1


def usable_pixels(roi: np.ndarray | None, *masks: np.ndarray | None) -> np.ndarray | None:
    """Pixels inside `roi` (all if None) and unmasked in every one of `masks` (None: none masked)."""
    masks = [m for m in masks if m is not None]
    if not masks:
        return roi
    keep = np.ones(masks[0].shape, bool) if roi is None else roi.copy()
    for m in masks:
        keep &= ~m
    return keep
