#!/usr/bin/env python3
"""Work against the number of points: every step should grow linearly (time per point flat).

* ``match(strategy="propagate")`` on a speckle pair whose region of interest leaves large regions
  invalid (a disc and a band cut out: re-seeding happens in every region no wave reaches);
* the tracker's lost-point filling (``fill_lost``) with 40 % of the points lost in big holes;
* a rectangular region of interest turned into a mask (``roi_mask``) for the frame size of each row;
* the strain field (plane fits over 5 x 5 windows);
* the displacement at as many query points as grid points (``interpolate_displacement``: the plane
  fit around the grid point nearest to each query, found through a bucket grid), as gauges and
  ``optistrain.strain`` at arbitrary points use it; a scan of all points per query would make this
  column grow with the number of points.

Run ``python bench/scaling.py [--max 1e6]``; it writes bench/results/scaling.md.
"""

from __future__ import annotations

import argparse
import datetime
import os
import time
from pathlib import Path

import numpy as np

import optistrain
from optistrain import synthetic
from optistrain.analysis.tracking.fill import fill_lost
from optistrain.app.run import roi_mask
from optistrain.native import core

OUT = Path(__file__).parent / "results" / "scaling.md"


def best_of(fn, repeats=3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def holes(shape) -> np.ndarray:
    yy, xx = np.ogrid[0:shape[0], 0:shape[1]]
    disc = (xx - shape[1] / 3) ** 2 + (yy - shape[0] / 2) ** 2 < (0.3 * min(shape)) ** 2
    band = (xx > 0.7 * shape[1]) & (xx < 0.8 * shape[1])
    return ~(disc | band)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max", type=float, default=1e6, help="largest number of points (default 1e6)")
    args = ap.parse_args()
    rows = []
    n = 1000
    while n <= args.max * 1.01:
        side = int(round(np.sqrt(n)))
        step = 4
        shape = (side * step + 32, side * step + 32)
        row = {"n": side * side}
        if side * side <= 2e5:  # the matching itself: up to 2e5 points (a 1800^2 image)
            ref, cur = synthetic.pair(shape, field=synthetic.Translation(1.3, -0.4), noise=1.0, seed=1)
            roi = holes(shape)
            f = optistrain.match(ref, cur, strategy="propagate", block=12, step=step, search=4, roi=roi, refine=None)
            row["n_match"] = len(f.u)
            row["propagate"] = best_of(lambda: optistrain.match(ref, cur, strategy="propagate", block=12, step=step,
                                                                search=4, roi=roi, refine=None), 2)
        rng = np.random.default_rng(0)
        d = rng.normal(size=(side * side, 2))
        yy, xx = np.mgrid[0:side, 0:side]
        valid = (((xx - side / 3) ** 2 + (yy - side / 2) ** 2) > (0.35 * side) ** 2).ravel()
        row["fill_lost"] = best_of(lambda: fill_lost(d.copy(), valid, (side, side)))
        row["roi_mask"] = best_of(lambda: roi_mask([10.0, 10.0, shape[1] - 10.0, shape[0] - 10.0], shape))
        pts = np.column_stack([xx.ravel() * 4.0, yy.ravel() * 4.0])
        field = type("F", (), {})()
        field.points, field.u, field.valid, field.grid_shape = pts, d * 0.01, valid, (side, side)
        row["strain"] = best_of(lambda: optistrain.strain(field))
        query = pts + rng.uniform(-2.0, 2.0, size=pts.shape)  # one query near each grid point, in grid order
        valid8 = valid.astype(np.uint8)
        row["interpolate"] = best_of(lambda: core.interpolate_displacement(pts, d, valid8, side, side, 5, query, 1, 2))
        rows.append(row)
        print(row, flush=True)
        n *= 10
    lines = [f"# Work against the number of points (`python bench/scaling.py`, {datetime.date.today()}, "
             f"load {os.getloadavg()[0]:.1f}, 2 threads)", "",
             "Best of 3 (propagate: 2) wall times; µs per point in brackets. A flat µs-per-point column is linear work.",
             "", "| points | propagate (with holes) | fill_lost (35 % lost) | roi_mask (rectangle) | strain (5x5 fits) | "
             "interpolate (n queries, 5x5 plane fits) |", "|---|---|---|---|---|---|"]
    for r in rows:
        def cell(key, n=r["n"]):
            if key not in r:
                return "—"
            count = r.get("n_match", n) if key == "propagate" else n
            return f"{r[key] * 1e3:.1f} ms ({r[key] * 1e6 / count:.2f})"
        lines.append(f"| {r['n']:,} | {cell('propagate')} | {cell('fill_lost')} | {cell('roi_mask')} | {cell('strain')} | "
                     f"{cell('interpolate')} |")
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
