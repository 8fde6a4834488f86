"""The grid of block centres (method.md §2)."""

from __future__ import annotations

import numpy as np


def default_block(shape: tuple[int, int]) -> int:
    """Default block side by image size (method.md §2): 16 px up to 1 Mpx, 32 px above, 64 px above 5 Mpx."""
    pixels = shape[0] * shape[1]
    if pixels > 5_000_000:
        return 64
    if pixels > 1_000_000:
        return 32
    return 16


DEFAULT_MARGIN = 4


def block_grid(shape: tuple[int, int], block: int, step: int,
               margin: int = DEFAULT_MARGIN) -> tuple[np.ndarray, tuple[int, int]]:
    """Centres of the blocks that fit in an image, on a regular grid centred in it.

    Parameters
    ----------
    shape : (rows, cols)
        Image shape, pixels.
    block, step : int
        Block side and grid spacing, pixels.
    margin : int
        Pixels kept free between the blocks and the image border. A block touching the border
        has no candidate on its outer side, so its peak cannot be fitted there (``search_edge``);
        the default 4 px leaves room for the 3x3 fit and the bicubic shift refinement.

    Returns
    -------
    centres : (n, 2) float64
        Block centres (x, y), pixels; a block with top-left pixel x0 is centred at x0 + (block - 1) / 2.
    grid_shape : (rows, cols)
        Points reshape to this grid, row-major.
    """
    height, width = shape
    margin = max(0, int(margin))
    if block + 2 * margin > min(width, height):
        margin = 0  # tiny images: use every pixel rather than refuse
    if block > width or block > height:
        raise ValueError(f"block={block} px does not fit in an image of shape {tuple(shape)}")
    xs, ys = _axis_centres(width, block, step, margin), _axis_centres(height, block, step, margin)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64), (len(ys), len(xs))


def _axis_centres(length: int, block: int, step: int, margin: int) -> np.ndarray:
    """Block centres along one image axis: as many as fit inside the margins, centred."""
    count = (length - 2 * margin - block) // step + 1
    start = (length - block - (count - 1) * step) // 2
    return start + step * np.arange(count) + (block - 1) / 2.0


def inside_roi(centres: np.ndarray, roi: np.ndarray | None) -> np.ndarray | None:
    """uint8 mask of the centres whose pixel (rounded centre) lies in `roi` (None: all)."""
    if roi is None:
        return None
    ix = np.clip(np.floor(centres[:, 0] + 0.5).astype(int), 0, roi.shape[1] - 1)
    iy = np.clip(np.floor(centres[:, 1] + 0.5).astype(int), 0, roi.shape[0] - 1)
    return roi[iy, ix].astype(np.uint8)


def crop_to_points(shape: tuple[int, int], points, block: int, step: int) -> tuple[slice, slice]:
    """The largest crop of an image whose :func:`block_grid` passes exactly through given points.

    Another code's results on a regular grid (DICe, VIC-2D exports) can then be compared point by
    point with ours without interpolating either: match the cropped images and add the crop's
    offset to our points.

    Parameters
    ----------
    shape : (rows, cols)
        Image shape, pixels.
    points : (m, 2) array_like
        Target centres (x, y), pixels (pixel-centre origin). With an odd `block` they must be
        integers, with an even one half-integers, and their spacing a multiple of `step`.
    block, step : int
        Block side and grid spacing, pixels.

    Returns
    -------
    (rows, cols) : tuple of slice
        ``image[rows, cols]`` is the crop; its block grid plus ``(cols.start, rows.start)``
        includes every target point.

    Raises
    ------
    ValueError
        If no crop puts the grid on the points.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if pts.size == 0:
        raise ValueError("points is empty")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite")
    half = (block - 1) / 2.0
    for axis in (0, 1):  # quick refusals: centres are k + (block - 1) / 2 on a lattice of spacing `step`
        t = np.unique(pts[:, axis]) - half
        if not (np.allclose(t, np.round(t)) and np.all(np.round(t - t[0]) % step == 0)):
            raise ValueError(f"no crop puts a block {block} / step {step} grid on the given {'xy'[axis]} "
                             f"coordinates: they must be integers + {half:g} spaced by multiples of {step}")
    rows, cols = shape
    margin = DEFAULT_MARGIN if block + 2 * DEFAULT_MARGIN <= min(rows, cols) else 0
    crop = []
    for axis, length in ((1, rows), (0, cols)):
        targets = np.unique(pts[:, axis])
        best = None
        for a in range(0, int(np.floor(targets.min())) + 1):
            for b in range(length, int(np.ceil(targets.max())), -1):
                if best is not None and b - a <= best[1] - best[0]:
                    break  # no longer crop from this start
                if b - a < block + 2 * margin:
                    break
                if np.isin(targets, _axis_centres(b - a, block, step, margin) + a).all():
                    best = (a, b)
                    break
        if best is None:
            raise ValueError(f"no crop puts a block {block} / step {step} grid on the given "
                             f"{'y' if axis else 'x'} coordinates")
        crop.append(slice(*best))
    return crop[0], crop[1]


def indices_of(points, targets) -> np.ndarray:
    """Index in `points` (n, 2) of each target (m, 2) position, which must be one of them exactly
    (to 1e-6 px): the companion of :func:`crop_to_points` (``points`` = a field's points plus the
    crop's offset). Raises ValueError naming a target that is not a point."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    tgt = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
    index = {(round(x, 6), round(y, 6)): i for i, (x, y) in enumerate(pts)}
    out = np.empty(len(tgt), dtype=np.int64)
    for k, (x, y) in enumerate(tgt):
        i = index.get((round(x, 6), round(y, 6)))
        if i is None:
            raise ValueError(f"target {k} ({x:g}, {y:g}) is not one of the points")
        out[k] = i
    return out
