"""Smoothing where the field is flat (``smooth = None`` on clean images, issue 15): the defaults smooth
the points where smoothing changes the field by no more than its noise, and leave the curved parts of
a field as measured. Synthetic pairs with exact fields (optistrain.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.analysis.filters import smooth_where_flat
from conftest import rms


def _error(field, f):
    return rms(f.u[f.valid] - synthetic.truth(field, f.points[f.valid]))


# bench/results/hard_images.md, default column: the clean cases of bench/results/pyvale.md (same pairs)
CLEAN = {
    "lighting": (synthetic.Translation(0.4, 0.12), (320, 320), 1, dict(gain=0.7, offset=25.0), 4, 0.0067),
    "strain 1 %": (synthetic.uniaxial(0.01, 0.3, center=(255.5, 255.5)), (512, 512), 5, {}, 8, 0.0057),
    "rotation 2 deg": (synthetic.rotation(2.0, center=(255.5, 255.5)), (512, 512), 5, {}, 8, 0.0052),
}


@pytest.mark.parametrize("case", list(CLEAN))
def test_defaults_smooth_clean_linear_fields(case):
    """Uniform shift, strain and rotation are linear: smoothing only removes noise there, and the
    defaults apply it at nearly every point (the predicted scatter is far below 0.01 px, so the
    noise rule alone would not)."""
    field, shape, seed, light, search, quoted = CLEAN[case]
    ref, cur = synthetic.pair(shape, field, noise=1.0, seed=seed, **light)
    auto = optistrain.match(ref, cur, block=32, step=16, search=search)
    raw = optistrain.match(ref, cur, block=32, step=16, search=search, smooth=0)
    assert auto.settings["smooth"] == 0.0 and auto.settings["smooth_flat"] > 0.9
    assert _error(field, auto) < 0.9 * _error(field, raw)
    assert _error(field, auto) < 1.5 * quoted


def test_defaults_leave_a_sinusoid_unsmoothed_where_it_curves():
    """u = 0.5 sin(2 pi y / 60) px: smoothing at 16 px steps would flatten the crests by ~0.1 px; the
    points there are left as measured and the error stays that of the unsmoothed field."""
    field = synthetic.Sinusoid(0.5, 60.0, axis="y", component="x")
    ref, cur = synthetic.pair((512, 512), field, noise=1.0, seed=15)
    auto = optistrain.match(ref, cur, block=32, step=16, search=8)
    raw = optistrain.match(ref, cur, block=32, step=16, search=8, smooth=0)
    everywhere = optistrain.match(ref, cur, block=32, step=16, search=8, smooth=0.5)
    assert auto.settings["smooth_flat"] < 0.5
    assert _error(field, auto) < 1.05 * _error(field, raw) < 0.5 * _error(field, everywhere)


def test_smooth_where_flat_keeps_a_kink_and_smooths_the_planes():
    """A field of two planes meeting at a kink, plus 0.01 px noise: the points beside the kink are
    kept, the others take the smoothed value (which reproduces each plane)."""
    rng = np.random.default_rng(1)
    rows, cols = 20, 30
    y, x = np.mgrid[0:rows, 0:cols].astype(float)
    truth = np.stack([0.02 * x + np.where(x > 15, 0.3 * (x - 15), 0.0), -0.01 * y], axis=-1).reshape(-1, 2)
    u = truth + rng.normal(0, 0.01, truth.shape)
    status = np.zeros(len(u), np.uint8)
    out = u.copy()
    flat = smooth_where_flat(out, status, (rows, cols), 0.5, limit=0.62 * 0.01).reshape(rows, cols)
    assert not flat[:, 14:17].any()              # the kink's neighbourhood: bias 0.3 px x kernel weight
    assert flat[:, :12].mean() > 0.9 and flat[:, 19:].mean() > 0.9
    np.testing.assert_array_equal(out[~flat.reshape(-1)], u[~flat.reshape(-1)])
    inner = flat.copy()
    inner[[0, -1], :], inner[:, [0, -1]] = False, False
    keep = inner.reshape(-1)
    assert rms(out[keep] - truth[keep]) < 0.8 * rms(u[keep] - truth[keep])
