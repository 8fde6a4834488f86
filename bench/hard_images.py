#!/usr/bin/env python3
"""Hard images and fine detail (issue 15): optistrain's settings next to OpenCV Farneback and DIS
medium, run in the same script on the same points.

Rows (protocol per row; every optistrain configuration gets the same block / step / search, so the
rows compare the *other* settings; peers' dense flows are sampled bilinearly at our points):

=====================  ==========================================================================
row                    protocol and metric
=====================  ==========================================================================
sin60, sin120          synthetic 512 x 512 speckle pair (``optistrain.synthetic.pair``, noise 1 GL,
                       8-bit), sinusoidal shear u = 0.5 sin(2 pi y / p) px; block 32, step 16,
                       search 8; RMS of the error vector over the valid points (% valid)
shift sweep            synthetic, rigid (s, s) shifts s = 0.05 ... 0.95 px, block 32; RMS error
                       vector (a clean-image row: the issue's "<= 0.0035 px" target)
lighting, strain 1 %,  bench/results/pyvale.md's other clean cases, same images (noise 1 GL, seeds as
rotation 2 deg         there): gain 0.7 / offset 25 with shift (0.4, 0.12) (320^2, seeds 1, 2, search 4);
                       1 % uniaxial strain, nu 0.3, and 2 deg rotation about (255.5, 255.5) (512^2,
                       seed 5, search 8); block 32, step 16; RMS error vector (% valid)
Sample 1..5            DIC Challenge 1.0 (``../shared/data``): S1, S2 frame k vs 00 (u = +0.05 k,
                       v = -0.05 k, k = 1..20); S3, S4, S5 each file vs the reference (u = X,
                       v = Y from the name); block 32, step 16, search 8; RMS error vector, % valid
S3 slope               Sample 3's 0.1 px steps (the issue's "Sample 16" is not in ../shared/data):
                       least-squares slope of the mean measured vs the commanded (X, Y), and the
                       largest |mean error| (peak-locking bias)
S12 vs DICe            Sample 12 (real open-hole tension), frames 01..11 vs 00 against DICe's gold
                       (``bench_real_data.gold_comparison``: block 33, step 35, grid through the DICe
                       points); median |du|, |dv| pooled over the frames
Star 2                 DIC Challenge 2.0 Star 2 (2000 x 501, v = 0.5 cos(2 pi (y - 250) / p(x)),
                       p = 10 + 0.07 x1), block 16 (odd 17 for an integer centre), points every
                       5 px on the centre row: spatial resolution = the smallest period above
                       which the 9-point mean amplitude response stays >= 0.9; noise = std of
                       v - 0.5 where p > 120 px; MEI = noise x resolution (px^2, lower is better)
Yosemite               frames 9 -> 10, sky masked, the paper's Table 1 block 15, step 4, search 8:
                       mean endpoint error over valid points (% valid)
Sintel alley_1         clean pass, frame 2 -> 3 (grey), occluded / invalid pixels masked, block 32,
                       step 16, search 16: mean endpoint error (% valid)
=====================  ==========================================================================

Run from the repository root::

    python bench/hard_images.py                 # all rows, the default configurations (2-4 min)
    python bench/hard_images.py --quick         # fewer frames (smoke run)
    python bench/hard_images.py --configs default "icgn affine" --rows sin Sample
    python bench/hard_images.py > bench/results/hard_images.md
    python bench/hard_images.py --timing        # the defaults' cost on a 1024 x 1024 pair
    python bench/hard_images.py --capture       # per row: what decided the default's prefilter

The table is printed (markdown); ``bench/results/hard_images.md`` keeps a run.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import scipy.io
import tifffile
from PIL import Image
from scipy.ndimage import map_coordinates

import optistrain
from optistrain import synthetic
from optistrain.analysis.grid import crop_to_points, indices_of

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_real_data import gold_comparison, read_gold  # noqa: E402  (the Sample 12 protocol, shared)

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# optistrain configurations: label -> keyword overrides of Settings.default().
CONFIGS = {
    "default": {},
    # The defaults before issue 15 (CSM mode) and the IC-GN variants the issue measured.
    "csm (old default)": dict(refine=None, prefilter=0.0, smooth=0.5),
    "icgn affine": dict(refine="icgn", shape="affine", refine_retry=False, prefilter=0.0, smooth=0.5),
    "icgn affine smooth0": dict(refine="icgn", shape="affine", refine_retry=False, prefilter=0.0, smooth=0.0),
    "icgn affine pf1": dict(refine="icgn", shape="affine", refine_retry=False, prefilter=1.0, smooth=0.5),
    "icgn quadratic smooth0": dict(refine="icgn", shape="quadratic", refine_retry=False, prefilter=0.0, smooth=0.0),
}
PEERS = ("Farneback", "DIS medium")


# ---------------------------------------------------------------- the peers

def _u8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def peer_flow(name: str, ref: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """Dense flow (H, W, 2) from ref to cur, px (bench/README.md's parameters)."""
    a, b = _u8(ref), _u8(cur)
    if name == "Farneback":
        return cv2.calcOpticalFlowFarneback(a, b, None, pyr_scale=0.5, levels=4, winsize=21, iterations=3,
                                            poly_n=7, poly_sigma=1.5, flags=0)
    return cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM).calc(a, b, None)


def sample(flow: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Bilinear samples (n, 2) of a dense flow at points (x, y)."""
    at = [points[:, 1], points[:, 0]]
    return np.stack([map_coordinates(flow[..., c], at, order=1, mode="nearest") for c in (0, 1)], axis=1)


# ---------------------------------------------------------------- one estimate of any method

def estimate(method: str, ref, cur, *, block, step, search, points=None, mask=None):
    """(points (n, 2), u (n, 2), valid (n,)) of a method: an optistrain configuration or a peer.
    `points` given: optistrain's grid is the crop's grid through them (odd block)."""
    if method in PEERS:
        if points is None:
            f = optistrain.match(ref, cur, block=block, step=step, search=search, refine=None)  # the grid only
            points = f.points
        return points, sample(peer_flow(method, ref, cur), points), np.ones(len(points), bool)
    kw = dict(block=block, step=step, search=search, **CONFIGS[method])
    if points is None:
        f = optistrain.match(ref, cur, **kw)
        return f.points, f.u, f.valid
    rows, cols = crop_to_points(ref.shape, points, block, step)
    f = optistrain.match(ref[rows, cols], cur[rows, cols], **kw)
    at = indices_of(f.points + [cols.start, rows.start], points)
    return points, f.u[at], f.valid[at]


def rms(err: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))) if len(err) else float("nan")


def pooled(method, pairs, **geometry) -> str:
    """'RMS (valid %)' of the error vector over a list of (ref, cur, truth function) pairs."""
    errors, n, n_valid = [], 0, 0
    for ref, cur, truth in pairs:
        pts, u, ok = estimate(method, ref, cur, **geometry)
        errors.append(u[ok] - truth(pts[ok]))
        n, n_valid = n + len(ok), n_valid + int(ok.sum())
    return f"{rms(np.concatenate(errors)):.4f} ({100 * n_valid / n:.0f} %)"


# ---------------------------------------------------------------- rows

def load(path: Path) -> np.ndarray:
    if path.suffix.lower() in (".tif", ".tiff"):
        return tifffile.imread(path).astype(np.float64)
    return np.asarray(Image.open(path).convert("L"), dtype=np.float64)


def uniform(u, v):
    return lambda pts: np.tile([u, v], (len(pts), 1))


def sinusoid_pairs(period):
    field = synthetic.Sinusoid(0.5, period, axis="y", component="x")
    ref, cur = synthetic.pair((512, 512), field, noise=1.0, seed=15)
    return [(ref, cur, field)]


def sweep_pairs(quick):
    shifts = (0.25, 0.5, 0.75) if quick else np.round(np.arange(0.05, 1.0, 0.1), 2)
    out = []
    for i, s in enumerate(shifts):
        field = synthetic.Translation(s, s)
        ref, cur = synthetic.pair((512, 512), field, noise=1.0, seed=100 + i)
        out.append((ref, cur, field))
    return out


def clean_pairs(case: str):
    """bench/results/pyvale.md's lighting, strain and rotation pairs (bench/compare_pyvale.py)."""
    if case == "lighting":
        field = synthetic.Translation(0.4, 0.12)
        return [(*synthetic.pair((320, 320), field, noise=1.0, seed=s, gain=0.7, offset=25.0), field) for s in (1, 2)]
    field = (synthetic.uniaxial(0.01, 0.3, center=(255.5, 255.5)) if case == "strain"
             else synthetic.rotation(2.0, center=(255.5, 255.5)))
    return [(*synthetic.pair((512, 512), field, noise=1.0, seed=5), field)]


def challenge_pairs(n: int, quick: bool):
    """(ref, cur, truth) of DIC Challenge 1.0 Sample n."""
    if n in (1, 2):
        folder, prefix = {1: ("dicc1_sample01", "trxy_s2"), 2: ("dicc1_sample02", "trs2_b8")}[n]
        d = DATA / folder
        ref = load(d / f"{prefix}_00.tif")
        ks = (1, 10, 20) if quick else range(1, 21)
        return [(ref, load(d / f"{prefix}_{k:02d}.tif"), uniform(0.05 * k, -0.05 * k)) for k in ks]
    d = DATA / f"dicc1_sample{n:02d}"
    ref = load(next(d.glob("*Reference.tif")))
    files = sorted(p for p in d.glob(f"Sample{n}-*.tif"))
    if quick:
        files = files[::4]
    out = []
    for f in files:
        x, y = (float(s) for s in re.search(r"X([-\d.]+) Y([-\d.]+)", f.name).groups())
        out.append((ref, load(f), uniform(x, y)))
    return out


def slope_row(method, quick) -> str:
    """Slope of the mean measured vs commanded shift (Sample 3) and the largest |mean error|."""
    true, mean = [], []
    for ref, cur, truth in challenge_pairs(3, quick):
        pts, u, ok = estimate(method, ref, cur, block=32, step=16, search=8)
        true.append(truth(pts[:1])[0])
        mean.append(u[ok].mean(axis=0))
    true, mean = np.array(true).ravel(), np.array(mean).ravel()
    slope = float(true @ mean / (true @ true))
    return f"{slope:.4f}, {np.abs(mean - true).max():.4f}"


def dice_row(method, quick) -> str:
    ref = load(DATA / "dicc1_sample12_oht_cfrp" / "images" / "oht_cfrp_00.tiff")
    diffs = []
    for k in ((4, 11) if quick else range(1, 12)):
        gold = read_gold(k)
        cur = load(DATA / "dicc1_sample12_oht_cfrp" / "images" / f"oht_cfrp_{k:02d}.tiff")
        good = gold[:, 7] == 0
        if method in PEERS:
            diffs.append(np.abs(sample(peer_flow(method, ref, cur), gold[good, :2]) - gold[good, 2:4]))
            continue
        pts, u, ok = estimate(method, ref, cur, block=33, step=35, search=16, points=gold[:, :2])
        keep = good & ok
        diffs.append(np.abs(u[keep] - gold[keep, 2:4]))
    med = np.median(np.concatenate(diffs), axis=0)
    return f"{med[0]:.4f} / {med[1]:.4f}"


def star_period(x):
    return 10.0 + (150.0 - 10.0) / 2000.0 * (x + 1.0)


def star_row(method, quick) -> str:
    d = DATA / "dicc2_star2_dice"
    ref, cur = load(d / "DIC_Challenge_Wave_Reference_Noisy.bmp"), load(d / "DIC_Challenge_Wave_Deformed_Noisy.bmp")
    targets = np.array([[x, 250.0] for x in range(40, 1960, 5)])
    _, u, ok = estimate(method, ref, cur, block=17, step=5, search=3, points=targets)
    x, v = targets[ok, 0], u[ok, 1]
    response = np.convolve(v / 0.5, np.ones(9) / 9, mode="same")
    bad = np.flatnonzero(response[4:-4] < 0.9) + 4
    res = float(star_period(x[bad.max() + 1])) if bad.size and bad.max() + 1 < len(x) else float("nan")
    noise = float(np.std(v[star_period(x) > 120] - 0.5))
    return f"{res:.0f} px, {noise:.4f}, {res * noise:.2f} ({100 * ok.mean():.0f} %)"


def yosemite_row(method, quick) -> str:
    d = DATA / "yosemite_barron"
    ref, cur = load(d / "yos9.tif"), load(d / "yos10.tif")
    cf = scipy.io.loadmat(d / "correct_flow.mat")["correct_flow"].astype(float)
    gt = np.stack([cf[..., 0], -cf[..., 1]], axis=-1)   # SOURCE.md: the file's v is positive up
    pts, u, ok = estimate(method, ref, cur, block=15, step=4, search=8)
    ij = np.rint(pts).astype(int)
    land = cf[ij[:, 1], ij[:, 0], 0] != 2.0
    truth = sample(gt, pts)
    keep = ok & land
    epe = np.linalg.norm(u[keep] - truth[keep], axis=1)
    return f"{epe.mean():.4f} ({100 * keep.sum() / land.sum():.0f} %)"


def read_flo(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        assert np.fromfile(f, "<f4", 1)[0] == 202021.25
        w, h = (int(x) for x in np.fromfile(f, "<i4", 2))
        return np.fromfile(f, "<f4", 2 * w * h).reshape(h, w, 2).astype(np.float64)


def sintel_row(method, quick) -> str:
    d = DATA / "mpi_sintel_alley1" / "clean"
    ref, cur = load(d / "frame_0002.png"), load(d / "frame_0003.png")
    gt = read_flo(d / "gt" / "frame_0002.flo")
    bad = (np.asarray(Image.open(d / "gt" / "occlusions" / "frame_0002.png")) > 0) | \
          (np.asarray(Image.open(d / "gt" / "invalid" / "frame_0002.png")) > 0)
    pts, u, ok = estimate(method, ref, cur, block=32, step=16, search=16)
    ij = np.rint(pts).astype(int)
    seen = ~bad[ij[:, 1], ij[:, 0]]
    keep = ok & seen
    epe = np.linalg.norm(u[keep] - sample(gt, pts)[keep], axis=1)
    return f"{epe.mean():.4f} ({100 * keep.sum() / seen.sum():.0f} %)"


def rows(quick: bool):
    """(row label, metric name, function(method) -> cell)."""
    g32 = dict(block=32, step=16, search=8)
    cache = {}

    def pairs(key, make):
        if key not in cache:
            cache[key] = make()
        return cache[key]

    out = [
        ("sin60", "RMS (valid)", lambda m: pooled(m, pairs("sin60", lambda: sinusoid_pairs(60)), **g32)),
        ("sin120", "RMS (valid)", lambda m: pooled(m, pairs("sin120", lambda: sinusoid_pairs(120)), **g32)),
        ("shift sweep", "RMS (valid)", lambda m: pooled(m, pairs("sweep", lambda: sweep_pairs(quick)), **g32)),
        ("lighting", "RMS (valid)", lambda m: pooled(m, pairs("lighting", lambda: clean_pairs("lighting")),
                                                     **dict(g32, search=4))),
        ("strain 1 %", "RMS (valid)", lambda m: pooled(m, pairs("strain", lambda: clean_pairs("strain")), **g32)),
        ("rotation 2 deg", "RMS (valid)", lambda m: pooled(m, pairs("rotation", lambda: clean_pairs("rotation")),
                                                           **g32)),
    ]
    for n in (1, 2, 3, 4, 5):
        out.append((f"Sample {n}", "RMS (valid)",
                    lambda m, n=n: pooled(m, pairs(f"s{n}", lambda n=n: challenge_pairs(n, quick)), **g32)))
    out += [
        ("S3 slope", "slope, max bias", lambda m: slope_row(m, quick)),
        ("S12 vs DICe", "median du / dv", lambda m: dice_row(m, quick)),
        ("Star 2", "resolution, noise, MEI (valid)", lambda m: star_row(m, quick)),
        ("Yosemite", "mean EPE (valid)", lambda m: yosemite_row(m, quick)),
        ("Sintel alley_1", "mean EPE (valid)", lambda m: sintel_row(m, quick)),
    ]
    return out


def timing() -> None:
    """Wall seconds (median of 3) of match() on a 1024 x 1024 pair (1 % strain plus a shift; block 32,
    step 16, search 8): the CSM mode, affine IC-GN alone, and the defaults."""
    field = synthetic.uniaxial(0.01, 0.3, center=(512.0, 512.0), translation=(1.3, -0.7))
    ref, cur = synthetic.pair((1024, 1024), field, noise=1.0, seed=1)
    configs = {"csm (refine=None)": dict(refine=None),
               "icgn affine alone": dict(refine="icgn", shape="affine", refine_retry=False, prefilter=0.0, smooth=0.0),
               "default": {}}
    for label, kw in configs.items():
        seconds = []
        for _ in range(3):
            t0 = time.perf_counter()
            optistrain.match(ref, cur, block=32, step=16, search=8, **kw)
            seconds.append(time.perf_counter() - t0)
        print(f"{label}: {np.median(seconds):.3f} s wall (median of 3)")


def capture_table(quick: bool, only) -> None:
    """The default's unfiltered-pass figures behind ``prefilter = None`` per row (all its pairs): capture
    range (px, min-max), share of seeds moved beyond it (max), q (max), and how many pairs were prefiltered."""
    seen = []
    match = optistrain.match

    def recording(*args, **kw):
        f = match(*args, **kw)
        seen.append(f.settings)
        return f

    optistrain.match = recording
    try:
        print("| row | capture range (px) | far seeds (max) | q (max) | prefiltered pairs |\n|---|---|---|---|---|")
        for label, _, cell in rows(quick):
            if only and not any(label.startswith(r) for r in only):
                continue
            seen.clear()
            cell("default")
            auto = [st for st in seen if st.get("prefilter_auto")]
            cap = [st["capture"] for st in auto]
            print(f"| {label} | {min(cap):.2f}-{max(cap):.2f} | {max(st['far_seeds'] for st in auto):.4f} | "
                  f"{max(st['noise_ratio'] for st in auto):.2f} | {sum(st['prefilter'] > 0 for st in auto)} / {len(auto)} |",
                  flush=True)
    finally:
        optistrain.match = match


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames per row (smoke run)")
    parser.add_argument("--configs", nargs="+", default=["csm (old default)", "icgn affine", "icgn affine smooth0", "icgn affine pf1", "default"],
                        choices=list(CONFIGS), help="optistrain configurations (columns)")
    parser.add_argument("--peers", nargs="*", default=list(PEERS), choices=list(PEERS))
    parser.add_argument("--rows", nargs="*", help="only the rows whose label starts with one of these")
    parser.add_argument("--timing", action="store_true", help="only the cost of the defaults on a 1024^2 pair")
    parser.add_argument("--capture", action="store_true",
                        help="per row, what decided prefilter = None: the texture's capture range and the share of "
                             "seeds IC-GN moved beyond it (optistrain.analysis.capture), the noise ratio q")
    args = parser.parse_args()
    if args.timing:
        timing()
        return
    if args.capture:
        capture_table(args.quick, args.rows)
        return
    methods = list(args.configs) + list(args.peers)
    t0 = time.perf_counter()
    print("# Hard images and fine detail (issue 15)\n")
    print(f"`python bench/hard_images.py{' --quick' if args.quick else ''}` ({time.strftime('%Y-%m-%d')}); "
          "optistrain columns: " + "; ".join(f"{c} = {CONFIGS[c] or 'Settings.default()'}" for c in args.configs))
    print()
    print("| row | metric | " + " | ".join(methods) + " |")
    print("|---|---|" + "---|" * len(methods))
    for label, metric, cell in rows(args.quick):
        if args.rows and not any(label.startswith(r) for r in args.rows):
            continue
        cells = [cell(m) for m in methods]
        print(f"| {label} | {metric} | " + " | ".join(cells) + " |", flush=True)
    print(f"\nrun time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
