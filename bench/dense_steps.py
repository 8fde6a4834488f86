#!/usr/bin/env python3
"""Cost per point of the full search against the grid step (issue 15's dense mode): step 16 -> 1.

One synthetic 8-bit speckle pair (``synthetic.pair``, noise 1 GL) with a fine-detail field
(``Sinusoid(0.25, 32)``: u_x = 0.25 sin(2 pi x / 32) px, a period of two blocks), block 16 (the
default up to 1 Mpx) and search ±16 (the default for a pair). For each step:

* ``core.match_grid``: the shared-cell full search with the Gaussian fit and the two image-shift
  iterations (``match``'s defaults), as ``match(strategy="full", refine=None)`` calls it;
* ``match(refine=None)``: the whole CSM pass (grid search, outlier replacement, smoothing);
* ``match(refine="icgn")``: the defaults, IC-GN included (``--icgn``; its per-point cost at dense
  steps).

Times are medians over ``--repeats`` runs: wall (``perf_counter``) and CPU over all threads
(``process_time``), per point in µs. On a machine shared with other work trust the CPU column
and the ratios within one run. The RMS of |u - truth| (valid points) is the accuracy:
``--size 192 --seed 21 --search 4`` is the pair of tests/test_dense_steps.py.

Run ``python bench/dense_steps.py [--size 512] [--repeats 3] [--icgn]``; prints a Markdown table
(copied into ``bench/results/dense_steps.md``). ``bench/with_package.py`` runs it against another
build (before/after); ``--save A.npz`` keeps every run's u and status, and
``--compare A.npz B.npz`` prints the largest |u_A - u_B| per run (how much two builds differ).
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import time

import numpy as np

import optistrain
from optistrain import synthetic
from optistrain.analysis.grid import block_grid
from optistrain.native import core, match_struct
from optistrain.settings import Settings

BLOCK = 16
FIELD = synthetic.Sinusoid(0.25, 32.0)


def timed(fn, repeats: int):
    """Median wall and CPU seconds of `fn()` over `repeats` runs, and its last result."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu), result


def grid_search(ref, cur, step: int, search: int):
    """core.match_grid as match(strategy="full") calls it (default settings, no ROI, no mask)."""
    centres, shape = block_grid(ref.shape, BLOCK, step)
    cs = match_struct(Settings.default().match, block=BLOCK, search=search, min_std=0.0, threads=None)
    x0, y0 = (int(round(v - (BLOCK - 1) / 2)) for v in centres[0])
    return centres, lambda: core.match_grid(ref, cur, x0, y0, step, *shape, None, cs)


def rms_error(centres, u, valid) -> float:
    """RMS of |u - truth| over the valid points (px)."""
    err = u[valid] - synthetic.truth(FIELD, centres[valid])
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def compare(a_path: str, b_path: str) -> None:
    """Largest |u_A - u_B| (px) and the number of status changes, per saved run."""
    a, b = np.load(a_path), np.load(b_path)
    for key in sorted(k for k in a.files if k.endswith("_u")):
        run = key[:-2]
        du = np.abs(a[key] - b[key])
        print(f"{run}: max |du| {du.max():.2e} px over {len(du)} points, "
              f"{int(np.sum(a[run + '_status'] != b[run + '_status']))} status changes")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512, help="image side (px), default 512")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", default="16,8,4,2,1")
    ap.add_argument("--search", type=int, default=16, help="search half-width (px), default 16")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--icgn", action="store_true", help="also time match() with IC-GN (the defaults)")
    ap.add_argument("--save", metavar="NPZ", help="write every run's u and status to this file")
    ap.add_argument("--compare", nargs=2, metavar="NPZ", help="compare two --save files and exit")
    args = ap.parse_args()
    if args.compare:
        return compare(*args.compare)
    saved = {}
    ref, cur = synthetic.pair((args.size, args.size), FIELD, noise=1.0, seed=args.seed)
    ref, cur = ref.astype(np.float32), cur.astype(np.float32)
    print(f"# Full search against the step ({datetime.date.today()}, {args.size}² pair, block {BLOCK}, "
          f"search ±{args.search}, seed {args.seed}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, "
          f"{optistrain.__file__})\n")
    cols = ["step", "points", "match_grid wall µs/pt", "match_grid CPU µs/pt", "match(CSM) CPU µs/pt",
            "RMS err match(CSM) (px)"]
    if args.icgn:
        cols += ["match(IC-GN) CPU µs/pt", "RMS err match(IC-GN) (px)"]
    print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for step in (int(s) for s in args.steps.split(",")):
        centres, run = grid_search(ref, cur, step, args.search)
        n = len(centres)
        wall, cpu, _ = timed(run, args.repeats)
        _, cpu_m, fm = timed(lambda: optistrain.match(ref, cur, block=BLOCK, step=step, search=args.search,
                                                      refine=None), args.repeats)
        row = [str(step), f"{n:,}", f"{1e6 * wall / n:.2f}", f"{1e6 * cpu / n:.2f}", f"{1e6 * cpu_m / n:.2f}",
               f"{rms_error(fm.points, fm.u, fm.valid):.4f}"]
        saved.update({f"csm_step{step}_u": fm.u, f"csm_step{step}_status": fm.status})
        if args.icgn:
            _, cpu_i, fi = timed(lambda: optistrain.match(ref, cur, block=BLOCK, step=step, search=args.search),
                                 args.repeats)
            row += [f"{1e6 * cpu_i / n:.2f}", f"{rms_error(fi.points, fi.u, fi.valid):.4f}"]
            saved.update({f"icgn_step{step}_u": fi.u, f"icgn_step{step}_status": fi.status})
        print("| " + " | ".join(row) + " |", flush=True)
    if args.save:
        np.savez(args.save, **saved)


if __name__ == "__main__":
    main()
