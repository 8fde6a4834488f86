#!/usr/bin/env python3
"""Subset size from the speckle's information content (SSSIG, Pan et al. 2008), measured against the
rows' protocol blocks of bench/hard_images.py (bench/results/hard_images.md; not a default).

For each pair the block is the smallest odd side whose image-median predicted scatter
sqrt(2) sigma / sqrt(SSSIG) (``optistrain.analysis.noise``; sigma: the default match's noise estimate
at the protocol block) is at most the target (default 0.01 px, ``NOISY_DISPLACEMENT``), at most 65 px;
the row is then run with the defaults at that block, everything else as the row's protocol.

Run from the repository root: ``python bench/sssig_block.py [--target 0.01] [--rows sin60 Star ...]``
(quick frames).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import optistrain
from optistrain.analysis.grid import block_grid
from optistrain.analysis.noise import NOISY_DISPLACEMENT, subset_statistics

sys.path.insert(0, str(Path(__file__).resolve().parent))
import hard_images  # noqa: E402  (the rows and their protocols)


def sssig_block(ref, cur, block: int, step: int, search: int, target: float) -> int:
    """Smallest odd block (px) whose median predicted scatter is <= `target` px (65 at most)."""
    sigma = optistrain.match(ref, cur, block=block, step=step, search=search).settings["noise_sigma"]
    image = np.asarray(ref, np.float64)
    for b in range(9, 66, 2):
        centres, _ = block_grid(image.shape, b, max(b, 16))
        _, _, grad = subset_statistics(image, centres, b)
        signal = np.maximum(grad - sigma ** 2 / 2, 1e-12)
        if np.median(np.sqrt(2 * sigma ** 2 / (b * b * signal))) <= target:
            return b
    return 65


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", type=float, default=NOISY_DISPLACEMENT, help="predicted scatter, px")
    parser.add_argument("--rows", nargs="*", default=["sin60", "Sample 4", "Star", "Yosemite"])
    args = parser.parse_args()
    protocol = hard_images.estimate
    chosen: dict[int, tuple[int, int]] = {}

    def estimate(method, ref, cur, *, block, step, search, points=None, mask=None):
        if id(ref) not in chosen:
            chosen[id(ref)] = (block, sssig_block(ref, cur, block, step, search, args.target))
        return protocol(method, ref, cur, block=chosen[id(ref)][1], step=step, search=search, points=points, mask=mask)

    print(f"| row | protocol block | default | SSSIG block (target {args.target} px) | default |\n|---|---|---|---|---|")
    for label, _, cell in hard_images.rows(True):
        if not any(label.startswith(r) for r in args.rows):
            continue
        base = cell("default")
        chosen.clear()
        hard_images.estimate = estimate
        try:
            other = cell("default")
        finally:
            hard_images.estimate = protocol
        blocks = sorted({c for c in chosen.values()})
        print(f"| {label} | {', '.join(str(b) for b, _ in blocks)} | {base} | {', '.join(str(s) for _, s in blocks)} | {other} |",
              flush=True)


if __name__ == "__main__":
    main()
