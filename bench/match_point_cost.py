#!/usr/bin/env python3
"""What one point costs in ``core.match_points`` at 24 Mpx (6000 x 4000, block 64, step 32, search ±4,
default match settings, one thread): CPU microseconds per point, medians of 3 calls, for the search
path with 0, 1 and 2 image-shift steps, the path from a sub-pixel start (``starts``, 0.3 px off the
true 2 px shift: ``PointMatcher::match_started``), and the fixed part of a search (one candidate,
9 candidates without fit or steps).

Run ``python bench/match_point_cost.py``; results go to stdout (README "Sequences at 24 Mpx" quotes them).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_track  # noqa: E402  (the rendered 24 Mpx frames)

from optistrain import Settings  # noqa: E402
from optistrain.native import core, match_struct, struct_copy  # noqa: E402


def main() -> int:
    ref, cur = (np.asarray(x, np.float32) for x in bench_track.rendered_frames((4000, 6000), [0, 2]))
    m = match_struct(Settings.default().match, block=64, search=4, min_std=1.0, threads=1)
    ys, xs = np.mgrid[40:3960:32, 40:5960:32]
    centres = np.ascontiguousarray(np.stack([xs.ravel() + 31.5, ys.ravel() + 31.5], 1), dtype=np.float64)
    search_centres = np.full((len(centres), 2), 2, np.int32)
    starts = np.full((len(centres), 2), 2.3)

    def cost(settings, with_starts=False) -> float:
        seconds = []
        for _ in range(3):
            c0 = time.process_time()
            core.match_points(ref, cur, centres, search_centres, None, settings, *([starts] if with_starts else []))
            seconds.append(time.process_time() - c0)
        return float(np.median(seconds)) / len(centres) * 1e6

    print(f"{len(centres)} points, CPU us/point (one thread)")
    for steps in (0, 1, 2):
        line = f"search ±4, {steps} image-shift steps: {cost(struct_copy(m, shift_iterations=steps)):.1f}"
        if steps:
            line += f"; from a start: {cost(struct_copy(m, shift_iterations=steps), True):.1f}"
        print(line, flush=True)
    print(f"one candidate, no steps: {cost(struct_copy(m, shift_iterations=0, search=0)):.1f}")
    print(f"9 candidates, no fit, no steps: "
          f"{cost(struct_copy(m, shift_iterations=0, search=1, subpixel=core.Subpixel.none)):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
