"""optistrain.match on real DIC Challenge 1.0 images: accuracy against ground truth and against DICe.

What it measures
----------------
1. **Samples 1, 2, 3** (rigid sub-pixel translations with known ground truth; see each folder's
   SOURCE.md). Samples 1-2: frame k vs frame 00, u = +0.05 k, v = -0.05 k px. Sample 3: separate
   reference image, u = X, v = Y from the file name. ``optistrain.match(ref, cur, block=32, step=16,
   search=8)`` with ``refine=None`` (CSM + Gaussian fit + image-shift refinement) and ``refine="icgn"``
   (IC-GN affine), each with

   * **raw**: ``outliers=None, smooth=0`` (pointwise values, no post-processing), and
   * **defaults**: ``outliers="rms", smooth=0.5``.

   Per image: bias (mean error of ux, uy) and scatter (standard deviation of ux, uy) over valid points.

2. **Sample 12** (real open-hole tension of a CFRP coupon; no ground truth). Frame 00 is matched
   against each frame kk = 01..11 and compared with the DICe "gold" regression results
   (``reference_results/dice_gold/DICe_solution_kk.txt``, frame kk vs 00). The DICe points are
   0-based integer pixel coordinates (header: "(0,0) as upper left corner"), on a regular grid
   x = 61 + 35 i, y = 61 + 35 j (minus the hole). We use odd blocks (centre = integer pixel) with
   step 35 and crop both images by the same offset so that ``optistrain.grid.block_grid`` of the
   crop puts its block centres exactly on the DICe points (no interpolation; the crop does not change
   the displacement, only shifts coordinates back by the crop offset). Blocks: 27 px (DICe's subset
   size) and 33 px (the odd size nearest to 32). Raw values (``outliers=None, smooth=0``), search 16.
   Reported: median and 95th percentile of |u - u_DICe| and |v - v_DICe| over points valid in both
   (DICe MATCH = 0 and our status ok).

Run from the repository root (about 1-2 minutes on 2 cores)::

    python bench/bench_real_data.py            # writes bench/results/real_data.md and prints it
    python bench/bench_real_data.py --quick    # a few images only (smoke run)
"""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import numpy as np
import tifffile

import optistrain
from optistrain.analysis.grid import crop_to_points, indices_of

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
OUT = Path(__file__).resolve().parent / "results" / "real_data.md"
METHODS = {"CSM": dict(refine=None), "IC-GN": dict(refine="icgn"),
           "IC-GN pf1": dict(refine="icgn", prefilter=1.0)}
RAW = dict(outliers=None, smooth=0.0)
DEFAULTS = dict(outliers="rms", smooth=0.5)


def load(path: Path) -> np.ndarray:
    """8-bit (palette) TIFF as float64 grey values (palette indices are grey values here)."""
    return tifffile.imread(path).astype(np.float64)


# ---------------------------------------------------------------- Samples 1-3: known translation

def series_s12(folder: str, prefix: str, quick: bool):
    """(name, ref path, cur path, u, v) for Samples 1-2: frame k vs 00, u = +0.05k, v = -0.05k."""
    d = DATA / folder
    ks = [1, 10, 20] if quick else range(1, 21)
    return [(f"{k:02d}", d / f"{prefix}_00.tif", d / f"{prefix}_{k:02d}.tif", 0.05 * k, -0.05 * k) for k in ks]


def series_s3(quick: bool):
    """(name, ref path, cur path, u, v) for Sample 3: u = X, v = Y from the file name."""
    d = DATA / "dicc1_sample03"
    files = sorted(d.glob("Sample3-*.tif"))
    if quick:
        files = files[::5]
    out = []
    for f in files:
        x, y = (float(s) for s in re.search(r"X([-\d.]+) Y([-\d.]+)", f.name).groups())
        out.append((f.name.split()[0], d / "Sample3 Reference.tif", f, x, y))
    return out


def failures(field) -> str:
    """Counts of the invalid statuses, e.g. "low_score 95, refine_failed 582" ("-" if none)."""
    bad = {name: n for name, n in field.counts().items() if n and name not in ("ok", "replaced")}
    return ", ".join(f"{name} {n}" for name, n in bad.items()) or "-"


def translation_stats(ref, cur, u_true, v_true, method, post):
    """(n valid, bias (ux, uy), std (ux, uy), failures) of one match against a uniform translation."""
    f = optistrain.match(ref, cur, block=32, step=16, search=8, **method, **post)
    err = f.u[f.valid] - np.array([u_true, v_true])
    return len(err), err.mean(axis=0), err.std(axis=0), failures(f)


def translation_table(title: str, series) -> list[str]:
    """Markdown table, one row per (image, method): raw and default statistics side by side."""
    lines = [f"### {title}", "",
             "| image | u, v true (px) | method | n raw | bias ux | bias uy | std ux | std uy "
             "| n def | bias ux | bias uy | std ux | std uy | invalid (raw) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    cache = {}
    for name, rp, cp, ut, vt in series:
        ref = cache.setdefault(rp, load(rp))
        cur = load(cp)
        for label, method in METHODS.items():
            cells = [name, f"{ut:+.2f}, {vt:+.2f}", label]
            for post in (RAW, DEFAULTS):
                n, b, s, bad = translation_stats(ref, cur, ut, vt, method, post)
                cells += [str(n), f"{b[0]:+.4f}", f"{b[1]:+.4f}", f"{s[0]:.4f}", f"{s[1]:.4f}"]
                bad_raw = bad if post is RAW else bad_raw
            cells.append(bad_raw)
            lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


# ---------------------------------------------------------------- Sample 12 vs DICe gold

S12 = DATA / "dicc1_sample12_oht_cfrp"


def read_gold(k: int) -> np.ndarray:
    """DICe gold of frame k vs 00: columns x, y, u, v, exx, eyy, gamma, match (0-based pixels)."""
    return np.genfromtxt(S12 / "reference_results" / "dice_gold" / f"DICe_solution_{k:02d}.txt",
                         delimiter=",", skip_header=21)


def peer_comparison(ref, cur, points, uv, good, block, step, method) -> tuple[int, np.ndarray, np.ndarray]:
    """(n, median |du|,|dv|, p95 |du|,|dv|) of optistrain against another code's displacements `uv`
    at its own `points` (full-image px), over the points it marks `good` and we mark ok. Both images are
    cropped so that our block grid passes exactly through the points (no interpolation)."""
    rows, cols = crop_to_points(ref.shape, points, block, step)
    f = optistrain.match(ref[rows, cols], cur[rows, cols], block=block, step=step, search=16, **method, **RAW)
    at = indices_of(f.points + [cols.start, rows.start], points)
    ok = good & (f.status[at] == int(optistrain.Status.ok))
    diff = np.abs(f.u[at][ok] - uv[ok])
    return int(ok.sum()), np.median(diff, axis=0), np.percentile(diff, 95, axis=0)


def gold_comparison(ref, cur, gold, block, step, method) -> tuple[int, np.ndarray, np.ndarray]:
    """optistrain vs DICe at the DICe points (MATCH = 0 = converged there)."""
    return peer_comparison(ref, cur, gold[:, :2], gold[:, 2:4], gold[:, 7] == 0, block, step, method)


def opencorr_table(step=10) -> list[str]:
    """Frame 04 vs OpenCorr's FFT-CC + IC-GN (first order, 33 x 33 px subsets) on every 5th of its
    2 px grid points (our step 10), ZNCC > 0.9 on its side; OpenCorr coordinates + (49, 69) = full image."""
    d = np.genfromtxt(S12 / "reference_results" / "opencorr" / "oht_cfrp_4_fftcc_icgn1_r16.csv", delimiter=",",
                      skip_header=1)
    full = d[:, :2] + (49, 69)
    sel = ((full[:, 0] - full[:, 0].min()) % step == 0) & ((full[:, 1] - full[:, 1].min()) % step == 0)
    ref, cur = load(S12 / "images" / "oht_cfrp_00.tiff"), load(S12 / "images" / "oht_cfrp_04.tiff")
    lines = [r"| method | n (of OpenCorr's) | median \|du\| | median \|dv\| | p95 \|du\| | p95 \|dv\| |",
             "|---|---|---|---|---|---|"]
    for label, method in METHODS.items():
        n, med, p95 = peer_comparison(ref, cur, full[sel], d[sel, 2:4], d[sel, 6] > 0.9, 33, step, method)
        lines.append(f"| {label} | {n} ({int(sel.sum())}) | {med[0]:.4f} | {med[1]:.4f} | {p95[0]:.4f} | {p95[1]:.4f} |")
    return lines + [""]


def gold_table(frames, blocks=(27, 33), step=35) -> list[str]:
    lines = [r"| frame | max \|v\| DICe (px) | block | method | n (of DICe) | median \|du\| | median \|dv\| "
             r"| p95 \|du\| | p95 \|dv\| |",
             "|---|---|---|---|---|---|---|---|---|"]
    ref = load(S12 / "images" / "oht_cfrp_00.tiff")
    for k in frames:
        gold = read_gold(k)
        cur = load(S12 / "images" / f"oht_cfrp_{k:02d}.tiff")
        for block in blocks:
            for label, method in METHODS.items():
                n, med, p95 = gold_comparison(ref, cur, gold, block, step, method)
                lines.append(f"| {k:02d} | {np.abs(gold[:, 3]).max():.2f} | {block} | {label} | {n} ({len(gold)}) "
                             f"| {med[0]:.4f} | {med[1]:.4f} | {p95[0]:.4f} | {p95[1]:.4f} |")
    return lines + [""]


# ---------------------------------------------------------------- report

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few images only (smoke run)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    t0 = time.perf_counter()
    lines = ["# optistrain.match on real DIC Challenge 1.0 data", "",
             f"`python bench/bench_real_data.py{' --quick' if args.quick else ''}`, "
             f"{time.strftime('%Y-%m-%d')}. Data: `../shared/data` (see each folder's SOURCE.md).", "",
             "## Samples 1-3: known rigid translation", "",
             "`optistrain.match(ref, cur, block=32, step=16, search=8, refine=...)`. CSM = `refine=None` "
             "(CSM + Gaussian fit + 2 image-shift iterations, the default); IC-GN = `refine=\"icgn\"` (affine); "
             "IC-GN pf1 = the same on both images blurred first (`prefilter=1.0`, Gaussian sigma 1 px). "
             "**raw** = `outliers=None, smooth=0` (pointwise values); **def** = defaults "
             "(`outliers=\"rms\", smooth=0.5`). Error = measured - true, px, over valid points "
             "(n of the grid's 900 points). bias = mean, std = standard deviation. \"invalid (raw)\" counts the "
             "statuses of the raw run's invalid points (`refine_failed`: IC-GN did not converge within "
             "50 iterations / tolerance 1e-3, or ended with ZNCC < 0.5; the CSM estimate is kept but not valid).", ""]
    lines += translation_table("Sample 1 (frame k vs 00, u = +0.05k, v = -0.05k)",
                               series_s12("dicc1_sample01", "trxy_s2", args.quick))
    lines += translation_table("Sample 2 (dark / low contrast; same truth as Sample 1)",
                               series_s12("dicc1_sample02", "trs2_b8", args.quick))
    lines += translation_table("Sample 3 (separate reference, noise; u = X, v = Y)", series_s3(args.quick))
    frames = [4, 11] if args.quick else range(1, 12)
    lines += ["## Sample 12 (real open-hole tension, CFRP) vs DICe gold", "",
              "Frame 00 vs frame kk, compared with `dice_gold/DICe_solution_kk.txt` (DICe: subset 27, ZNSSD, "
              "translation + normal-strain shape functions; not ground truth). DICe points are 0-based "
              "pixel coordinates on the regular grid x = 61 + 35i, y = 61 + 35j (hole excluded, 230 points). "
              "Our blocks are odd (integer centres), step 35, and both images are cropped by the same "
              "offset so that our grid points coincide exactly with the DICe points (no interpolation). "
              "Raw values (`outliers=None, smooth=0`), search 16. n = points with DICe MATCH = 0 and our "
              "status ok. |du|, |dv| in px.", ""]
    lines += gold_table(frames)
    lines += ["## Sample 12 frame 04 vs OpenCorr (IC-GN, subset 33)", "",
              "OpenCorr's example result (`reference_results/opencorr`, FFT-CC + first-order IC-GN, 33 x 33 px "
              "subsets, 2 px grid of POIs on a crop; + (49, 69) gives full-image pixels). Every 5th POI in x and y "
              "(our step 10, block 33, grid passing exactly through them), points with OpenCorr ZNCC > 0.9 and our "
              "status ok, raw values. |du|, |dv| in px (v is -2.2 ... -4.1 px here).", ""]
    lines += opencorr_table()
    lines.append(f"Total run time {time.perf_counter() - t0:.0f} s.")
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
