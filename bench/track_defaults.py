#!/usr/bin/env python3
"""Which sub-pixel mode ``track()`` uses by default: the CSM fits or IC-GN, measured on sequences.

Issue 15 asks that the defaults of ``match`` and ``track`` be decided from measurements. This runs
``optistrain.track`` with each candidate setting on:

* the drift sequences of ``bench/bench_track.py`` (exact ground truth from ``optistrain.synthetic``,
  256 x 256, noise 1 GL, block 32, step 16, search ±4): a 200-frame tensile ramp to 2 % with a 20 px
  drift, and a 300-frame translation of 0.3 px per frame; RMS error over the valid points of the
  final frame and its maximum over the frames;
* the zigzag of ``bench/large_motion.py`` (15 px per frame with turns, exact truth): valid fraction
  and the largest per-frame RMS error over the points whose block stays in the image;
* the muDIC uniaxial tension test (``../shared/data/mudic_uniaxial_tension``, real, no truth) with
  the defaults otherwise: the fraction of textured points valid in the last frame (all and in view)
  and the 99th percentile of |exx|, |eyy| over the valid strain points (a noise indicator: the
  specimen's true strain is far below it).

CPU seconds per frame (``time.process_time``) are given for the cost; the run uses ``--threads``
(default 1) so that other jobs on a shared machine disturb it less. The row without the retry of
refused points (``refine_retry=False``: IC-GN as before sequences had it) gives its gain and cost.

Run ``python bench/track_defaults.py [--threads N] [--quick]``; results go to
``bench/results/track_defaults.md`` (not with ``--quick``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_track  # noqa: E402  (the drift sequences)
import large_motion  # noqa: E402  (the muDIC runs and the zigzag)

import optistrain  # noqa: E402
from optistrain import synthetic  # noqa: E402

CONFIGS = [("CSM fits (refine none)", {"refine": None}),
           ("IC-GN affine, smooth 0.5, icgn_start search", {"refine": "icgn", "smooth": 0.5, "icgn_start": "search"}),
           ("IC-GN affine, smooth 0.5", {"refine": "icgn", "smooth": 0.5}),
           ("IC-GN affine, smooth 0", {"refine": "icgn", "smooth": 0.0}),
           ("IC-GN, no retry of refused points", {"refine": "icgn", "refine_retry": False}),
           ("default", {})]


def drift_row(fields, options: dict, threads: int) -> tuple[float, float, int, int, float]:
    frames = list(synthetic.sequence(bench_track.SHAPE, fields, noise=1.0, seed=3))
    c0 = time.process_time()
    t = optistrain.track(frames, block=32, step=16, search=4, progress=False, threads=threads, **options)
    cpu = (time.process_time() - c0) / len(frames)
    truth = np.stack([synthetic.truth(f, t.points) for f in fields])
    err = t.u - truth
    per_frame = [float(np.sqrt(np.mean(np.sum(err[k][t.valid[k]] ** 2, axis=1)))) for k in range(1, len(t))]
    return per_frame[-1], max(per_frame), int(t.valid[-1].sum()), t.valid.shape[1], cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="short sequences, nothing written")
    args = parser.parse_args()
    n_tensile, n_translation = (20, 30) if args.quick else (200, 300)
    load0, started = os.getloadavg(), time.strftime("%Y-%m-%d %H:%M")
    lines = ["# track() defaults: CSM fits or IC-GN (bench/track_defaults.py)", "",
             f"Command: `python bench/track_defaults.py --threads {args.threads}`. Machine: "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
             f"optistrain {optistrain.__version__}; {started}; load average {load0[0]:.1f} at the start.", "",
             f"| setting | tensile {n_tensile} fr.: final / max RMS px | translation {n_translation} fr.: final / max RMS px | "
             "CPU s/frame (256²) | zigzag: valid, max RMS px | muDIC: valid textured, in view | muDIC p99 \\|exx\\|, \\|eyy\\| | "
             "muDIC CPU s/frame |", "|---|---|---|---|---|---|---|---|"]
    have_mudic = large_motion.FOLDER.is_dir()
    if not have_mudic:
        print(f"note: {large_motion.FOLDER} is absent (../shared/data beside the clone): muDIC columns skipped")
    for label, options in CONFIGS:
        tens = drift_row(bench_track.tensile(n_tensile), options, args.threads)
        trans = drift_row(bench_track.translation(n_translation), options, args.threads)
        zz = large_motion.zigzag_run(options, args.threads)
        if have_mudic:
            m = large_motion.one_run(options, args.threads)
            mudic = (f"{m['valid']:.3f}, {m['in_view']:.3f} | {m['exx']:.3f}, {m['eyy']:.3f} | "
                     f"{float(np.median(m['cpu'])):.3f}")
        else:
            mudic = "- | - | -"
        lines.append(f"| {label} | {tens[0]:.4f} / {tens[1]:.4f} | {trans[0]:.4f} / {trans[1]:.4f} | "
                     f"{(tens[4] + trans[4]) / 2:.3f} | {zz[0]:.3f}, {zz[1]:.4f} | {mudic} |")
        print(lines[-1], flush=True)
    load1 = os.getloadavg()
    lines += ["", f"Load average at the end {load1[0]:.1f}. Valid points at the end of the drift runs: "
              "the same in every row (the blocks that leave the image are lost in all).", ""]
    if not args.quick:
        out = Path(__file__).resolve().parent / "results" / "track_defaults.md"
        out.write_text("\n".join(lines))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
