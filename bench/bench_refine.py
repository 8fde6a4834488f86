#!/usr/bin/env python3
"""Accuracy and speed of IC-GN refinement (optistrain.match(refine="icgn")) against the paper's
method, on the project's exact-ground-truth generator (block 32, step 16, noise sigma 1 GL in both
images, raw pointwise values: outliers=None, smooth=0), and the speed on the 2048 x 2048 pair of
the matching benchmark side by side with OpenCV Farneback.

Run ``python bench/bench_refine.py`` (``--quick`` skips the 2048 px speed case, ``--speed`` runs only
it); results are written to bench/results/refine.md by hand from its output.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import optistrain
from optistrain import synthetic
from optistrain.native import core as _core
from optistrain.analysis.refinement import refine_icgn, refine_settings


def rms(e):
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=-1))))


def case_errors(field, size, seeds, search, **options):
    errs = []
    gain, offset = options.pop("gain", 1.0), options.pop("offset", 0.0)  # the lighting change of every pair
    for seed in seeds:
        ref, cur = synthetic.pair(size, field=field(seed) if callable(field) and not isinstance(
            field, synthetic.DisplacementField) else field, noise=1.0, seed=seed, gain=gain, offset=offset)
        fld = field(seed) if callable(field) and not isinstance(field, synthetic.DisplacementField) else field
        options.setdefault("refine", None)   # a row is CSM unless it says refine="icgn" (match()'s default since issue 15)
        f = optistrain.match(ref, cur, block=32, step=16, search=search, outliers=None, smooth=0, **options)
        errs.append(f.u[f.valid] - synthetic.truth(fld, f.points[f.valid]))
    return np.concatenate(errs)


def accuracy():
    shifts = np.linspace(0.0, 1.0, 11)
    rows = []
    for name, opts in (("paper (CSM + Gaussian, shift_iterations=0)", dict(shift_iterations=0)),
                       ("CSM + image-shift refinement (CSM mode)", {}),
                       ("IC-GN affine", dict(refine="icgn", shape="affine", refine_retry=False, prefilter=0.0)),
                       ("IC-GN quadratic", dict(refine="icgn", shape="quadratic"))):
        sweep = np.concatenate([case_errors(synthetic.Translation(s, 0.3 * s), (320, 320), [100 + i], 4, **opts)
                                for i, s in enumerate(shifts)])
        bright = case_errors(synthetic.Translation(0.4, 0.12), (320, 320), [1, 2], 4, gain=0.7, offset=25.0, **opts)
        strain = case_errors(synthetic.uniaxial(0.01, 0.3, center=(255.5, 255.5)), (512, 512), [5], 8, **opts)
        rot = case_errors(synthetic.rotation(2.0, center=(255.5, 255.5)), (512, 512), [5], 8, **opts)
        locking = []
        for i, s in enumerate(shifts):
            e = case_errors(synthetic.Translation(s, 0.0), (448, 448), [200 + i], 4, **opts)
            locking.append(e.mean(axis=0)[0])
        rows.append((name, rms(sweep), rms(sweep) / np.sqrt(2), rms(bright), rms(strain), rms(rot),
                     float(np.max(np.abs(locking)))))
    print("| method | sweep RMS (px) | per component | gain 0.7/offset 25 | 1 % strain | 2° rotation | max |bias| over shifts |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | " + " | ".join(f"{v:.4f}" for v in r[1:]) + " |")


def speed(repeats):
    import cv2
    fld = synthetic.Translation(5.3, -2.7)
    ref, cur = synthetic.pair((2048, 2048), field=fld, noise=1.0, seed=1)
    r32, c32 = ref.astype(np.float32), cur.astype(np.float32)
    print(f"2048 x 2048, {os.cpu_count()} CPUs, load average {os.getloadavg()}")
    walls, cpus = {}, {}
    for rep in range(repeats):
        out = {}
        for strategy in ("full", "propagate"):
            t0, c0 = time.perf_counter(), time.process_time()
            f = optistrain.match(ref, cur, block=32, step=16, search=16, outliers=None, smooth=0,
                                 shift_iterations=0, strategy=strategy, refine=None)   # the CSM seed
            t1, c1 = time.perf_counter(), time.process_time()
            spline = _core.BSplineImage(c32)
            t2 = time.perf_counter()
            u, st = f.u.copy(), f.status.copy()
            _, it, _, _ = refine_icgn(r32, spline, f.points, u, st, refine_settings(32, min_std=f.settings["min_std"]))
            t3, c3 = time.perf_counter(), time.process_time()
            ok = st == 0
            out[strategy] = (len(u), t1 - t0, t2 - t1, t3 - t2, c1 - c0, c3 - c1, it[ok].mean(),
                             rms(u[ok] - synthetic.truth(fld, f.points[ok])))
        # End to end, as a user calls it: match(refine="icgn") with propagation, every step included
        # (grey conversion, min_std, CSM seed, B-spline coefficients, IC-GN, the noise estimate, the
        # retry of refused points), with the affine shape and with the default shape="auto" (which
        # adds a quadratic pass over every converged subset).
        e2e = {}
        for shape in ("affine", "auto"):
            t0, c0 = time.perf_counter(), time.process_time()
            f = optistrain.match(ref, cur, block=32, step=16, search=16, outliers=None, smooth=0,
                                 strategy="propagate", refine="icgn", shape=shape)
            te, ce = time.perf_counter() - t0, time.process_time() - c0
            ok = f.status == 0
            walls.setdefault(shape, []).append(te), cpus.setdefault(shape, []).append(ce)
            e2e[shape] = (te, ce, f.iterations[ok].mean(), rms(f.u[ok] - synthetic.truth(fld, f.points[ok])))
        t0, c0 = time.perf_counter(), time.process_time()
        flow = cv2.calcOpticalFlowFarneback(ref, cur, None, pyr_scale=0.5, levels=4, winsize=21, iterations=3,
                                            poly_n=7, poly_sigma=1.5, flags=0)
        tf, cf = time.perf_counter() - t0, time.process_time() - c0
        walls.setdefault("farneback", []).append(tf), cpus.setdefault("farneback", []).append(cf)
        for k, v in out.items():
            print(f"round {rep}: CSM {k}: n={v[0]} seed {v[1]:.3f} s wall ({v[4]:.3f} CPU), B-spline prefilter "
                  f"{v[2]:.3f} s, IC-GN {v[3]:.3f} s wall ({v[5]:.3f} CPU), total {v[1] + v[2] + v[3]:.3f} s; "
                  f"{v[6]:.2f} iterations/point, RMS {v[7]:.4f} px")
        for shape, v in e2e.items():
            print(f"round {rep}: match(refine='icgn', shape='{shape}', strategy='propagate') end to end {v[0]:.3f} s "
                  f"wall ({v[1]:.3f} CPU); {v[2]:.2f} iterations/point, RMS {v[3]:.4f} px")
        print(f"round {rep}: Farneback {tf:.3f} s wall ({cf:.3f} CPU)")
    med = {k: (np.median(walls[k]), np.median(cpus[k])) for k in walls}
    fb = med["farneback"]
    for shape in ("affine", "auto"):
        print(f"medians over {repeats} rounds: match(refine='icgn', shape='{shape}', propagate) {med[shape][0]:.3f} s "
              f"wall ({med[shape][1]:.3f} CPU), Farneback {fb[0]:.3f} s wall ({fb[1]:.3f} CPU): ratio "
              f"{med[shape][0] / fb[0]:.2f} wall, {med[shape][1] / fb[1]:.2f} CPU")
    print(f"load average after {os.getloadavg()}")


def noise_scaling():
    """Sweep RMS of IC-GN against the noise sigma (both images): a noise-limited estimator scales
    linearly with sqrt(sigma^2 + 1/12), the 1/12 GL^2 being the 8-bit quantisation."""
    shifts = np.linspace(0.0, 1.0, 11)
    print("| noise sigma (GL) | sweep RMS (px) | RMS / sqrt(sigma^2 + 1/12) |")
    print("|---|---|---|")
    for sigma in (0.0, 0.5, 1.0, 2.0):
        errs = []
        for i, s in enumerate(shifts):
            fld = synthetic.Translation(s, 0.3 * s)
            ref, cur = synthetic.pair((320, 320), field=fld, noise=sigma, seed=100 + i)
            f = optistrain.match(ref, cur, block=32, step=16, search=4, refine="icgn", outliers=None, smooth=0)
            errs.append(f.u[f.valid] - synthetic.truth(fld, f.points[f.valid]))
        r = rms(np.concatenate(errs))
        print(f"| {sigma:.1f} | {r:.5f} | {r / np.sqrt(sigma ** 2 + 1 / 12):.5f} |")


def cost_split(repeats=5, shapes=("affine", "quadratic"), size=(1024, 1024), blocks=(16, 32, 48)):
    """Single-thread IC-GN cost per subset pixel, per shape function: one call capped at 1 iteration
    (prepare + one sampling pass) against one capped at 3; the difference per extra iteration is the
    sampling pass. `size` (rows, cols): the pair; with block 64 (track's default at 24 Mpx) the grid
    step is 32, as there, else 16. Also the B-spline prefilter of the current image (1 thread)."""
    fld = synthetic.Translation(5.3, -2.7)
    ref, cur = synthetic.pair(size, field=fld, noise=1.0, seed=1)
    r32, c32 = ref.astype(np.float32), cur.astype(np.float32)
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        spline = _core.BSplineImage(c32, 1)
        times.append(time.process_time() - t0)
    print(f"{size[1]} x {size[0]}: B-spline prefilter {np.median(times):.3f} s CPU (1 thread, median of {repeats})")
    for block in blocks:
        f = optistrain.match(ref, cur, block=block, step=32 if block >= 64 else 16, search=8, outliers=None, smooth=0,
                             shift_iterations=0, refine=None)   # the CSM seed only
        for shape in shapes:
            cost = {}
            for cap in (1, 3):
                s = refine_settings(block, shape=shape, min_std=f.settings["min_std"], threads=1, max_iterations=cap)
                times = []
                for _ in range(repeats):
                    u, st = f.u.copy(), f.status.copy()
                    t0 = time.process_time()
                    _, it, _, _ = refine_icgn(r32, spline, f.points, u, st, s)
                    times.append(time.process_time() - t0)
                cost[cap] = (np.median(times) / len(u) / block ** 2 * 1e9, it.mean())
            per_pass = (cost[3][0] - cost[1][0]) / (cost[3][1] - cost[1][1])
            print(f"block {block} ({len(u)} points), {shape}: prepare + 1 pass {cost[1][0]:.1f} ns/px -> prepare "
                  f"{cost[1][0] - per_pass:.1f} ns/px, sampling pass {per_pass:.1f} ns/px (1 thread, CPU, median of "
                  f"{repeats})")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--split", action="store_true", help="only the per-pixel cost split of IC-GN")
    ap.add_argument("--split-size", type=int, nargs=2, default=(1024, 1024), metavar=("ROWS", "COLS"),
                    help="the pair of --split (e.g. 4000 6000 with --split-blocks 64: track's 24 Mpx case)")
    ap.add_argument("--split-blocks", type=int, nargs="+", default=(16, 32, 48))
    ap.add_argument("--split-shapes", nargs="+", default=("affine", "quadratic"))
    ap.add_argument("--noise", action="store_true", help="only the sweep RMS against the noise level")
    ap.add_argument("--speed", action="store_true", help="only the 2048 px speed case")
    args = ap.parse_args()
    if args.speed:
        speed(args.repeats)
        raise SystemExit
    if args.split:
        cost_split(shapes=tuple(args.split_shapes), size=tuple(args.split_size), blocks=tuple(args.split_blocks))
        raise SystemExit
    if args.noise:
        noise_scaling()
        raise SystemExit
    accuracy()
    if not args.quick:
        speed(args.repeats)
