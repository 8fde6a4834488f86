"""Numpy masked arrays in match and track: masked pixels hold no data and are left out (points
whose block holds one are ``outside``), whatever values lie under the mask; the other points are
measured as accurately as without a mask (ground truth from optistrain.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import Status, synthetic

SHAPE = (192, 192)


def rms(err) -> float:
    return float(np.sqrt(np.mean(np.sum(np.asarray(err) ** 2, axis=-1))))


def touching(mask, points, block, margin=0):
    """Direct count, block by block (the reference for the summed-area table of the package)."""
    out = []
    for x, y in points:
        x0 = int(np.floor(x - (block - 1) / 2 + 0.5)) - margin
        y0 = int(np.floor(y - (block - 1) / 2 + 0.5)) - margin
        out.append(mask[max(y0, 0):max(y0 + block + 2 * margin, 0), max(x0, 0):max(x0 + block + 2 * margin, 0)].any())
    return np.array(out)


@pytest.fixture(scope="module")
def pair():
    field = synthetic.Translation(1.3, -0.7)
    ref, cur = synthetic.pair(SHAPE, field=field, noise=1.0, seed=1)
    mask = np.zeros(SHAPE, bool)
    mask[70:105, 40:75] = True
    mask[150, 150] = True     # one dead pixel
    return ref, cur, field, mask


def test_masked_reference(pair):
    ref, cur, field, mask = pair
    garbage = ref.astype(np.float64)
    garbage[mask] = np.nan                                  # what lies under the mask does not matter
    masked = np.ma.masked_array(garbage, mask)
    f = optistrain.match(masked, cur, smooth=0, outliers=None, refine=None)   # the CSM path's masks
    expected = touching(mask, f.points, 16)
    np.testing.assert_array_equal(f.status == Status.outside, expected)
    assert 0 < expected.sum() < len(expected)
    keep = ~expected
    plain = optistrain.match(ref, cur, smooth=0, outliers=None, refine=None)
    truth = synthetic.truth(field, f.points[keep])
    assert rms(f.u[keep] - truth) <= 1.05 * rms(plain.u[keep] - truth)   # (normalize: over unmasked pixels)
    # Without the global grey-level map the other points are measured as without a mask (to the
    # rounding of the core's image-wide running sums, which the values under the mask enter).
    same = dict(smooth=0, outliers=None, normalize=False, min_std=1.0, refine=None)
    np.testing.assert_allclose(optistrain.match(masked, cur, **same).u[keep], optistrain.match(ref, cur, **same).u[keep],
                               atol=1e-4)


def test_masked_current_image(pair):
    ref, cur, field, mask = pair
    plain = optistrain.match(ref, cur, smooth=0, outliers=None, refine=None)   # the CSM path's masks
    hot = cur.astype(np.float64)
    hot[mask] = 1e9                                          # a reflection, masked by the camera software
    f = optistrain.match(ref, np.ma.masked_array(hot, mask), smooth=0, outliers=None, refine=None)
    out = f.status == Status.outside
    np.testing.assert_array_equal(out, touching(mask, f.points, 16, margin=16 + 2))  # the search region: +-16 px
    assert not f.valid[touching(mask, f.points + synthetic.truth(field, f.points), 16)].any()  # none measured there
    valid = f.valid
    err, err_plain = (np.linalg.norm(g.u[valid] - synthetic.truth(field, f.points[valid]), axis=1) for g in (f, plain))
    assert err.max() <= err_plain.max() + 1e-9               # no point is pulled by the masked pixels


def test_everything_masked_is_refused(pair):
    ref, cur, _, _ = pair
    with pytest.raises(ValueError, match="every pixel is masked"):
        optistrain.match(np.ma.masked_array(ref, np.ones(SHAPE, bool)), cur)


def test_track_with_a_moving_masked_marker(tmp_path):
    fields = [synthetic.uniaxial(0.001 * k, 0.3, center=(96, 96), translation=(0.4 * k, -0.2 * k)) for k in range(10)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=4))
    masked = []
    for k, frame in enumerate(frames):
        mask = np.zeros(SHAPE, bool)
        mask[60 + 3 * k:90 + 3 * k, 50:80] = True           # a marker moving down the specimen
        data = frame.copy()
        data[mask] = 255
        masked.append(np.ma.masked_array(data, mask))
    opts = dict(block=16, step=8, search=4, progress=False)
    t = optistrain.track(masked, **opts)
    assert ((t.status == Status.outside).sum(axis=1) > 0).all()
    valid = t.valid[-1]
    truth = synthetic.truth(fields[-1], t.points)
    plain = optistrain.track(frames, **opts)
    assert rms(t.u[-1][valid] - truth[valid]) < 1.05 * rms(plain.u[-1][valid] - truth[valid])  # measured 0.0368/0.0365
    assert rms(t.u[-1] - truth) < 0.07                      # lost points follow their neighbours: measured 0.046
    out = tmp_path / "masked.h5"
    optistrain.track(masked, out=out, callback=lambda i, f: i < 5, **opts)
    resumed = optistrain.track(masked, out=out, resume=True, **opts)
    np.testing.assert_array_equal(resumed.u, t.u)
    np.testing.assert_array_equal(resumed.status, t.status)
