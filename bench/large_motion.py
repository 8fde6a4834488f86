#!/usr/bin/env python3
"""Large motion in a sequence: the re-search of lost points against a narrow and a wide search.

Data: the muDIC uniaxial tension test (``../shared/data/mudic_uniaxial_tension``, every 10th
camera frame, 871 x 2050 px; the moving end travels ~15 px per step, 140 px in all; no ground
truth). Every row runs ``optistrain.track(folder, ...)`` with the defaults (block 32 and step 16 by
image size, update "auto", velocity prediction, no ROI, as a new user's first run) in the CSM mode
(``refine=None``; IC-GN, the default since, in ``bench/track_defaults.py``) and:

* ``search 4, no re-search``: ``research=None`` (what the defaults did before);
* ``search 4 + re-search (default)``: ``research="neighbours"``, ``max_search=64``;
* ``search 4 + widen only``: ``research="widen"``;
* ``search 16, no re-search``: the hand-tuned wide search.

Columns: the fraction of the *textured* points (status in frame 0 neither low_texture nor outside;
the smooth background beside the specimen counts too, and stays low_score in every run) valid in
the last frame, over all of them and over those still in view (Y >= 180 px: the end travels 140 px
up, so the material above Y = 156 px has left the image and any match there is spurious); points
measured again by the re-search (``Track.timing["researched"]``); the
99th percentile of |exx| and |eyy| over the valid strain points of the last frame (default
``strain_support`` 0.5); and the time per frame: CPU (``time.process_time``, all threads) and
wall, medians over frames 1-9 and over the repeats, and frame 1 alone (the first step, where the
prediction is still zero and most points are re-searched). The runs are interleaved (each round
runs every row once) so that load changes spread over all rows; the load average is printed.

A second table runs the same rows on a synthetic sequence with exact ground truth
(``optistrain.synthetic``, 256 x 256, noise 1 GL, block 32, step 16): a translation of 15 px per
frame that turns (the tests' ``ZIGZAG``: (0, 0), (15, -10), (30, -20), (45, -10), (30, 0), (15, 10),
(0, 20) px), so the velocity prediction is 20 and 30 px off at the turns. Columns: the fraction of
the points whose block stays in the image valid over frames 1-6, the largest per-frame RMS error
over those points (valid or not: lost points carry their neighbours' estimate), and the points
measured again.

Run ``python bench/large_motion.py [--repeats 3] [--threads N] [--quick]``; results go to
``bench/results/large_motion.md`` (not with ``--quick``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import optistrain
from optistrain import Status, synthetic

FOLDER = Path(__file__).resolve().parents[2] / "shared" / "data" / "mudic_uniaxial_tension"
# In the CSM mode (refine=None), as measured in results/large_motion.md: IC-GN, track()'s default
# since then, is compared with it in bench/track_defaults.py (and both in tests/test_large_motion.py).
ROWS = [("search 4, no re-search", dict(research=None, refine=None)),
        ("search 4 + re-search (default)", dict(refine=None)),
        ("search 4 + widen only", dict(research="widen", refine=None)),
        ("search 16, no re-search", dict(search=16, research=None, refine=None))]


def one_run(options: dict, threads: int | None) -> dict:
    """Track the folder once; per-frame CPU and wall times from the callback's clock."""
    stamps = []

    def clock(t, field):
        stamps.append((time.process_time(), time.perf_counter()))

    c0, w0 = time.process_time(), time.perf_counter()
    t = optistrain.track(FOLDER, progress=False, callback=clock, threads=threads, **options)
    cpu = np.diff([c0] + [s[0] for s in stamps])
    wall = np.diff([w0] + [s[1] for s in stamps])
    textured = ~np.isin(t.status[0], (int(Status.low_texture), int(Status.outside)))
    e = optistrain.strain(t.field(len(t) - 1))
    in_view = textured & (t.points[:, 1] >= 180)
    return dict(valid=float(t.valid[-1][textured].mean()), in_view=float(t.valid[-1][in_view].mean()),
                researched=int(t.timing["researched"]),
                exx=float(np.percentile(np.abs(e.exx[e.valid]), 99)),
                eyy=float(np.percentile(np.abs(e.eyy[e.valid]), 99)),
                cpu=cpu[1:], wall=wall[1:], points=len(t.points), textured=int(textured.sum()), frames=len(t))


ZIGZAG = [(0, 0), (15, -10), (30, -20), (45, -10), (30, 0), (15, 10), (0, 20)]


def zigzag_run(options: dict, threads: int | None) -> tuple[float, float, int]:
    """Track the zigzag once: the valid fraction over frames 1.. of the points whose block stays in
    the image, the largest per-frame RMS error over those points (px), and the points re-searched."""
    shape, block = (256, 256), 32
    fields = [synthetic.Translation(x, y) for x, y in ZIGZAG]
    frames = list(synthetic.sequence(shape, fields, noise=1.0, seed=4))
    t = optistrain.track(frames, block=block, step=16, progress=False, threads=threads, **options)
    truth = np.stack([synthetic.truth(f, t.points) for f in fields])
    half = (block - 1) / 2
    pos = t.points[None] + truth
    inside = np.all((pos >= half) & (pos <= np.array([shape[1], shape[0]]) - 1 - half), axis=(0, 2))
    err = [float(np.sqrt(np.mean(np.sum((t.u[k] - truth[k])[inside] ** 2, axis=1)))) for k in range(1, len(t))]
    return float(t.valid[1:, inside].mean()), max(err), int(t.timing["researched"])


def zigzag_rows(threads: int | None) -> list[str]:
    lines = []
    for name, options in ROWS:
        valid, worst, researched = zigzag_run(options, threads)
        lines.append(f"| {name} | {valid:.3f} | {worst:.4f} | {researched} |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--quick", action="store_true", help="one repeat, nothing written")
    args = parser.parse_args()
    if not FOLDER.is_dir():
        print(f"benchmark data {FOLDER} is absent (it sits beside the clone, ../shared/data)")
        return 1
    repeats = 1 if args.quick else args.repeats
    load0 = os.getloadavg()
    started = time.strftime("%Y-%m-%d %H:%M")
    runs = {name: [] for name, _ in ROWS}
    for _ in range(repeats):
        for name, options in ROWS:
            runs[name].append(one_run(options, args.threads))
            print(name, {k: v for k, v in runs[name][-1].items() if k not in ("cpu", "wall")}, flush=True)
    load1 = os.getloadavg()
    first = runs[ROWS[0][0]][0]
    lines = ["# Large motion: re-search of lost points (bench/large_motion.py)", "",
             f"Command: `python bench/large_motion.py --repeats {repeats}"
             + (f" --threads {args.threads}" if args.threads else "") + "`. "
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
             f"{platform.python_version()}, optistrain {optistrain.__version__}; {started}. Load average "
             f"(1/5/15 min) {load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f} at the start, "
             f"{load1[0]:.1f}/{load1[1]:.1f}/{load1[2]:.1f} at the end: the machine is shared, so CPU "
             "times are the figures to compare; wall times are upper bounds.", "",
             f"muDIC uniaxial tension, {first['frames']} frames of 871 x 2050 px, {first['points']} points "
             f"(block 32, step 16), {first['textured']} textured. Times per frame are medians over frames "
             f"1-{first['frames'] - 1} and {repeats} repeats; frame 1 is the first step (prediction zero).", "",
             "| run | valid, textured (last frame) | in view | points re-searched | p99 \\|exx\\| | p99 \\|eyy\\| | "
             "CPU s/frame | CPU s, frame 1 | wall s/frame | CPU vs search 4 |", "|---|---|---|---|---|---|---|---|---|---|"]
    base_cpu = np.median(np.concatenate([r["cpu"] for r in runs[ROWS[0][0]]]))
    for name, _ in ROWS:
        rs = runs[name]
        cpu = np.median(np.concatenate([r["cpu"] for r in rs]))
        wall = np.median(np.concatenate([r["wall"] for r in rs]))
        cpu1 = np.median([r["cpu"][0] for r in rs])
        r = rs[0]
        lines.append(f"| {name} | {r['valid']:.3f} | {r['in_view']:.3f} | {r['researched']} | {r['exx']:.3f} | {r['eyy']:.3f} | "
                     f"{cpu:.3f} | {cpu1:.3f} | {wall:.3f} | {cpu / base_cpu:.2f}x |")
    lines += ["", f"## Synthetic: 15 px per frame with turns, exact truth ({len(ZIGZAG)} frames, 256 x 256, "
              "block 32, step 16)", "",
              "| run | valid (points in view, frames 1-6) | max RMS over frames (px) | points re-searched |",
              "|---|---|---|---|"] + zigzag_rows(args.threads)
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.quick:
        Path(__file__).with_name("results").joinpath("large_motion.md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
