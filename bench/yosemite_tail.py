#!/usr/bin/env python3
"""Where the prefilter's gain on Yosemite lies (bench/results/hard_images.md): the endpoint-error
distribution of affine IC-GN (smooth 0.5) unfiltered and with the 1 px prefilter, the paper's Table 1
protocol of bench/hard_images.py (block 15, step 4, search 8, sky masked), and where the bad points are.

Run from the repository root: ``python bench/yosemite_tail.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import scipy.io

import optistrain

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hard_images import DATA, load, sample  # noqa: E402  (the row's images and bilinear sampling)


def main() -> None:
    d = DATA / "yosemite_barron"
    ref, cur = load(d / "yos9.tif"), load(d / "yos10.tif")
    flow = scipy.io.loadmat(d / "correct_flow.mat")["correct_flow"].astype(float)
    truth = np.stack([flow[..., 0], -flow[..., 1]], axis=-1)   # SOURCE.md: the file's v is positive up
    print("| prefilter | mean | median | 90th pct | share > 0.5 px | bad points: median |truth| (all) |")
    print("|---|---|---|---|---|---|")
    for pf in (0.0, 1.0):
        f = optistrain.match(ref, cur, block=15, step=4, search=8, refine="icgn", shape="affine",
                             refine_retry=False, prefilter=pf, smooth=0.5)
        ij = np.rint(f.points).astype(int)
        keep = f.valid & (flow[ij[:, 1], ij[:, 0], 0] != 2.0)
        true = sample(truth, f.points)[keep]
        e = np.linalg.norm(f.u[keep] - true, axis=1)
        speed = np.linalg.norm(true, axis=1)
        print(f"| {pf} | {e.mean():.4f} | {np.median(e):.4f} | {np.percentile(e, 90):.3f} | {100 * np.mean(e > 0.5):.1f} % "
              f"| {np.median(speed[e > 0.5]):.2f} px ({np.median(speed):.2f}) |")


if __name__ == "__main__":
    main()
