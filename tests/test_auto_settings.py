"""The settings chosen from the images (issue 15): the per-subset shape choice, the second IC-GN try of
refused points, the noise estimate. Synthetic pairs with exact fields (optistrain.synthetic)."""

from __future__ import annotations

import numpy as np

import optistrain
from optistrain import synthetic
from optistrain.analysis.capture import FAR_SEEDS, far_seed_fraction, texture_frequency
from optistrain.analysis.noise import subset_statistics
from conftest import rms, shared_data

GEOMETRY = dict(block=32, step=16, search=4, outliers=None)


def test_auto_shape_follows_the_curvature_of_a_sinusoid():
    """u = 0.5 sin(2 pi y / 60) px: the affine fit leaves the curvature in its residual, the F-test
    raises the order (README, bench/hard_images.py: 0.0186 px against 0.1397 affine)."""
    field = synthetic.Sinusoid(0.5, 60.0, axis="y", component="x")
    ref, cur = synthetic.pair((384, 384), field, noise=1.0, seed=15)
    auto = optistrain.match(ref, cur, **GEOMETRY)
    affine = optistrain.match(ref, cur, shape="affine", **GEOMETRY)
    e_auto = rms(auto.u[auto.valid] - synthetic.truth(field, auto.points[auto.valid]))
    e_affine = rms(affine.u[affine.valid] - synthetic.truth(field, affine.points[affine.valid]))
    assert auto.valid.all() and e_auto < 0.028 < 0.1 < e_affine   # README: 0.0186 px (1.5x: 0.028)


def test_auto_shape_keeps_affine_where_the_field_is_affine():
    """Under 1 % strain the quadratic terms would fit noise: nearly every subset stays affine and the
    result equals the affine one there."""
    field = synthetic.uniaxial(0.01, 0.3, center=(160.0, 160.0))
    ref, cur = synthetic.pair((320, 320), field, noise=1.0, seed=3)
    # smooth=0: the smoothing where the field is flat would mix a quadratic subset into its neighbours
    auto = optistrain.match(ref, cur, smooth=0, **GEOMETRY)
    affine = optistrain.match(ref, cur, shape="affine", smooth=0, **GEOMETRY)
    same = np.all(auto.u == affine.u, axis=1)
    assert same.mean() >= 0.97
    assert rms(auto.u - synthetic.truth(field, auto.points)) < 0.0095   # README: 0.0061 px under 1 % strain


def test_retry_recovers_refused_points_at_the_right_displacement():
    """A score threshold no real match reaches everywhere refuses most points (low_score); the
    second IC-GN try from the valid neighbours' solution recovers them, each at the true shift."""
    field = synthetic.Translation(0.4, -0.3)
    ref, cur = synthetic.pair((320, 320), field, noise=3.0, seed=8)
    kw = dict(GEOMETRY, min_score=0.0, smooth=0, prefilter=0)
    base = optistrain.match(ref, cur, **kw)
    threshold = float(np.percentile(base.score, 70))   # 70 % of the points below it
    off = optistrain.match(ref, cur, **dict(kw, min_score=threshold), refine_retry=False)
    on = optistrain.match(ref, cur, **dict(kw, min_score=threshold))
    assert off.valid.mean() < 0.4 and on.valid.mean() > 0.95
    # IC-GN from the neighbours' solution ends on the optimum it reaches from the point's own peak;
    # the few points left to the half-size try scatter as a 16 px subset does on these noisy images
    diff = np.abs(on.u[on.valid] - base.u[on.valid]).max(axis=1)
    small = on.settings["recovered_small"]
    assert small < 0.05 * len(diff) and np.sum(diff >= 0.01) <= small and diff.max() < 0.1
    assert rms(on.u[on.valid] - [0.4, -0.3]) < 1.1 * rms(base.u - [0.4, -0.3])
    assert on.settings["refine_retry"] is True and off.settings["refine_retry"] is False


def test_subset_statistics_equal_literal_ones():
    """Each subset's mean, variance and mean half squared gradient (numpy's gradient of the whole
    image), subsets at the image's edges clipped to it."""
    img = np.random.default_rng(0).normal(size=(40, 50))
    centres = np.array([[10.5, 12.5], [30.0, 20.0], [2.0, 3.0], [47.5, 38.5]])
    mean, var, grad = subset_statistics(img, centres, 8)
    gy, gx = np.gradient(img)
    g2 = 0.5 * (gx * gx + gy * gy)
    for k, (x, y) in enumerate(centres):
        x0, y0 = max(0, int(np.floor(x - 3.5 + 0.5))), max(0, int(np.floor(y - 3.5 + 0.5)))
        window = (slice(y0, y0 + 8), slice(x0, x0 + 8))
        np.testing.assert_allclose([mean[k], var[k], grad[k]], [img[window].mean(), img[window].var(), g2[window].mean()],
                                   rtol=1e-12)


def test_texture_frequency_of_a_cosine_is_its_frequency():
    """A grey-level cosine of 0.125 cycles/px along x: f_rms is that frequency (the Hann window spreads
    it over the neighbouring bins only), along y the same;
    blurring a speckle lowers f_rms, and removing the noise floor undoes most of what noise adds."""
    x = np.arange(256.0)
    for image in (np.tile(100 + 50 * np.cos(2 * np.pi * 0.125 * x), (256, 1)),
                  np.tile(100 + 50 * np.cos(2 * np.pi * 0.125 * x), (256, 1)).T):
        assert abs(texture_frequency(image) - 0.125) < 0.002
    speckle, _ = synthetic.pair((256, 256), synthetic.Translation(0, 0), noise=0.0, seed=2, radius=1.0)
    blurred = optistrain.analysis.images.prefilter(np.asarray(speckle, np.float32), 1.0)
    assert texture_frequency(blurred) < 0.75 * texture_frequency(speckle)
    # 4 GL of noise pushes f_rms up (0.222 -> 0.248 cycles/px); removing its floor takes most of that back (0.230)
    noisy, _ = synthetic.pair((256, 256), synthetic.Translation(0, 0), noise=4.0, seed=2, radius=1.0)
    clean = texture_frequency(speckle)
    assert abs(texture_frequency(noisy, noise_sigma=4.0) - clean) < 0.5 * abs(texture_frequency(noisy) - clean)


def test_far_seed_fraction_counts_moves_beyond_the_capture_range():
    seeds = np.zeros((4, 2))
    moved = np.array([[0.9, 0.0], [0.0, -1.2], [0.7, 0.7], [2.0, 2.0]])
    refined = np.array([True, True, True, False])
    assert far_seed_fraction(seeds, moved, refined, capture=1.0) == 1 / 3   # only (0, -1.2); the 4th not refined
    assert np.isnan(far_seed_fraction(seeds, moved, np.zeros(4, bool), 1.0))


def test_fine_speckle_under_rotation_keeps_the_images_unfiltered():
    """A speckle of 0.8 px radius (capture range ~0.9 px) rotated by 3 deg: CSM's seeds are within a
    few hundredths of a pixel of IC-GN's answer, no subset moves beyond the capture range, and
    the default matches unfiltered (bit for bit prefilter = 0), 0.0043 px mean error against
    0.0054 px with the prefilter (measured on this pair)."""
    field = synthetic.rotation(3.0, center=(127.5, 127.5))
    ref, cur = synthetic.pair((256, 256), field, noise=1.0, seed=7, radius=0.8)
    kw = dict(block=15, step=8, search=8)
    auto = optistrain.match(ref, cur, **kw)
    raw = optistrain.match(ref, cur, prefilter=0.0, **kw)
    assert auto.settings["prefilter"] == 0.0 and auto.settings["far_seeds"] == 0.0
    assert 0.7 < auto.settings["capture"] < 1.2
    np.testing.assert_array_equal(auto.u, raw.u)
    err = np.linalg.norm(auto.u - synthetic.truth(field, auto.points), axis=1)[auto.valid]
    assert auto.valid.mean() > 0.95 and err.mean() < 0.0065   # 1.5 x 0.0043


def test_defaults_prefilter_yosemite_where_icgn_moves_seeds_beyond_the_capture_range():
    """Yosemite 9 -> 10, the paper's Table 1 protocol (block 15, step 4, sky masked out of the score):
    the rendered texture's capture range is ~0.7 px and IC-GN moves ~2 % of its seeds beyond it,
    so the default prefilters (bench/hard_images.py: mean endpoint error 0.1044 px, 98 % valid;
    unfiltered 0.1646)."""
    import scipy.io
    import tifffile
    from scipy.ndimage import map_coordinates

    d = shared_data("yosemite_barron")
    ref, cur = tifffile.imread(d / "yos9.tif"), tifffile.imread(d / "yos10.tif")
    flow = scipy.io.loadmat(d / "correct_flow.mat")["correct_flow"].astype(float)
    truth = np.stack([flow[..., 0], -flow[..., 1]], axis=-1)   # SOURCE.md: the file's v is positive up
    f = optistrain.match(ref, cur, block=15, step=4, search=8)
    st = f.settings
    assert st["prefilter"] == 1.0 and st["noise_ratio"] < 1.0 and st["far_seeds"] > FAR_SEEDS
    assert 0.6 < st["capture"] < 0.9
    ij = np.rint(f.points).astype(int)
    land = flow[ij[:, 1], ij[:, 0], 0] != 2.0
    at = [f.points[:, 1], f.points[:, 0]]
    expected = np.stack([map_coordinates(truth[..., c], at, order=1, mode="nearest") for c in (0, 1)], axis=1)
    keep = f.valid & land
    assert keep.sum() > 0.95 * land.sum()
    assert np.linalg.norm(f.u[keep] - expected[keep], axis=1).mean() < 0.1566   # 1.5 x 0.1044
