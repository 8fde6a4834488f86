#!/usr/bin/env python3
"""How far ``icgn_start = "prediction"`` moves ``track()``'s results from ``icgn_start = "search"``,
on sequences with exact ground truth. With ``--refine icgn`` (the default) a point refined in the
previous frame starts IC-GN from its predicted sub-pixel displacement, without the CSM search; with
``--refine none`` (the CSM mode) a point valid in the previous frame takes its image-shift steps
from the prediction, without the integer search. Both against the search every frame.

Sequences (``optistrain.synthetic``, 256 x 256, noise 1 GL, block 32, step 16, search ±4): the
drift sequences of ``bench/bench_track.py`` (tensile ramp to 2 % with a 20 px drift, translation
0.3 px/frame) and the zigzag of ``bench/large_motion.py`` (15 px per frame with turns). Columns per
sequence and setting: RMS error against the truth over the valid points of the final frame and its
maximum over the frames, valid points in the final frame, the points started from the prediction
(``Track.timing["started"]``, all frames) and CPU seconds per frame; then, between the two
settings, the largest |du| (px, any component, any frame) over the points valid in both, and the
points valid in one run only (summed over the frames). The prediction run is repeated with 2
threads: its displacements must be identical.

Run ``python bench/track_start.py [--quick] [--refine icgn|none]`` (quick: 20 / 30 frames); results go
to stdout.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_track  # noqa: E402  (the drift sequences)
import large_motion  # noqa: E402  (the zigzag)

import optistrain  # noqa: E402
from optistrain import synthetic  # noqa: E402


def run(fields, start: str, threads: int, seed: int, refine, **options):
    frames = list(synthetic.sequence(bench_track.SHAPE, fields, noise=1.0, seed=seed))
    c0 = time.process_time()
    t = optistrain.track(frames, block=32, step=16, refine=refine, icgn_start=start, progress=False,
                         threads=threads, **options)
    cpu = (time.process_time() - c0) / len(frames)
    truth = np.stack([synthetic.truth(f, t.points) for f in fields])
    rms = [float(np.sqrt(np.mean(np.sum((t.u[k] - truth[k])[t.valid[k]] ** 2, axis=1)))) for k in range(1, len(t))]
    return t, rms, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="20 / 30 frame drift sequences")
    parser.add_argument("--refine", choices=("icgn", "none"), default="icgn", help="IC-GN or the CSM mode")
    args = parser.parse_args()
    refine = None if args.refine == "none" else "icgn"
    n_tensile, n_translation = (20, 30) if args.quick else (200, 300)
    cases = [(f"tensile {n_tensile} fr.", bench_track.tensile(n_tensile), 3, {"search": 4}),
             (f"translation {n_translation} fr.", bench_track.translation(n_translation), 3, {"search": 4}),
             ("zigzag 15 px/frame", [synthetic.Translation(x, y) for x, y in large_motion.ZIGZAG], 4, {})]
    print("| sequence | icgn_start | final / max RMS px | valid (final) | started | CPU s/frame | max \\|du\\| px "
          "| valid in one run only |")
    print("|---|---|---|---|---|---|---|---|")
    for label, fields, seed, options in cases:
        search, rms_s, cpu_s = run(fields, "search", 1, seed, refine, **options)
        pred, rms_p, cpu_p = run(fields, "prediction", 1, seed, refine, **options)
        pred2, _, _ = run(fields, "prediction", 2, seed, refine, **options)
        if not (np.array_equal(pred.u, pred2.u) and np.array_equal(pred.status, pred2.status)):
            raise AssertionError(f"{label}: 1 and 2 threads differ")
        both = search.valid & pred.valid
        du = float(np.abs(search.u - pred.u)[both].max())
        one = int((search.valid != pred.valid).sum())
        for name, t, rms, cpu in (("search", search, rms_s, cpu_s), ("prediction", pred, rms_p, cpu_p)):
            print(f"| {label} | {name} | {rms[-1]:.4f} / {max(rms):.4f} | {int(t.valid[-1].sum())} / "
                  f"{t.valid.shape[1]} | {t.timing['started']} | {cpu:.3f} | "
                  f"{f'{du:.2e}' if name == 'prediction' else '-'} | {one if name == 'prediction' else '-'} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
