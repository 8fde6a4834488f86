"""The settings chosen from the images (issue 15): the per-subset shape choice, the second IC-GN try of
refused points, the noise estimate. Synthetic pairs with exact fields (optistrain.synthetic)."""

from __future__ import annotations

import numpy as np

import optistrain
from optistrain import synthetic
from optistrain.analysis.noise import subset_statistics
from conftest import rms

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
