"""The IC-GN retry of refused points in sequences (``refine_retry``, optistrain.analysis.tracking.retry):
recovered points at the true displacement, thread-invariant, resumed as stored. Synthetic sequences
with exact fields (optistrain.synthetic)."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import Status, synthetic
from optistrain.analysis.tracking.sequence import track_settings

SHAPE = (192, 256)
CENTRE = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
FIELDS = [synthetic.uniaxial(0.002 * k, 0.3, center=CENTRE, translation=(0.35 * k, -0.25 * k)) for k in range(8)]
TRACK = dict(block=32, step=16, search=4, progress=False)


@pytest.fixture(scope="module")
def dark_frames():
    """Dark, low-contrast, noisy frames (20 GL of speckle contrast, 3 GL of noise, as DIC Challenge
    Sample 2): IC-GN needs many iterations, and a quarter of the points stop at the cap."""
    return list(synthetic.sequence(SHAPE, FIELDS, noise=3.0, contrast=20.0, background=30.0, seed=11))


def errors(t) -> np.ndarray:
    """(frames, n) endpoint error against the exact field, px."""
    truth = np.stack([synthetic.truth(f, t.points) for f in FIELDS])
    return np.linalg.norm(t.u - truth, axis=2)


def test_retry_recovers_refused_points_at_the_true_displacement(dark_frames):
    off = optistrain.track(dark_frames, refine_retry=False, **TRACK)
    on = optistrain.track(dark_frames, **TRACK)
    refused = ~off.valid[1:]
    # measured: 26 % of the point-frames refused without the retry (refine_failed, and low_score),
    # 3.3 % with it; 212 recovered
    assert refused.mean() > 0.2 and np.isin(off.status[1:][refused], (int(Status.refine_failed),
                                                                      int(Status.low_score))).all()
    assert on.valid[1:].mean() > 0.95 and on.timing["recovered"] > 150 and off.timing["recovered"] == 0
    e_on = errors(on)[1:]
    new, both = on.valid[1:] & refused, on.valid[1:] & off.valid[1:]
    # measured: median 0.195 px for the recovered points, 0.171 for those valid in both runs, whose
    # values the retry does not change (each point's own result) beyond the smoothing of their neighbours
    assert np.median(e_on[new]) < 0.29 and np.median(e_on[new]) < 1.3 * np.median(e_on[both])
    assert e_on[new].max() < 1.1   # measured 0.73 (the points valid in both: 0.86)
    assert on.settings["refine_retry"] is True and off.settings["refine_retry"] is False


def test_retry_is_thread_invariant(dark_frames):
    one = optistrain.track(dark_frames, threads=1, **TRACK)
    two = optistrain.track(dark_frames, threads=2, **TRACK)
    assert one.timing["recovered"] == two.timing["recovered"] > 0
    for name in ("u", "score", "status", "gradient"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)


def test_retry_resumes_as_stored(dark_frames, tmp_path):
    """A run resumed from its file is the uninterrupted run; a file stored before sequences had the
    retry (no refine_retry in its settings) resumes without it."""
    whole = optistrain.track(dark_frames, **TRACK)
    out = tmp_path / "run.h5"
    optistrain.track(dark_frames, out=out, callback=lambda t, f: t < 4, **TRACK)
    resumed = optistrain.track(dark_frames, out=out, resume=True, **TRACK)
    np.testing.assert_array_equal(resumed.u, whole.u)
    np.testing.assert_array_equal(resumed.status, whole.status)
    assert track_settings(None, {}, resumed={"refine": "icgn"}).refine.refine_retry is False
    assert track_settings(None, {"refine_retry": True}, resumed={"refine": "icgn"}).refine.refine_retry is True
    assert track_settings(None, {}, resumed={"refine": "icgn", "refine_retry": True}).refine.refine_retry is True


def test_retry_leaves_a_featureless_hole_refused(dark_frames):
    """A featureless patch fixed in the image (80 x 80 px of flat grey with the frames' noise, as a
    hole in a specimen or the background beside it): no block wholly inside it is ever valid, with
    or without the retry, and the retry keeps the valid points as accurate as they were."""
    rng = np.random.default_rng(0)
    frames = [f.copy() for f in dark_frames]
    for f in frames:
        f[60:140, 90:170] = np.clip(40 + rng.normal(0.0, 3.0, (80, 80)), 0, 255).astype(f.dtype)
    off = optistrain.track(frames, refine_retry=False, **TRACK)
    on = optistrain.track(frames, **TRACK)
    x, y = on.points.T
    in_hole = (x >= 106) & (x <= 154) & (y >= 76) & (y <= 124)   # the whole 32 px block inside
    assert in_hole.sum() >= 9 and not on.valid[:, in_hole][1:].any() and not off.valid[:, in_hole][1:].any()
    # measured: valid point-frames 54.5 % -> 75.3 %; median error of the valid ones 0.223 -> 0.209 px
    assert off.valid[1:].mean() < 0.6 and on.valid[1:].mean() > 0.7
    e_off, e_on = errors(off)[1:], errors(on)[1:]
    assert np.median(e_on[on.valid[1:]]) < 1.1 * np.median(e_off[off.valid[1:]])
