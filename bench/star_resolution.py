#!/usr/bin/env python3
"""Spatial resolution on the DIC Challenge 2.0 "Star" image (set Star5LargeNoisy, 4000 x 501 px;
``../shared/data/dicc2_star5_pyvale``, see its SOURCE.md): v = 0.5 px cos(2 pi (y - 250) / p(x)),
u = 0, with a period p = 10 + 0.0725 x px (x 0-based) that grows from 10 to 300 px along the image.

Along the centre row y = 250 the true v is 0.5 px everywhere, so the measured v / 0.5 is the
amplitude response of the method at period p. Reported per method: the response in period bands,
the spatial resolution (the smallest period above which the response stays >= 0.9, i.e. at most
10 % attenuation, the DIC Challenge 2.0 criterion), and the scatter of v around 0.5 px where
p > 220 px (bias small there: mostly noise). The points lie exactly on the centre row (odd blocks,
a grid through y = 250), every 10 px along x.

Run ``python bench/star_resolution.py`` (about 10 s); it writes nothing, the table is copied into
``bench/results/star.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import tifffile

import optistrain

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dicc2_star5_pyvale"
BANDS = ((14, 32), (32, 54), (54, 82), (82, 119), (119, 155), (155, 227), (227, 296))
METHODS = {"CSM": dict(refine=None), "IC-GN affine": dict(refine="icgn"),
           "IC-GN quadratic": dict(refine="icgn", shape="quadratic")}


def period(x: np.ndarray) -> np.ndarray:
    return 10.0 + (300.0 - 10.0) / 4000.0 * x   # SOURCE.md: p(x1) with x1 = x + 1 (1-based)


def centre_row(ref, cur, block: int, method: dict):
    """x, measured v and validity along y = 250 (every 10 px from x = 60)."""
    targets = np.array([[x, 250.0] for x in range(60, 3950, 10)])
    rows, cols = optistrain.grid.crop_to_points(ref.shape, targets, block, 10)
    f = optistrain.match(ref[rows, cols], cur[rows, cols], block=block, step=10, search=3, outliers=None, smooth=0,
                         **method)
    at = optistrain.grid.indices_of(f.points + [cols.start, rows.start], targets)
    return targets[:, 0], f.u[at, 1], f.valid[at]


def resolution(x: np.ndarray, response: np.ndarray) -> float:
    """Smallest period above which a 9-point running mean of the response stays >= 0.9."""
    smooth = np.convolve(response, np.ones(9) / 9, mode="same")
    bad = np.flatnonzero(smooth[4:-4] < 0.9) + 4
    return float(period(x[bad.max() + 1])) if bad.size else float(period(x[4]))


def main() -> None:
    ref = tifffile.imread(DATA / "DIC_Challenge_Star_Noise_Ref.tiff").astype(np.float64)
    cur = tifffile.imread(DATA / "DIC_Challenge_Star_Noise_Def.tiff").astype(np.float64)
    head = " | ".join(f"p {lo}-{hi}" for lo, hi in BANDS)
    print(f"| block | method | {head} | resolution (10 %), px | scatter at p > 220 px |")
    print("|---|---|" + "---|" * len(BANDS) + "---|---|")
    for block in (21, 33):
        for label, method in METHODS.items():
            x, v, ok = centre_row(ref, cur, block, method)
            x, r = x[ok], v[ok] / 0.5
            p = period(x)
            bands = " | ".join(f"{r[(p >= lo) & (p < hi)].mean():.3f}" for lo, hi in BANDS)
            flat = p > 220
            print(f"| {block} | {label} | {bands} | {resolution(x, r):.0f} | {np.std(v[ok][flat] - 0.5):.4f} |")


if __name__ == "__main__":
    main()
