#!/usr/bin/env python3
"""Peak locking of ``strategy="propagate"`` against ``strategy="full"`` in the CSM mode.

The sweep of ``peak_locking.py`` (1024² reference, shifts 0, 0.05, ..., 1 px along x and along the
diagonal, independent noise per image, block 32, step 16, search 16), with the default settings and
``refine=None`` (two image-shift steps): propagation matches most points from their neighbours'
predicted displacement with no integer search, so its sub-pixel bias can differ from the full
search's. Prints, per direction and strategy, the RMS over the sweep of the bias (mean error along
the shift) and of the error vector. ``--threads N`` (default 2). Run it with ``bench/with_package.py``
for another build's numbers. Writes nothing.
"""

from __future__ import annotations

import argparse

import numpy as np
import optistrain
from optistrain import synthetic

SHIFTS = np.round(np.arange(0.0, 1.0 + 1e-9, 0.05), 2)
DIRECTIONS = {"x": np.array([1.0, 0.0]), "diagonal": np.array([1.0, 1.0])}


def sweep(direction, strategy, threads, size=1024):
    """RMS bias along the shift and RMS error vector (px) over the sweep."""
    fields = [synthetic.Translation(*(s * direction)) for s in SHIFTS]
    frames = list(synthetic.sequence((size, size), [None, *fields], noise=1.0, seed=1))
    along = direction / np.linalg.norm(direction)
    errs = []
    for cur, field in zip(frames[1:], fields):
        f = optistrain.match(frames[0], cur, block=32, step=16, search=16, threads=threads, refine=None,
                             strategy=strategy)
        errs.append((f.u - synthetic.truth(field, f.points))[f.valid])
    bias = float(np.sqrt(np.mean([np.mean(e @ along) ** 2 for e in errs])))
    error = float(np.sqrt(np.mean(np.concatenate([np.sum(e ** 2, axis=1) for e in errs]))))
    return bias, error


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    print(f"optistrain from {optistrain.__file__}")
    print(f"{'direction':10s} {'strategy':10s} {'RMS bias':>9s} {'RMS error':>10s}")
    for name, direction in DIRECTIONS.items():
        for strategy in ("full", "propagate"):
            bias, error = sweep(direction, strategy, args.threads)
            print(f"{name:10s} {strategy:10s} {bias:9.4f} {error:10.4f}", flush=True)


if __name__ == "__main__":
    main()
