"""Real benchmark images with known motion (DIC Challenge 1.0; ../shared/data, skipped without it)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import tifffile

import optistrain
from conftest import rms, shared_data


def sample3_frames():
    folder = shared_data("dicc1_sample03")
    ref = tifffile.imread(folder / "Sample3 Reference.tif")
    frames = []
    for path in sorted(folder.glob("Sample3-0*.tif")):
        x, y = (float(v) for v in re.search(r"X([\d.]+) Y([\d.]+)", path.name).groups())
        frames.append((path.name, tifffile.imread(path), (x, y)))  # SOURCE.md: u = X, v = Y
    return ref, frames


def test_dic_challenge_sample3_subpixel_shifts():
    ref, frames = sample3_frames()
    assert len(frames) == 11
    errors = []
    for name, cur, truth in frames:
        f = optistrain.match(ref, cur, block=32, step=16, search=4)
        assert f.valid.mean() > 0.95, name
        mean = f.u[f.valid].mean(axis=0)
        assert np.all(np.abs(mean - truth) < 0.02), (name, mean, truth)  # bias per image
        errors.append(f.u[f.valid] - truth)
    assert rms(np.concatenate(errors)) < 0.03  # scatter with noise in both images


def test_dic_challenge_sample1_translation_series():
    folder = shared_data("dicc1_sample01")
    paths = sorted(folder.glob("trxy_s2_*.tif"))
    ref = tifffile.imread(paths[0])
    for k in (4, 10, 20):  # SOURCE: u = +0.05 k, v = -0.05 k px relative to frame 00
        f = optistrain.match(ref, tifffile.imread(paths[k]), block=32, step=16, search=4)
        truth = np.array([0.05 * k, -0.05 * k])
        assert f.valid.mean() > 0.95
        assert rms(f.u[f.valid] - truth) < 0.03, k


ICGN_RAW = dict(block=32, step=16, search=4, refine="icgn", outliers=None, smooth=0)


def test_dic_challenge_sample3_icgn():
    """IC-GN on Sample 3 (separate reference, noise in both): measured max bias 0.0027 px, RMS 0.0056 px."""
    ref, frames = sample3_frames()
    errors = []
    for name, cur, truth in frames:
        f = optistrain.match(ref, cur, **ICGN_RAW)
        assert f.valid.all(), name
        e = f.u - truth
        assert np.all(np.abs(e.mean(axis=0)) < 0.005), (name, e.mean(axis=0))
        errors.append(e)
    assert rms(np.concatenate(errors)) < 0.008


def test_dic_challenge_sample1_icgn():
    """Sample 1 (clean, high contrast): IC-GN within 0.004 px RMS (measured 0.0013-0.0025)."""
    folder = shared_data("dicc1_sample01")
    ref = tifffile.imread(folder / "trxy_s2_00.tif")
    for k in (4, 10, 20):
        f = optistrain.match(ref, tifffile.imread(folder / f"trxy_s2_{k:02d}.tif"), **ICGN_RAW)
        assert f.valid.all()
        assert rms(f.u - [0.05 * k, -0.05 * k]) < 0.004, k


def test_dic_challenge_sample2_icgn_with_prefilter():
    """Sample 2 (dark, low contrast: mean 15 GL, std 13 GL): with prefilter=1 every point converges
    in ~5 iterations (without, ~20 % end refine_failed) at 0.145 px RMS, bias < 0.009 px."""
    folder = shared_data("dicc1_sample02")
    ref = tifffile.imread(folder / "trs2_b8_00.tif")
    for k in (4, 20):
        f = optistrain.match(ref, tifffile.imread(folder / f"trs2_b8_{k:02d}.tif"), prefilter=1.0, **ICGN_RAW)
        e = f.u - [0.05 * k, -0.05 * k]
        assert f.valid.all() and np.median(f.iterations) <= 8
        assert np.all(np.abs(e.mean(axis=0)) < 0.02) and rms(e) < 0.2, k


@pytest.mark.parametrize("k", [4, 11])
def test_dic_challenge_sample12_icgn_against_dice_gold(k):
    """Open-hole tension (real CFRP coupon): IC-GN against DICe's gold results at DICe's own points
    (grid x, y = 61 + 35 i, 0-based pixels; SOURCE.md), block 27 = DICe's subset, no interpolation:
    median |du|, |dv| <= 0.01 px (measured 0.004-0.0055)."""
    folder = shared_data("dicc1_sample12_oht_cfrp")
    gold = np.genfromtxt(folder / "reference_results" / "dice_gold" / f"DICe_solution_{k:02d}.txt",
                         delimiter=",", skip_header=21)  # x, y, u, v, exx, eyy, gamma, match
    ref = tifffile.imread(folder / "images" / "oht_cfrp_00.tiff").astype(np.float64)
    cur = tifffile.imread(folder / "images" / f"oht_cfrp_{k:02d}.tiff").astype(np.float64)
    rows, cols = optistrain.grid.crop_to_points(ref.shape, gold[:, :2], 27, 35)
    f = optistrain.match(ref[rows, cols], cur[rows, cols], block=27, step=35, search=16, refine="icgn",
                         outliers=None, smooth=0)
    at = optistrain.grid.indices_of(f.points + [cols.start, rows.start], gold[:, :2])
    ok = (gold[:, 7] == 0) & f.valid[at]
    assert ok.mean() > 0.95
    diff = np.abs(f.u[at][ok] - gold[ok, 2:4])
    assert np.all(np.median(diff, axis=0) <= 0.01), np.median(diff, axis=0)


def test_dic_challenge_sample12_icgn_against_opencorr():
    """Frame 04 against OpenCorr's own FFT-CC + IC-GN result (first order, 33 px subsets; its points +
    (49, 69) = full-image pixels, SOURCE.md), like for like: measured median |du|, |dv| 0.0014 px,
    p95 0.0036 px over ~1160 points."""
    folder = shared_data("dicc1_sample12_oht_cfrp")
    d = np.genfromtxt(folder / "reference_results" / "opencorr" / "oht_cfrp_4_fftcc_icgn1_r16.csv", delimiter=",",
                      skip_header=1)  # x, y, u, v, u0, v0, ZNCC, ...
    pts = d[:, :2] + (49, 69)
    sel = ((pts[:, 0] - pts[:, 0].min()) % 10 == 0) & ((pts[:, 1] - pts[:, 1].min()) % 10 == 0)
    pts, d = pts[sel], d[sel]
    ref = tifffile.imread(folder / "images" / "oht_cfrp_00.tiff").astype(np.float64)
    cur = tifffile.imread(folder / "images" / "oht_cfrp_04.tiff").astype(np.float64)
    rows, cols = optistrain.grid.crop_to_points(ref.shape, pts, 33, 10)
    f = optistrain.match(ref[rows, cols], cur[rows, cols], block=33, step=10, search=16, refine="icgn",
                         shape="affine", outliers=None, smooth=0)   # like for like: OpenCorr's is first order
    at = optistrain.grid.indices_of(f.points + [cols.start, rows.start], pts)
    ok = (d[:, 6] > 0.9) & f.valid[at]
    assert ok.sum() > 1100
    diff = np.abs(f.u[at][ok] - d[ok, 2:4])
    # README: median 0.0014 px, p95 0.0033/0.0036 px; bounds 1.5x those
    assert np.all(np.median(diff, axis=0) < 0.0021) and np.all(np.percentile(diff, 95, axis=0) < 0.0054)


def test_dic_challenge_star_quadratic_shape_resolves_short_periods():
    """DIC Challenge 2.0 Star (v = 0.5 px cos(2 pi (y - 250) / p(x)), p = 10 + 0.0725 x px): along the
    centre row the true v is 0.5 px. At periods 32-54 px a 21 px affine subset reads ~64 % of it, a
    second-order one ~97 % (bench/results/star.md)."""
    folder = shared_data("dicc2_star5_pyvale")
    ref = tifffile.imread(folder / "DIC_Challenge_Star_Noise_Ref.tiff").astype(np.float64)
    cur = tifffile.imread(folder / "DIC_Challenge_Star_Noise_Def.tiff").astype(np.float64)
    targets = np.array([[x, 250.0] for x in range(300, 620, 10)])   # p = 32 ... 55 px
    rows, cols = optistrain.grid.crop_to_points(ref.shape, targets, 21, 10)
    response = {}
    for shape in ("affine", "quadratic", "auto"):
        f = optistrain.match(ref[rows, cols], cur[rows, cols], block=21, step=10, search=3, refine="icgn",
                             shape=shape, outliers=None, smooth=0)
        at = optistrain.grid.indices_of(f.points + [cols.start, rows.start], targets[targets[:, 0] < 600])
        response[shape] = f.u[at][f.valid[at], 1].mean() / 0.5
    assert response["quadratic"] > 0.93 and response["affine"] < 0.75
    # the default's F-test (per subset and per 5 x 5 region) finds the curvature and raises the order
    assert response["auto"] > 0.9, response


def test_defaults_on_the_hard_dic_challenge_samples():
    """The defaults choose the prefilter and smoothing from the measured noise (README, Defaults
    chosen from the images; bench/hard_images.py pools all frames: Sample 2 0.1163 px, Sample 4
    0.0579 px, both 100 % valid). Sample 2: the noise dominates the gradients (ratio > 1), so the
    pair is prefiltered; Sample 4 (ratio ~0.3) is not, and both are smoothed."""
    s2 = shared_data("dicc1_sample02")
    ref = tifffile.imread(s2 / "trs2_b8_00.tif")
    f = optistrain.match(ref, tifffile.imread(s2 / "trs2_b8_10.tif"), block=32, step=16, search=8)
    assert f.settings["prefilter"] == 1.0 and f.settings["noise_ratio"] > 1.0 and f.settings["smooth"] == 0.5
    assert f.valid.all() and rms(f.u - [0.5, -0.5]) < 0.175   # 1.5 x 0.1163
    s4 = shared_data("dicc1_sample04")
    ref4 = tifffile.imread(s4 / "Sample 4 Reference.tif")
    g = optistrain.match(ref4, tifffile.imread(next(s4.glob("Sample4-005 *.tif"))), block=32, step=16, search=8)
    assert g.settings["prefilter"] == 0.0 and g.settings["noise_ratio"] < 1.0 and g.settings["smooth"] == 0.5
    assert g.valid.all() and rms(g.u - [0.5, 0.5]) < 0.0868   # 1.5 x 0.0579


def test_defaults_recover_sintel_motion_boundaries_with_half_size_subsets():
    """MPI-Sintel alley_1 (clean, frame 2 -> 3, bench/hard_images.py's protocol): points refused at
    motion boundaries are recovered with half-size subsets (README: 97 % of the non-occluded points
    valid, mean endpoint error 0.2378 px; before, 94 %), each within the error of the rest."""
    from PIL import Image

    d = shared_data("mpi_sintel_alley1") / "clean"
    ref = np.asarray(Image.open(d / "frame_0002.png").convert("L"), dtype=np.float64)
    cur = np.asarray(Image.open(d / "frame_0003.png").convert("L"), dtype=np.float64)
    with open(d / "gt" / "frame_0002.flo", "rb") as fh:
        assert np.fromfile(fh, "<f4", 1)[0] == 202021.25
        w, h = (int(x) for x in np.fromfile(fh, "<i4", 2))
        gt = np.fromfile(fh, "<f4", 2 * w * h).reshape(h, w, 2).astype(np.float64)
    hidden = (np.asarray(Image.open(d / "gt" / "occlusions" / "frame_0002.png")) > 0) | \
             (np.asarray(Image.open(d / "gt" / "invalid" / "frame_0002.png")) > 0)
    f = optistrain.match(ref, cur, block=32, step=16, search=16)
    ij = np.rint(f.points).astype(int)
    seen = ~hidden[ij[:, 1], ij[:, 0]]
    from scipy.ndimage import map_coordinates
    truth = np.stack([map_coordinates(gt[..., c], [f.points[:, 1], f.points[:, 0]], order=1, mode="nearest")
                      for c in (0, 1)], axis=1)
    keep = f.valid & seen
    epe = np.linalg.norm(f.u[keep] - truth[keep], axis=1)
    assert keep.sum() / seen.sum() >= 0.96 and f.settings["recovered_small"] >= 30
    assert epe.mean() < 1.5 * 0.2378


@pytest.mark.parametrize("sample, quoted", [(1, 0.0013), (3, 0.0047), (5, 0.0058)])
def test_defaults_on_the_clean_dic_challenge_samples(sample, quoted):
    """Samples 1, 3 and 5 (rigid shifts, clean speckle) with the defaults, every pair pooled as in
    bench/hard_images.py (block 32, step 16, search 8): the noise rule does not smooth, the flat
    rule smooths nearly every point (README: 0.0013, 0.0047, 0.0058 px vector RMS; unsmoothed
    0.0016, 0.0056, 0.0062)."""
    folder = shared_data(f"dicc1_sample{sample:02d}")
    if sample == 1:
        ref = tifffile.imread(folder / "trxy_s2_00.tif")
        pairs = [(tifffile.imread(folder / f"trxy_s2_{k:02d}.tif"), (0.05 * k, -0.05 * k)) for k in range(1, 21)]
    else:
        ref = tifffile.imread(next(folder.glob("*Reference.tif")))
        pairs = []
        for path in sorted(folder.glob(f"Sample{sample}-*.tif")):
            x, y = (float(v) for v in re.search(r"X([-\d.]+) Y([-\d.]+)", path.name).groups())
            pairs.append((tifffile.imread(path), (x, y)))
    errors = []
    for cur, shift in pairs:
        f = optistrain.match(ref, cur, block=32, step=16, search=8)
        assert f.valid.all() and f.settings["smooth"] == 0.0 and f.settings["smooth_flat"] > 0.9
        errors.append(f.u - shift)
    assert rms(np.concatenate(errors)) < 1.5 * quoted
