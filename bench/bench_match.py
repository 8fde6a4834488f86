#!/usr/bin/env python3
"""Speed and accuracy of optistrain.match against OpenCV and OpenPIV, side by side.

Every method runs in this one process on the same synthetic 8-bit speckle pair (noise sigma 1 GL)
with an exactly known displacement field, and is scored against ``synthetic.truth`` at the points
it reports:

* optistrain.match(block=32, step=16, search=16), strategy "full" and "propagate", with the
  default image-shift refinement and with ``shift_iterations=0`` (the paper's method);
* the same CSM written the straightforward way with cv2.matchTemplate, one block at a time;
* OpenCV DIS optical flow (presets MEDIUM and ULTRAFAST) and Farneback flow, sampled at the
  optistrain block centres;
* OpenPIV's extended_search_area_piv (if installed) on its own grid.

Times are medians over ``--repeats`` runs (wall clock, and process CPU time over all threads),
the runs interleaved: every method once per round.
Accuracy: RMS of the error vector's length over the points the method reports valid, the same
RMS without the gross failures, and the number of gross failures (|error| > 0.5 px).

Run ``python bench/bench_match.py --help``; see bench/README.md.
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import optistrain
from optistrain import synthetic
from optistrain.analysis.grid import block_grid

BLOCK, STEP, SEARCH = 32, 16, 16  # pixels: the common matching setting of every block method
K = 0.2                           # CSM weight of the NMSE term (optistrain's default)
MIN_SCORE = 0.5                   # peaks below this CSM are not valid (optistrain's default)
GROSS = 0.5                       # an error vector longer than this (px) is a gross failure
SHIFT = (5.3, -2.7)               # px: the translation case, with a sub-pixel part
STRAIN = 0.01                     # the uniaxial case: 1 % along x, Poisson 0.3, about the centre
PIV_WINDOW, PIV_OVERLAP, PIV_SEARCH = 32, 16, 64  # OpenPIV: overlap is of the 64-px search areas
QUICK_SIZE = 384


@dataclass
class Estimate:
    """What a method reports: points (x, y) px, displacements (ux, uy) px, validity mask."""

    points: np.ndarray
    u: np.ndarray
    valid: np.ndarray


# --------------------------------------------------------------------------
# The methods: each is run(ref, cur, threads) -> Estimate
# --------------------------------------------------------------------------


def optistrain_method(**options):
    options.setdefault("refine", None)  # the CSM search and its fits (IC-GN, match()'s default since issue 15: bench_refine.py)

    def run(ref, cur, threads):
        f = optistrain.match(ref, cur, block=BLOCK, step=STEP, search=SEARCH, threads=threads, **options)
        return Estimate(f.points, f.u, f.valid)

    return run


def _gaussian_3point(minus: float, centre: float, plus: float) -> float:
    """Offset of the peak of the Gaussian through three positive samples (NaN if none)."""
    if min(minus, centre, plus) <= 0.0:
        return np.nan
    lm, lc, lp = np.log(minus), np.log(centre), np.log(plus)
    curvature = lm - 2.0 * lc + lp
    return 0.5 * (lm - lp) / curvature if curvature < 0.0 else np.nan


def _block_csm(ref, cur, x0, y0):
    """CSM of the block at (x0, y0) over its search window (clipped to `cur`), window origin."""
    dx0, dy0 = max(-SEARCH, -x0), max(-SEARCH, -y0)
    dx1 = min(SEARCH, cur.shape[1] - BLOCK - x0)
    dy1 = min(SEARCH, cur.shape[0] - BLOCK - y0)
    tmpl = ref[y0:y0 + BLOCK, x0:x0 + BLOCK]
    area = cur[y0 + dy0:y0 + dy1 + BLOCK, x0 + dx0:x0 + dx1 + BLOCK]
    r = cv2.matchTemplate(area, tmpl, cv2.TM_CCOEFF_NORMED)
    sqdiff = cv2.matchTemplate(area, tmpl, cv2.TM_SQDIFF)
    s_tt = float(np.square(tmpl - tmpl.mean()).sum())
    return r / (1.0 + K * sqdiff / s_tt), dx0, dy0


def _block_peak(csm):
    """Sub-pixel peak (column, row) of a CSM surface, NaN if not valid."""
    iy, ix = np.unravel_index(np.argmax(csm), csm.shape)
    rows, cols = csm.shape
    if not (0 < ix < cols - 1 and 0 < iy < rows - 1) or csm[iy, ix] < MIN_SCORE:
        return np.nan, np.nan
    ox = _gaussian_3point(csm[iy, ix - 1], csm[iy, ix], csm[iy, ix + 1])
    oy = _gaussian_3point(csm[iy - 1, ix], csm[iy, ix], csm[iy + 1, ix])
    return ix + ox, iy + oy


def csm_matchtemplate(ref, cur, threads):
    """The CSM, block by block with cv2.matchTemplate: integer peak + 3-point Gaussian."""
    ref, cur = ref.astype(np.float32), cur.astype(np.float32)
    points, _ = block_grid(ref.shape, BLOCK, STEP)
    u = np.empty_like(points)
    for i, (x, y) in enumerate(points):
        x0, y0 = round(x - (BLOCK - 1) / 2), round(y - (BLOCK - 1) / 2)
        csm, dx0, dy0 = _block_csm(ref, cur, x0, y0)
        px, py = _block_peak(csm)
        u[i] = dx0 + px, dy0 + py
    valid = np.isfinite(u).all(axis=1)
    return Estimate(points, u, valid)


def sample_bilinear(flow, points):
    """Bilinear interpolation of a dense (H, W, 2) flow at points (x, y); for even blocks the
    centres are at half-integers, so this is the mean of the four central pixels' flow."""
    x, y = points[:, 0], points[:, 1]
    x0 = np.clip(np.floor(x).astype(int), 0, flow.shape[1] - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, flow.shape[0] - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    # Only the four neighbours of each point are read (and widened to float64): converting the whole
    # dense flow first cost 25 ms at 2048^2, more than half of DIS ultrafast's own time.
    at = lambda dy, dx: flow[y0 + dy, x0 + dx].astype(np.float64)  # noqa: E731
    top = at(0, 0) * (1 - fx) + at(0, 1) * fx
    bottom = at(1, 0) * (1 - fx) + at(1, 1) * fx
    return top * (1 - fy) + bottom * fy


def _flow_estimate(ref, flow):
    """Dense flow (ref -> cur, at ref pixels) sampled at the block centres; every point valid."""
    points, _ = block_grid(ref.shape, BLOCK, STEP)
    u = sample_bilinear(flow, points)
    return Estimate(points, u, np.ones(len(points), dtype=bool))


def dis_method(preset):
    def run(ref, cur, threads):
        dis = cv2.DISOpticalFlow_create(preset)
        return _flow_estimate(ref, dis.calc(ref, cur, None))

    return run


def farneback(ref, cur, threads):
    flow = cv2.calcOpticalFlowFarneback(ref, cur, None, pyr_scale=0.5, levels=4, winsize=21,
                                        iterations=3, poly_n=7, poly_sigma=1.5, flags=0)
    return _flow_estimate(ref, flow)


def openpiv_method(pyprocess):
    def run(ref, cur, threads):
        u, v, _ = pyprocess.extended_search_area_piv(
            ref.astype(np.float32), cur.astype(np.float32), window_size=PIV_WINDOW,
            overlap=PIV_OVERLAP, search_area_size=PIV_SEARCH, sig2noise_method=None)
        # Search area k spans pixels k*step .. k*step + PIV_SEARCH - 1 (not centred on the
        # image); the interrogation window sits in its middle.
        step = PIV_SEARCH - PIV_OVERLAP
        xs = step * np.arange(u.shape[1]) + (PIV_SEARCH - 1) / 2
        ys = step * np.arange(u.shape[0]) + (PIV_SEARCH - 1) / 2
        gx, gy = np.meshgrid(xs, ys)
        points = np.column_stack([gx.ravel(), gy.ravel()])
        disp = np.column_stack([u.ravel(), v.ravel()])  # v: along +y (rows, downwards)
        return Estimate(points, disp, np.isfinite(disp).all(axis=1))

    return run


def methods():
    """(name, run) pairs, in table order. The first two are the ratio references."""
    table = [
        ("optistrain propagate", optistrain_method(strategy="propagate")),
        ("optistrain full", optistrain_method(strategy="full")),
        ("optistrain propagate, paper", optistrain_method(strategy="propagate", shift_iterations=0)),
        ("optistrain full, paper", optistrain_method(strategy="full", shift_iterations=0)),
        ("CSM cv2.matchTemplate", csm_matchtemplate),
        ("DIS MEDIUM", dis_method(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)),
        ("DIS ULTRAFAST", dis_method(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)),
        ("Farneback", farneback),
    ]
    try:
        from openpiv import pyprocess
    except ImportError:
        print("note: openpiv is not installed (pip install openpiv): OpenPIV row skipped")
    else:
        table.append(("OpenPIV ext. search", openpiv_method(pyprocess)))
    return table


# --------------------------------------------------------------------------
# Cases, timing, scoring
# --------------------------------------------------------------------------


def cases(size, names):
    centre = ((size - 1) / 2.0, (size - 1) / 2.0)
    fields = {"translation": synthetic.Translation(*SHIFT),
              "strain": synthetic.uniaxial(STRAIN, center=centre)}
    return {name: fields[name] for name in names}


def timed(run, ref, cur, threads):
    """Wall and CPU seconds of one run, and its estimate."""
    gc.collect()
    w0, c0 = time.perf_counter(), time.process_time()
    estimate = run(ref, cur, threads)
    return time.perf_counter() - w0, time.process_time() - c0, estimate


def rms(x):
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def score(estimate, field):
    """Accuracy of an estimate against the exact field at its own points."""
    error = np.linalg.norm(estimate.u - synthetic.truth(field, estimate.points), axis=1)
    e = error[estimate.valid]
    gross = e > GROSS
    return dict(points=int(len(error)), valid=int(e.size), rms_px=rms(e), rms_no_gross_px=rms(e[~gross]),
                gross=int(gross.sum()))


def run_case(field, size, repeats, threads, table):
    """Rows of results; the repeats are interleaved (every method once per round) so that load
    changes on a shared machine spread over all methods alike."""
    ref, cur = synthetic.pair((size, size), field=field, noise=1.0, seed=1)
    walls = {name: [] for name, _ in table}
    cpus = {name: [] for name, _ in table}
    estimates = {}
    for round_ in range(repeats):
        for name, run in table:
            wall, cpu, estimates[name] = timed(run, ref, cur, threads)
            walls[name].append(wall)
            cpus[name].append(cpu)
        print(f"  round {round_ + 1}/{repeats} done", flush=True)
    rows = []
    for name, _ in table:
        row = dict(method=name, time_s=statistics.median(walls[name]), cpu_s=statistics.median(cpus[name]),
                   times_s=walls[name], cpu_times_s=cpus[name], **score(estimates[name], field))
        row["points_per_s"] = row["points"] / row["time_s"]
        rows.append(row)
    reference = {r["method"]: r["time_s"] for r in rows[:2]}
    for row in rows:
        row["vs_propagate"] = row["time_s"] / reference["optistrain propagate"]
        row["vs_full"] = row["time_s"] / reference["optistrain full"]
    return rows


def warm_up(table, threads):
    """One untimed run of every method on a small pair (imports, lazy initialisation)."""
    ref, cur = synthetic.pair((256, 256), field=synthetic.Translation(*SHIFT), seed=2)
    for _, run in table:
        run(ref, cur, threads)


# --------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------

HEADER = (f"{'method':<28s} {'time s':>8s} {'cpu s':>7s} {'points/s':>9s} {'valid':>11s} "
          f"{'RMS px':>8s} {'RMS-gross':>9s} {'gross':>6s} {'/prop':>6s} {'/full':>6s}")


def format_row(r):
    return (f"{r['method']:<28s} {r['time_s']:8.3f} {r['cpu_s']:7.2f} {r['points_per_s']:9.0f} "
            f"{r['valid']:>5d}/{r['points']:<5d} {r['rms_px']:8.4f} {r['rms_no_gross_px']:9.4f} "
            f"{r['gross']:6d} {r['vs_propagate']:6.2f} {r['vs_full']:6.2f}")


def print_table(case, field, rows):
    print(f"\ncase {case}: {field!r}")
    print(HEADER)
    print("-" * len(HEADER))
    for r in rows:
        print(format_row(r))


def environment(args):
    def git_head():
        try:
            return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                  cwd=Path(__file__).parent, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    try:
        import openpiv
        openpiv_version = openpiv.__version__
    except ImportError:
        openpiv_version = None
    return dict(date=datetime.datetime.now().isoformat(timespec="seconds"), cpu=_cpu_model(),
                logical_cpus=os.cpu_count(), python=platform.python_version(), numpy=np.__version__,
                opencv=cv2.__version__, openpiv=openpiv_version, optistrain=optistrain.__version__,
                git_head=git_head(), load_average=list(os.getloadavg()), size=args.size, repeats=args.repeats, threads=args.threads,
                block=BLOCK, step=STEP, search=SEARCH)


def _cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# --------------------------------------------------------------------------


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=2048, help="image side, px (default 2048)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per method (default 3)")
    p.add_argument("--threads", type=int, default=os.cpu_count(),
                   help="threads for optistrain and OpenCV (default: all logical CPUs)")
    p.add_argument("--cases", default="translation,strain",
                   help="comma-separated subset of translation,strain (default both)")
    p.add_argument("--quick", action="store_true",
                   help=f"CI smoke run: {QUICK_SIZE} px images, 1 repeat")
    p.add_argument("--json", type=Path, help="write the results to this JSON file")
    p.add_argument("--methods", default=None,
                   help="comma-separated name prefixes of the rows to run, e.g. 'optistrain,DIS ULTRAFAST' for "
                        "before/after runs alternated with bench/with_package.py (default: all; optistrain's "
                        "propagate and full rows are always kept, the /prop and /full columns need them)")
    args = p.parse_args(argv)
    if args.quick:
        args.size, args.repeats = QUICK_SIZE, 1
    args.cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = set(args.cases) - {"translation", "strain"}
    if unknown:
        p.error(f"unknown case(s): {sorted(unknown)}")
    return args


def main(argv=None):
    args = parse_args(argv)
    cv2.setNumThreads(args.threads)
    table = methods()
    if args.methods:
        keep = ["optistrain propagate", "optistrain full"] + [m.strip() for m in args.methods.split(",") if m.strip()]
        table = [(name, run) for name, run in table if name in keep[:2] or any(name.startswith(k) for k in keep[2:])]
    env = environment(args)
    print(f"{args.size}x{args.size} px, 8-bit, noise 1 GL; block {BLOCK}, step {STEP}, search ±{SEARCH}; "
          f"{args.repeats} repeats (medians), {args.threads} threads; {env['cpu']}, {env['logical_cpus']} CPUs; "
          f"load average {' '.join(f'{x:.2f}' for x in env['load_average'])}")
    warm_up(table, args.threads)
    results = {}
    for case, field in cases(args.size, args.cases).items():
        print(f"running case {case} ...", flush=True)
        results[case] = dict(field=repr(field), rows=run_case(field, args.size, args.repeats, args.threads, table))
    for case, r in results.items():
        print_table(case, r["field"], r["rows"])
    print(f"\nRMS: error vector length over valid points; RMS-gross: without gross failures (|err| > {GROSS} px);"
          "\n/prop, /full: time relative to optistrain propagate / full (defaults).")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(dict(environment=env, cases=results), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
