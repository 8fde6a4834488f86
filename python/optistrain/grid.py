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
    cols = (width - 2 * margin - block) // step + 1
    rows = (height - 2 * margin - block) // step + 1
    x_start = (width - block - (cols - 1) * step) // 2
    y_start = (height - block - (rows - 1) * step) // 2
    half = (block - 1) / 2.0
    xs = x_start + step * np.arange(cols) + half
    ys = y_start + step * np.arange(rows) + half
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()]).astype(np.float64), (rows, cols)


def inside_roi(centres: np.ndarray, roi: np.ndarray | None) -> np.ndarray | None:
    """uint8 mask of the centres whose pixel (rounded centre) lies in `roi` (None: all)."""
    if roi is None:
        return None
    ix = np.clip(np.floor(centres[:, 0] + 0.5).astype(int), 0, roi.shape[1] - 1)
    iy = np.clip(np.floor(centres[:, 1] + 0.5).astype(int), 0, roi.shape[0] - 1)
    return roi[iy, ix].astype(np.uint8)
