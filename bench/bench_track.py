#!/usr/bin/env python3
"""Long-sequence tracking: drift of the base-image policies, and speed with its time split.

1. Drift (exact ground truth from optistrain.synthetic, 256 x 256, noise sigma 1 GL, block 32,
   step 16, search ±4):
   * tensile: 200 frames, uniaxial strain ramp to 2 % (Poisson 0.3) about the centre plus a rigid
     drift of (12, 16) px (20 px);
   * translation: 300 frames at (0.3, 0) px/frame (90 px in all).
   For each policy ("first", "previous", every=10, every=25, displacement 5 px, "auto"): RMS error
   over the valid points at the final frame and its maximum over all frames, and the number of
   base updates.
2. Speed: frames/s at 4 Mpx (2048 x 2048) and 24 Mpx (6000 x 4000) on 8-bit TIFF stacks written
   to a temporary folder (block 32, step 16, search ±4, results written to an HDF5 file), with the
   time split into reading, matching and writing, and the resident memory (VmRSS) sampled after
   every frame: its growth over the run shows whether memory stays flat with sequence length.

Run ``python bench/bench_track.py [--quick]``; results go to bench/results/track.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tifffile

import optistrain
from optistrain import synthetic

SHAPE = (256, 256)
POLICIES = [("first", {"update": "first"}), ("previous", {"update": "previous"}),
            ("every=10", {"update": 10}), ("every=25", {"update": 25}),
            ("displacement 5 px", {"update": "displacement", "max_displacement": 5.0}),
            ("auto", {"update": "auto"})]


def tensile(frames: int):
    c = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    return [synthetic.uniaxial(0.02 * k / (frames - 1), 0.3, center=c,
                               translation=(12.0 * k / (frames - 1), 16.0 * k / (frames - 1)))
            for k in range(frames)]


def translation(frames: int):
    return [synthetic.Translation(0.3 * k, 0.0) for k in range(frames)]


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def drift(name: str, fields, extra=None) -> list[str]:
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    lines = [f"### {name}: {len(frames)} frames\n", "| policy | final RMS (px) | max RMS over frames (px) | "
             "final mean error (x, y) px | valid at end | base updates | s |", "|---|---|---|---|---|---|---|"]
    for label, options in POLICIES + (extra or []):
        t0 = time.perf_counter()
        t = optistrain.track(frames, block=32, step=16, search=4, progress=False, **options)
        secs = time.perf_counter() - t0
        truth = np.stack([synthetic.truth(f, t.points) for f in fields])
        err = t.u - truth
        per_frame = [float(np.sqrt(np.mean(np.sum(err[k][t.valid[k]] ** 2, axis=1)))) for k in range(1, len(t))]
        bias = err[-1][t.valid[-1]].mean(axis=0)
        lines.append(f"| {label} | {per_frame[-1]:.4f} | {max(per_frame):.4f} | ({bias[0]:+.4f}, {bias[1]:+.4f}) | "
                     f"{int(t.valid[-1].sum())}/{t.valid.shape[1]} | {int(t.updated.sum())} | {secs:.1f} |")
        print(lines[-1], flush=True)
    return lines + [""]


def speed(shape, frames: int, folder: Path) -> list[str]:
    rows, cols = shape
    pad = 2 * frames + 8
    pattern = synthetic.speckle_pattern((rows + pad, cols + pad), seed=1)
    t0 = time.perf_counter()
    big = synthetic.render(pattern, (rows + pad, cols + pad), noise=1.0, seed=2)
    render_s = time.perf_counter() - t0
    stack = folder / f"stack_{rows}x{cols}.tif"
    with tifffile.TiffWriter(stack) as tif:
        for k in range(frames):   # a rigid motion of (1, 1) px/frame: integer crops of one render
            tif.write(np.ascontiguousarray(big[pad - k - 4: pad - k - 4 + rows, pad - k - 4: pad - k - 4 + cols]))
    del big
    rss = []
    out = folder / f"run_{rows}x{cols}.h5"
    t0 = time.perf_counter()
    t = optistrain.track(stack, block=32, step=16, search=4, update="auto", out=out, overwrite=True, progress=False,
                         callback=lambda i, f: rss.append(rss_mib()))
    wall = time.perf_counter() - t0
    tm = t.timing
    err = t.u[-1] - (frames - 1)
    ok = t.valid[-1]
    mpx = rows * cols / 1e6
    return [f"| {cols} x {rows} ({mpx:.0f} Mpx) | {len(t.points)} | {frames} | {frames / wall:.2f} | "
            f"{tm['read']:.1f} / {tm['match']:.1f} / {tm['write']:.2f} | {rss[1]:.0f} -> {rss[-1]:.0f} | "
            f"{np.sqrt(np.mean(np.sum(err[ok] ** 2, 1))):.4f} | (render {render_s:.0f} s, untimed) |"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter sequences (for a smoke test)")
    parser.add_argument("--no-speed", action="store_true")
    args = parser.parse_args()
    scale = 4 if args.quick else 1
    lines = ["# Tracking benchmark (bench/bench_track.py)", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
             f"{platform.python_version()}, optistrain {optistrain.__version__}; "
             f"{time.strftime('%Y-%m-%d %H:%M')}. Wall times on a shared machine are upper bounds.", "",
             "## Drift of the base-image policies (256 x 256, noise 1 GL, block 32, step 16, search ±4)", ""]
    lines += drift("tensile: strain ramp to 2 % + 20 px drift", tensile(200 // scale),
                   [("auto, smooth=1.0", {"update": "auto", "smooth": 1.0})])
    lines += drift("translation: 0.3 px/frame", translation(300 // scale))
    if not args.no_speed:
        lines += ["## Speed (block 32, step 16, search ±4, update auto, 8-bit TIFF stack -> HDF5)", "",
                  "| frame | points | frames | frames/s | read / match / write (s) | VmRSS MiB (frame 1 -> last) | "
                  "final RMS (px) | note |", "|---|---|---|---|---|---|---|---|"]
        with tempfile.TemporaryDirectory() as tmp:
            for shape, frames in (((2048, 2048), 24 // scale), ((4000, 6000), 8 // max(1, scale // 2))):
                lines += speed(shape, frames, Path(tmp))
                print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if not args.quick:
        Path(__file__).with_name("results").joinpath("track.md").write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
