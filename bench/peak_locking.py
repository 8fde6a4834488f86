#!/usr/bin/env python3
"""Peak locking: the sub-pixel bias of optistrain.match against the sub-pixel shift.

A reference speckle image and one current image per shift s = 0, 0.05, ..., 1.0 px are rendered
from the same pattern (independent noise, sigma 1 GL, 8-bit), for a shift along x, (s, 0), and a
diagonal one, (s, s). Each pair is matched with block 32, step 16, search 16 by four
configurations: the paper's method (``shift_iterations=0``) and the default image-shift
refinement, each with ``subpixel="gaussian"`` (2-D Gaussian LM fit) and ``"gaussian_3point"``.

For every shift and configuration: the mean (bias) and standard deviation, over the valid points,
of the error component along the shift direction, and the standard deviation of the component
across it. Prints the tables, the RMS over the sweep
(of the bias curve, and of the error vector over all points and shifts), and saves the plot
bench/results/peak_locking.png (and the numbers as JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import optistrain
from optistrain import synthetic

RESULTS = Path(__file__).resolve().parent / "results"
BLOCK, STEP, SEARCH = 32, 16, 16
SHIFTS = np.round(np.arange(0.0, 1.0 + 1e-9, 0.05), 2)
DIRECTIONS = {"x": np.array([1.0, 0.0]), "diagonal": np.array([1.0, 1.0])}
CONFIGS = {
    "paper, gaussian": dict(shift_iterations=0, subpixel="gaussian"),
    "paper, 3-point": dict(shift_iterations=0, subpixel="gaussian_3point"),
    "default, gaussian": dict(subpixel="gaussian"),
    "default, 3-point": dict(subpixel="gaussian_3point"),
}


def render_frames(size, direction, seed):
    """Reference image and one current image per shift along `direction` (unit per shift step)."""
    fields = [synthetic.Translation(*(s * direction)) for s in SHIFTS]
    frames = list(synthetic.sequence((size, size), [None, *fields], noise=1.0, seed=seed))
    return frames[0], frames[1:], fields


def errors(ref, cur, field, threads, options):
    """Error vectors (n, 2) at the valid points of one match."""
    f = optistrain.match(ref, cur, block=BLOCK, step=STEP, search=SEARCH, threads=threads,
                         **{"refine": None, **options})   # the CSM estimators ("default" = the CSM mode's)
    return (f.u - synthetic.truth(field, f.points))[f.valid]


def summarise(errs, along):
    """Per-shift statistics of a list of (n, 2) error arrays, and RMS over the sweep."""
    across = np.array([-along[1], along[0]])
    par = [e @ along for e in errs]
    return dict(
        bias=[float(p.mean()) for p in par],
        std=[float(p.std()) for p in par],
        std_across=[float((e @ across).std()) for e in errs],
        mean_x=[float(e[:, 0].mean()) for e in errs],
        mean_y=[float(e[:, 1].mean()) for e in errs],
        valid=[int(len(e)) for e in errs],
        rms_bias=float(np.sqrt(np.mean(np.square([p.mean() for p in par])))),
        rms_error=float(np.sqrt(np.mean(np.concatenate([np.sum(e**2, axis=1) for e in errs])))),
    )


def sweep(size, threads, seed):
    """results[direction][config]: see summarise()."""
    results = {}
    for name, direction in DIRECTIONS.items():
        ref, curs, fields = render_frames(size, direction, seed)
        along = direction / np.linalg.norm(direction)
        results[name] = {}
        for config, options in CONFIGS.items():
            errs = [errors(ref, cur, field, threads, options) for cur, field in zip(curs, fields)]
            results[name][config] = summarise(errs, along)
            print(f"  {name:<8s} {config:<18s} done", flush=True)
    return results


def print_tables(results):
    for name, by_config in results.items():
        print(f"\nshift direction {name} (shift s px: u = s * {DIRECTIONS[name].tolist()}); "
              "bias/std along the shift / std across it, px")
        print(f"{'s px':>5s} " + " ".join(f"{c:>24s}" for c in by_config))
        for i, s in enumerate(SHIFTS):
            cells = [f"{r['bias'][i]:+.4f}/{r['std'][i]:.4f}/{r['std_across'][i]:.4f}" for r in by_config.values()]
            print(f"{s:5.2f} " + " ".join(f"{c:>24s}" for c in cells))
    print("\nRMS over the sweep (px): bias = RMS of the bias curve; error = RMS error vector over all points")
    print(f"{'direction':<10s} {'configuration':<18s} {'RMS bias':>9s} {'RMS error':>10s}")
    for name, by_config in results.items():
        for config, r in by_config.items():
            print(f"{name:<10s} {config:<18s} {r['rms_bias']:9.4f} {r['rms_error']:10.4f}")


STYLES = {"paper, gaussian": ("C0", "-"), "paper, 3-point": ("C1", "--"),
          "default, gaussian": ("C2", "-"), "default, 3-point": ("C3", "--")}


def plot(results, path):
    """Top row: bias along the shift; bottom row: std along (thick) and across (thin) it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(6 * len(results), 7.5), sharex=True, sharey="row",
                             squeeze=False)
    for col, (name, by_config) in enumerate(results.items()):
        top, bottom = axes[0, col], axes[1, col]
        for config, r in by_config.items():
            colour, dash = STYLES[config]
            top.plot(SHIFTS, r["bias"], color=colour, ls=dash, marker="o", ms=3,
                     label=f"{config} (RMS bias {r['rms_bias']:.4f})")
            bottom.plot(SHIFTS, r["std"], color=colour, ls=dash, lw=2, label=f"{config}, along")
            bottom.plot(SHIFTS, r["std_across"], color=colour, ls=dash, lw=0.8, label=f"{config}, across")
        top.axhline(0.0, color="k", lw=0.6)
        top.set_title(f"shift u = s x {DIRECTIONS[name].tolist()}")
        bottom.set_xlabel("sub-pixel shift s (px)")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
        top.legend(fontsize=8)
    axes[0, 0].set_ylabel("bias along the shift (px)")
    axes[1, 0].set_ylabel("std of the error (px)")
    fig.legend(*axes[1, 0].get_legend_handles_labels(), loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(f"optistrain peak locking: block {BLOCK}, step {STEP}, 8-bit, noise 1 GL; "
                 "std: thick along the shift, thin across it")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=1024, help="image side, px (default 1024: 3844 points)")
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--quick", action="store_true",
                   help="CI smoke run: 160 px images, nothing written unless --png/--json are given")
    p.add_argument("--png", type=Path, help="plot file (default bench/results/peak_locking.png)")
    p.add_argument("--json", type=Path, help="numbers (default bench/results/peak_locking.json)")
    args = p.parse_args(argv)
    if args.quick:
        args.size = 160
    else:
        args.png = args.png or RESULTS / "peak_locking.png"
        args.json = args.json or RESULTS / "peak_locking.json"
    return args


def main(argv=None):
    args = parse_args(argv)
    print(f"peak locking: {args.size}x{args.size} px, {len(SHIFTS)} shifts x {len(DIRECTIONS)} directions")
    results = sweep(args.size, args.threads, args.seed)
    print_tables(results)
    if args.png:
        plot(results, args.png)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = dict(size=args.size, block=BLOCK, step=STEP, shifts=SHIFTS.tolist(), results=results)
        args.json.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
