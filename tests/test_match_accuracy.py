"""Accuracy of two-image matching against the exact ground truth of the synthetic generator
(block 32, step 16, 8-bit images, noise sigma = 1 grey level): the bounds of the matching issue."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from conftest import rms

SHIFTS = np.linspace(0.0, 1.0, 11)


def sweep_error(**options) -> np.ndarray:
    """Errors of all valid points over a sub-pixel sweep (x shift s, y shift 0.3 s), in the CSM mode
    (``refine=None``, the README's "CSM mode" column) unless `options` say otherwise."""
    options.setdefault("refine", None)
    errors = []
    for i, s in enumerate(SHIFTS):
        gain, offset = options.pop("gain", 1.0), options.pop("offset", 0.0)
        field = synthetic.Translation(s, 0.3 * s)
        ref, cur = synthetic.pair((320, 320), field=field, noise=1.0, seed=100 + i, gain=gain, offset=offset)
        options["gain"], options["offset"] = gain, offset
        match_options = {k: v for k, v in options.items() if k not in ("gain", "offset")}
        f = optistrain.match(ref, cur, block=32, step=16, search=4, **match_options)
        assert f.valid.mean() > 0.95
        errors.append(f.u[f.valid] - synthetic.truth(field, f.points[f.valid]))
    return np.concatenate(errors)


@pytest.fixture(scope="module")
def plain_sweep_rms():
    return rms(sweep_error())


def test_subpixel_sweep_reaches_00175_px(plain_sweep_rms):
    assert plain_sweep_rms <= 0.0175  # measured 0.0117 (0.0120 before shift_tolerance 0.05)


def test_paper_method_without_shift_refinement_is_worse_but_bounded():
    # The paper's method alone (integer CSM + one Gaussian fit) shows peak locking.
    err = rms(sweep_error(shift_iterations=0))
    assert 0.02 < err < 0.055  # measured 0.0373


def test_brightness_change_within_1_2_of_plain(plain_sweep_rms):
    err = rms(sweep_error(gain=0.7, offset=25.0))
    assert err <= 1.2 * plain_sweep_rms


def test_peak_locking_bias_is_small():
    # Mean error per shift (the peak-locking curve) stays well below the random error.
    for i, s in enumerate(SHIFTS[::2]):
        field = synthetic.Translation(s, 0.0)
        ref, cur = synthetic.pair((320, 320), field=field, noise=1.0, seed=200 + i)
        f = optistrain.match(ref, cur, block=32, step=16, search=4)
        bias = np.mean(f.u[f.valid] - synthetic.truth(field, f.points[f.valid]), axis=0)
        assert np.all(np.abs(bias) < 0.01), (s, bias)


def test_large_shift_no_gross_failures():
    field = synthetic.Translation(12.4, -7.7)
    ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=3)
    f = optistrain.match(ref, cur, block=32, step=16, search=16)
    err = f.u - synthetic.truth(field, f.points)
    gross = np.any(np.abs(err) > 0.5, axis=1)
    assert f.valid.mean() > 0.85  # border blocks whose match leaves the image are flagged
    assert not np.any(gross & f.valid)
    assert rms(err[f.valid]) < 0.02


@pytest.mark.parametrize(
    "name, field, bound",
    [
        ("uniform strain 1 %", synthetic.uniaxial(0.01, 0.3, center=(255.5, 255.5)), 0.03),
        ("pure shear 1 %", synthetic.pure_shear(0.01, center=(255.5, 255.5)), 0.03),
        ("rotation 0.5 deg", synthetic.rotation(0.5, center=(255.5, 255.5)), 0.035),
        ("rotation 2 deg", synthetic.rotation(2.0, center=(255.5, 255.5)), 0.1),
    ],
)
def test_deformation(name, field, bound):
    ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=5)
    f = optistrain.match(ref, cur, block=32, step=16, search=8)
    assert f.valid.mean() > 0.7, name
    assert rms(f.u[f.valid] - synthetic.truth(field, f.points[f.valid])) < bound, name


def test_noise_increases_error_gracefully():
    field = synthetic.Translation(0.4, 0.2)
    errors = []
    for noise in (0.0, 2.0, 5.0):
        ref, cur = synthetic.pair((320, 320), field=field, noise=noise, seed=8)
        f = optistrain.match(ref, cur, block=32, step=16, search=4)
        errors.append(rms(f.u[f.valid] - synthetic.truth(field, f.points[f.valid])))
    assert errors[0] < 0.015  # noise-free: what is left is the estimator's own error
    assert errors[0] < errors[1] < errors[2] < 0.08


@pytest.mark.parametrize("subpixel, fit_window, bound", [("gaussian", 5, 0.03), ("gaussian_3point", 3, 0.02),
                                                         ("none", 3, 0.71)])
def test_subpixel_options(shifted_pair, subpixel, fit_window, bound):
    ref, cur, field = shifted_pair
    f = optistrain.match(ref, cur, block=32, step=16, search=6, subpixel=subpixel, fit_window=fit_window,
                         smooth=0 if subpixel == "none" else 0.5, refine=None)   # the CSM's sub-pixel estimators
    err = f.u[f.valid] - synthetic.truth(field, f.points[f.valid])
    assert f.valid.mean() > 0.95
    assert rms(err) < bound
    if subpixel == "none":
        np.testing.assert_array_equal(f.u[f.status == optistrain.Status.ok] % 1, 0)


def test_propagation_matches_full_search():
    field = synthetic.uniaxial(0.02, 0.3, center=(100.0, 200.0), translation=(6.3, -3.2))
    ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=9)
    # Without post-processing, so that a point flagged by one strategy only does not leak into
    # its neighbours through the filters.
    raw = dict(block=32, step=16, search=16, outliers=None, smooth=0)
    full = optistrain.match(ref, cur, strategy="full", **raw)
    prop = optistrain.match(ref, cur, strategy="propagate", **raw)
    both = full.valid & prop.valid
    assert both.mean() > 0.85
    # The full search shares correlation sums between overlapping blocks: same sums, other
    # float rounding, hence 1e-4 px rather than bitwise.
    np.testing.assert_allclose(prop.u[both], full.u[both], atol=1e-4)
    err = {name: rms(f.u[f.valid] - synthetic.truth(field, f.points[f.valid])) for name, f in
           (("full", full), ("prop", prop))}
    assert err["prop"] <= err["full"] + 1e-3 and err["prop"] < 0.05


def test_propagation_from_predictions_csm_mode():
    """CSM mode (refine=None, image-shift refinement on): propagation matches a point from its
    neighbours' extrapolated displacement with no integer search (PointMatcher::match_predicted).
    As accurate as the full search, independent of the thread count, and it does run: those points
    report the CSM at their resampled sub-pixel position, above the full search's integer peak."""
    field = synthetic.uniaxial(0.02, 0.3, center=(100.0, 200.0), translation=(6.3, -3.2))
    ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=9)
    raw = dict(block=32, step=16, search=16, outliers=None, smooth=0, refine=None)
    full = optistrain.match(ref, cur, strategy="full", **raw)
    prop = optistrain.match(ref, cur, strategy="propagate", threads=2, **raw)
    one = optistrain.match(ref, cur, strategy="propagate", threads=1, **raw)
    for name in ("u", "score", "status"):
        np.testing.assert_array_equal(getattr(one, name), getattr(prop, name))
    both = full.valid & prop.valid
    assert both.mean() > 0.85
    assert (prop.score[both] > full.score[both] + 1e-6).mean() > 0.5
    truth = synthetic.truth(field, full.points)
    # Other steps to the same estimate: they agree to the noise (2 % strain in 32 px blocks),
    # where the full search itself is not grossly wrong (it is at a few points here).
    sound = both & (np.linalg.norm(full.u - truth, axis=1) < 0.5)
    assert sound.mean() > 0.85
    np.testing.assert_allclose(prop.u[sound], full.u[sound], atol=0.1)
    # 0.0428 px (0.0434 before the predicted path, with the local integer search and LM fit)
    err = {name: rms(f.u[f.valid] - truth[f.valid]) for name, f in (("full", full), ("prop", prop))}
    assert err["prop"] <= err["full"] + 0.005, err  # 4 % strain in 32 px blocks: ~0.09 px either way


def test_propagation_border_points_stay_search_edge():
    """Points whose block moves out of the image (4 % strain: +-10 px at the left and right
    columns) are search_edge with propagation as with the full search: propagation skips the full
    search there (the local peak is against the image border), and finds the same valid set."""
    field = synthetic.uniaxial(0.04, 0.3, center=(255.5, 255.5))
    ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=3)
    raw = dict(block=32, step=16, search=16, outliers=None, smooth=0, refine=None)
    full = optistrain.match(ref, cur, strategy="full", **raw)
    prop = optistrain.match(ref, cur, strategy="propagate", **raw)
    edge = full.status == optistrain.Status.search_edge
    assert edge.sum() >= 2 * full.grid_shape[0]  # the left and right columns at least
    np.testing.assert_array_equal(prop.status == optistrain.Status.search_edge, edge)
    np.testing.assert_array_equal(prop.valid, full.valid)
    truth = synthetic.truth(field, prop.points)
    err = {name: rms(f.u[f.valid] - truth[f.valid]) for name, f in (("full", full), ("prop", prop))}
    assert err["prop"] <= err["full"] + 0.005, err  # 4 % strain in 32 px blocks: ~0.09 px either way
