#!/usr/bin/env python3
"""Why IC-GN stops at its iteration cap on the muDIC tension frames although the ZNCC is ~0.95-0.98.

Issue 15 ("coverage of the IC-GN default in sequences"): ``track()``'s IC-GN default keeps fewer
textured muDIC points than the CSM mode (``bench/track_defaults.py``), and many of the points it
loses first failed at the cap of ``max_iterations`` = 50 with a high ZNCC. This measures what those
iterations do, in three parts:

1. **Traces** on the first step of the test (``ut_151`` -> ``ut_161``): the CSM mode's frame-1
   displacements (``track(..., refine=None)`` of the two frames) seed the core's IC-GN
   (``core.refine_points``, affine, the defaults of :func:`optistrain.analysis.refinement.refine_settings`,
   zero seed gradient), as the tracker's first pass does. For the points stopped at the cap with a
   ZNCC above 0.9, each iteration is replayed (the IC-GN state is the warp alone, so a chain of
   one-iteration calls with the acceptance tests off reproduces the iterations): the update norm the
   core's convergence test uses (|du|^2 + |dv|^2 + h^2 |d grad|^2, h = (block - 1) / 2, tolerance
   1e-3), the ZNCC, the cosine between successive updates (+1: a steady drift, -1: oscillation), and
   the ratio of successive update norms. The *textured share* of a subset is the fraction of its
   pixels whose 7 x 7 neighbourhood has a grey-level standard deviation above 10 GL (the specimen's
   speckle; the background beside it is smooth). Each capped point is also run to 2000 iterations
   with the default acceptance tests (1 px from the seed, |gradient| <= 0.5, ZNCC >= 0.5).
2. **Ground truth** for the same geometry (``optistrain.synthetic``): a speckled region that
   translates by (0.4, 2.3) px beside a featureless static background (grey 230, the edge moving
   with the speckle), noise 1 GL, subsets of 32 px centred at several distances from the edge,
   IC-GN seeded 0.42-0.58 px from the truth: converged fraction at the cap of 50, iterations,
   ZNCC, and the error of the result without the acceptance tests (against the speckle's motion).
   2b. The results IC-GN would give beyond ``max_shift`` (1 px from the seed), against the truth: a
   synthetic neck (a strain band of peak 20-35 %), IC-GN seeded with the CSM mode's estimates.
3. **Sequences**: the whole muDIC folder tracked with the defaults and with a larger cap
   (``max_iterations``) or a larger accepted move from the seed (the core's ``max_shift``, not a
   user option: set here on the struct the tracker builds): the textured fraction valid at the end
   (all and in view, as ``bench/track_defaults.py``), p99 |exx|, |eyy|, and for the points valid
   only with the change, the median distance to the CSM mode's displacement at the same points (in
   the defaults' row: over the points valid in both the defaults' and the CSM mode's run, for scale).

Run ``python bench/icgn_convergence.py [--threads 1]`` (about 1 min); writes
``bench/results/icgn_convergence.md``. Needs ``../shared/data``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

import optistrain
from optistrain import Status, synthetic
from optistrain.analysis.refinement import refine_settings
from optistrain.io.grey import read_image
from optistrain.analysis.tracking import sequence
from optistrain.native import core, struct_copy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import large_motion  # noqa: E402  (the muDIC folder and its run)

BLOCK, CAP, LONG = 32, 50, 2000
CONVERGED, DIVERGED = int(core.RefineOutcome.converged), int(core.RefineOutcome.diverged)


def one_step(ref, spline, centre, p, settings):
    """One IC-GN iteration from the parameters `p` (12,): (new parameters, ZNCC before the step, outcome)."""
    free = struct_copy(settings, tolerance=1e30, max_iterations=1, max_shift=1e30, max_gradient=1e30,
                       min_zncc=-1e30, threads=1)
    q, _, zncc, outcome = core.refine_points(ref, spline, centre[None], p[None].copy(), np.ones(1, np.uint8), free)
    return q[0], float(zncc[0]), int(outcome[0])


def affine(p):
    return np.array([[1 + p[2], p[3], p[0]], [p[4], 1 + p[5], p[1]], [0.0, 0.0, 1.0]])


def trace(ref, spline, centre, seed, settings, iterations):
    """Rows (iteration, u, v, vx, vy, ZNCC before the step, update norm, update in the scaled
    parameters (6,)): the core's iterations replayed one by one."""
    h = 0.5 * (settings.block - 1)
    p, rows = seed.copy(), []
    for it in range(1, iterations + 1):
        q, zncc, outcome = one_step(ref, spline, centre, p, settings)
        if outcome != CONVERGED:  # left the image or lost texture
            break
        m = np.linalg.solve(affine(q), affine(p))  # the increment: W(dp) = W(q)^-1 o W(p)
        dp = np.array([m[0, 2], m[1, 2], h * (m[0, 0] - 1), h * m[0, 1], h * m[1, 0], h * (m[1, 1] - 1)])
        rows.append((it, p[0], p[1], p[4], p[5], zncc, float(np.linalg.norm(dp)), dp))
        p = q
    return rows


def textured_share(image, centres, block):
    """Fraction of each subset's pixels whose 7 x 7 grey-level std is above 10 GL."""
    img = image.astype(np.float64)
    mean = ndimage.uniform_filter(img, 7)
    std = np.sqrt(np.maximum(ndimage.uniform_filter(img * img, 7) - mean * mean, 0.0))
    share = ndimage.uniform_filter((std > 10.0).astype(np.float64), block)
    x = np.clip(np.rint(centres[:, 0]).astype(int), 0, img.shape[1] - 1)
    y = np.clip(np.rint(centres[:, 1]).astype(int), 0, img.shape[0] - 1)
    return share[y, x]


def traces_part(threads: int) -> list[str]:
    files = sorted(large_motion.FOLDER.glob("*.tif"))[:2]
    images = [np.asarray(read_image(f), dtype=np.float32) for f in files]
    t = optistrain.track(images, refine=None, block=BLOCK, step=16, progress=False, threads=threads)
    ok = t.status[1] == int(Status.ok)
    centres = np.ascontiguousarray(t.points[ok])
    seeds = np.zeros((len(centres), 12))
    seeds[:, :2] = t.u[1][ok]
    ref, spline = images[0], core.BSplineImage(images[1], threads)
    s = refine_settings(BLOCK, threads=threads)
    _, iters, zncc, outcome = core.refine_points(ref, spline, centres, seeds, None, s)
    capped = np.flatnonzero((outcome == DIVERGED) & (iters == CAP) & (zncc > 0.9))
    converged = outcome == CONVERGED
    share = textured_share(ref, centres, BLOCK)
    long = struct_copy(s, max_iterations=LONG)
    p_long, it_long, _, out_long = core.refine_points(ref, spline, np.ascontiguousarray(centres[capped]),
                                                      np.ascontiguousarray(seeds[capped]), None, long)
    cosines, ratios, traced = [], [], {}
    for i in capped:
        rows = trace(ref, spline, centres[i], seeds[i], s, 60)
        traced[i] = rows
        steps = np.array([r[7] for r in rows[-11:-1]])
        unit = steps / np.linalg.norm(steps, axis=1, keepdims=True)
        cosines.append(float(np.mean(np.sum(unit[1:] * unit[:-1], axis=1))))
        norms = np.array([r[6] for r in rows[29:50]])
        ratios.append(float(np.exp(np.mean(np.diff(np.log(norms))))))
    late = out_long == CONVERGED
    moved = np.hypot(*(p_long[late, :2] - seeds[capped][late, :2]).T)
    lines = ["## 1. Traces: muDIC frame 0 -> 1, IC-GN seeded with the CSM mode's displacements", "",
             f"{ok.sum()} points ok in the CSM mode; IC-GN: {converged.sum()} converged, "
             f"{int(np.sum((outcome == DIVERGED) & (iters == CAP)))} stopped at the cap of {CAP}, "
             f"{len(capped)} of them with a ZNCC above 0.9.", "",
             "| | points | textured share of the subset: median (p10-p90) |", "|---|---|---|",
             f"| converged | {converged.sum()} | {np.median(share[converged]):.2f} "
             f"({np.percentile(share[converged], 10):.2f}-{np.percentile(share[converged], 90):.2f}) |",
             f"| at the cap, ZNCC > 0.9 | {len(capped)} | {np.median(share[capped]):.2f} "
             f"({np.percentile(share[capped], 10):.2f}-{np.percentile(share[capped], 90):.2f}) |", "",
             "| textured share | points | at the cap | at the cap, ZNCC > 0.9 |", "|---|---|---|---|"]
    at_cap = (outcome == DIVERGED) & (iters == CAP)
    for lo, hi in ((0.0, 0.3), (0.3, 0.5), (0.5, 0.8), (0.8, 1.01)):
        b = (share >= lo) & (share < hi)
        lines.append(f"| {lo:.1f}-{min(hi, 1.0):.1f} | {b.sum()} | {np.mean(at_cap[b]):.3f} | "
                     f"{np.mean((at_cap & (zncc > 0.9))[b]):.3f} |")
    lines += ["",
             f"At the cap (iterations 40-50): cosine between successive updates median {np.median(cosines):.2f} "
             f"(p10 {np.percentile(cosines, 10):.2f}: a steady drift in one direction, no oscillation); "
             f"ratio of successive update norms over iterations 30-50 median {np.median(ratios):.3f} "
             f"(p10 {np.percentile(ratios, 10):.3f}, p90 {np.percentile(ratios, 90):.3f}: slow linear convergence at "
             f"best, from update norms far above the tolerance 1e-3, not a stall at the noise level). "
             f"With {LONG} iterations and the default acceptance tests, {late.sum()} of the {len(capped)} converge "
             f"(median {np.median(it_long[late]) if late.any() else 0:.0f} iterations), "
             f"{np.median(moved) if late.any() else 0:.2f} px (median) from their CSM seed.", ""]
    # four traces, at the ZNCC quartiles and the 90th percentile of the capped points
    by_zncc = sorted(capped, key=lambda i: zncc[i])
    pick = [by_zncc[int(q * (len(by_zncc) - 1))] for q in (0.25, 0.5, 0.75, 0.9)]
    for i in pick:
        rows = traced[i]
        lines += [f"Point ({centres[i, 0]:.1f}, {centres[i, 1]:.1f}), textured share {share[i]:.2f}, ZNCC at the cap "
                  f"{zncc[i]:.3f}, "
                  f"CSM seed ({seeds[i, 0]:.3f}, {seeds[i, 1]:.3f}) px:", "",
                  "| iteration | u px | v px | vx | vy | ZNCC | update norm |", "|---|---|---|---|---|---|---|"]
        for r in rows:
            if r[0] in (1, 2, 3, 5, 10, 20, 30, 40, 50, 60):
                lines.append(f"| {r[0]} | {r[1]:.4f} | {r[2]:.4f} | {r[3]:.4f} | {r[4]:.4f} | {r[5]:.5f} | {r[6]:.2e} |")
        lines.append("")
    return lines


def synthetic_part() -> list[str]:
    shape, t, edge = (256, 256), (0.4, 2.3), 128.0
    pattern = synthetic.speckle_pattern(shape, seed=5)
    x = np.arange(shape[1])[None, :].astype(np.float64)

    def beside_background(image, e):  # grey 230 beyond x = e, a 1 px linear ramp at the edge
        w = np.clip(e - x + 0.5, 0.0, 1.0)
        return w * image + (1.0 - w) * 230.0

    rng = np.random.default_rng(1)
    ref = (beside_background(synthetic.render(pattern, shape, None, bits=None), edge)
           + rng.normal(0.0, 1.0, shape)).astype(np.float32)
    cur = (beside_background(synthetic.render(pattern, shape, synthetic.Translation(*t), bits=None), edge + t[0])
           + rng.normal(0.0, 1.0, shape)).astype(np.float32)
    spline = core.BSplineImage(cur, 1)
    s = refine_settings(BLOCK, threads=1)
    free = struct_copy(s, max_shift=1e30, max_gradient=1e30, min_zncc=-1e30)
    lines = ["## 2. Ground truth: a subset beside a featureless background (synthetic)", "",
             "| centre beyond the edge, px | speckled columns of 32 | converged at the cap of 50 | median iterations | "
             "median ZNCC | error without the acceptance tests: median / max px |", "|---|---|---|---|---|---|"]
    for off in (-20, -8, 0, 4, 8, 11):
        cy = np.arange(40.5, 216.0, 16.0)
        centres = np.ascontiguousarray(np.stack([np.full_like(cy, edge + off), cy], axis=1).repeat(2, axis=0))
        seeds = np.zeros((len(centres), 12))
        seeds[:, :2] = t + np.tile([[0.3, 0.3], [-0.3, 0.5]], (len(cy), 1))
        _, iters, zncc, outcome = core.refine_points(ref, spline, centres, seeds, None, s)
        p, _, _, out_free = core.refine_points(ref, spline, centres, seeds, None, free)
        err = np.hypot(*(p[:, :2] - t).T)
        err = err[out_free == CONVERGED]
        lines.append(f"| {off:+d} | {min(32, max(0, 16 - off))} | {np.mean(outcome == CONVERGED):.2f} | "
                     f"{np.median(iters):.0f} | {np.median(zncc):.3f} | "
                     f"{np.median(err):.3f} / {err.max():.2f} |")
    return lines + [""]


def neck_part() -> list[str]:
    """IC-GN results more than max_shift from the CSM estimate, against the truth, on a synthetic neck."""
    shape, y0 = (512, 256), 256.0
    s = refine_settings(BLOCK, threads=1)
    free = struct_copy(s, max_shift=1e30, max_gradient=1e30)
    lines = ["## 2b. Ground truth: results beyond max_shift on a synthetic neck", "",
             "v = A w tanh((y - 256) / w) (strain A / cosh^2, peak A), u = -0.4 (x - 128) A / cosh^2, 512 x 256, "
             "noise 1 GL; CSM mode (`match(refine=None)`, block 32, step 16, search 16), then IC-GN from its "
             "estimates with max_shift and max_gradient off.", "",
             "| peak strain A, width w px | CSM ok | IC-GN converged (default tests) | moved > 1 px | "
             "their error: CSM / IC-GN, median px | all: CSM / IC-GN, median px |", "|---|---|---|---|---|---|"]
    for a, w in ((0.2, 20.0), (0.35, 20.0), (0.35, 12.0)):
        def neck(X, a=a, w=w):
            x, y = X[:, 0] - 128.0, X[:, 1] - y0
            return np.stack([-0.4 * x * a / np.cosh(y / w) ** 2, a * w * np.tanh(y / w)], axis=1)
        field = synthetic.FunctionField(neck)
        ref, cur = (im.astype(np.float32) for im in synthetic.pair(shape, field, noise=1.0, seed=3))
        m = optistrain.match(ref, cur, refine=None, block=BLOCK, step=16, search=16, threads=1)
        ok = m.status == int(Status.ok)
        truth = synthetic.truth(field, m.points)[ok]
        centres = np.ascontiguousarray(m.points[ok])
        seeds = np.zeros((len(centres), 12))
        seeds[:, :2] = m.u[ok]
        spline = core.BSplineImage(cur, 1)
        _, _, _, out_default = core.refine_points(ref, spline, centres, seeds, None, s)
        p, _, _, out = core.refine_points(ref, spline, centres, seeds, None, free)
        e_csm, e_icgn = np.hypot(*(seeds[:, :2] - truth).T), np.hypot(*(p[:, :2] - truth).T)
        far = (out == CONVERGED) & (np.hypot(*(p[:, :2] - seeds[:, :2]).T) > 1.0)
        lines.append(f"| {a}, {w:.0f} | {ok.sum()} | {np.mean(out_default == CONVERGED):.3f} | {far.sum()} | "
                     f"{np.median(e_csm[far]):.3f} / {np.median(e_icgn[far]):.3f} | "
                     f"{np.median(e_csm):.3f} / {np.median(e_icgn[out == CONVERGED]):.3f} |")
    return lines + [""]


def sequence_part(threads: int) -> list[str]:
    csm = optistrain.track(large_motion.FOLDER, refine=None, progress=False, threads=threads)
    textured = ~np.isin(csm.status[0], (int(Status.low_texture), int(Status.outside)))
    in_view = textured & (csm.points[:, 1] >= 180)
    original = sequence.refine_struct_for

    def run(options: dict, core_fields: dict):
        def with_fields(r, block, th):
            return struct_copy(original(r, block, th), **core_fields)
        sequence.refine_struct_for = with_fields
        try:
            c0 = time.process_time()
            t = optistrain.track(large_motion.FOLDER, progress=False, threads=threads, **options)
            return t, time.process_time() - c0
        finally:
            sequence.refine_struct_for = original

    lines = ["## 3. The muDIC sequence with a larger cap or a larger accepted move", "",
             "| run | valid textured, in view | p99 \\|exx\\|, \\|eyy\\| | valid only with the change | "
             "their median \\|u - u_CSM\\| px | CPU s |", "|---|---|---|---|---|---|"]
    e = optistrain.strain(csm.field(len(csm) - 1))
    lines.append(f"| CSM mode (refine=None) | {csm.valid[-1][textured].mean():.4f}, {csm.valid[-1][in_view].mean():.4f} | "
                 f"{np.percentile(np.abs(e.exx[e.valid]), 99):.3f}, {np.percentile(np.abs(e.eyy[e.valid]), 99):.3f} | - | - | - |")
    base = None
    for label, options, fields in [("defaults (max_iterations 50, max_shift 1 px)", {}, {}),
                                   ("max_iterations 200", {"max_iterations": 200}, {}),
                                   ("max_iterations 1000", {"max_iterations": 1000}, {}),
                                   ("max_shift 2 px", {}, {"max_shift": 2.0}),
                                   ("max_shift 3 px", {}, {"max_shift": 3.0})]:
        t, cpu = run(options, fields)
        e = optistrain.strain(t.field(len(t) - 1))
        v = t.valid[-1]
        if base is None:  # the defaults: the points valid in both runs, for scale
            base = t
            both = v & textured & csm.valid[-1]
            d = np.linalg.norm(t.u[-1][both] - csm.u[-1][both], axis=1)
            gained = f"(valid in both: {both.sum()}) | {np.median(d):.3f}"
        else:
            new = v & ~base.valid[-1] & textured & csm.valid[-1]
            d = np.linalg.norm(t.u[-1][new] - csm.u[-1][new], axis=1)
            gained = f"{new.sum()} | {np.median(d):.2f}" if new.any() else "0 | -"
        lines.append(f"| {label} | {v[textured].mean():.4f}, {v[in_view].mean():.4f} | "
                     f"{np.percentile(np.abs(e.exx[e.valid]), 99):.3f}, {np.percentile(np.abs(e.eyy[e.valid]), 99):.3f} | "
                     f"{gained} | {cpu:.1f} |")
        print(lines[-1], flush=True)
    return lines + [""]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if not large_motion.FOLDER.is_dir():
        print(f"benchmark data {large_motion.FOLDER} is absent (it sits beside the clone, ../shared/data)")
        return 1
    load0, started = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M")
    lines = ["# IC-GN at its iteration cap on the muDIC frames (bench/icgn_convergence.py)", "",
             f"Command: `python bench/icgn_convergence.py --threads {args.threads}`. Machine: "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
             f"optistrain {optistrain.__version__}; {started}; load average {load0[0]:.1f} at the start. "
             "What each part measures: the script's docstring.", ""]
    for part in (traces_part(args.threads), synthetic_part(), neck_part(), sequence_part(args.threads)):
        lines += part
        print("\n".join(part), flush=True)
    out = Path(__file__).resolve().parent / "results" / "icgn_convergence.md"
    out.write_text("\n".join(lines))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
