"""Tracking with the CSM alone from the tracker's sub-pixel prediction (icgn_start = "prediction",
the default): points valid in the previous frame against the same base are matched by image-shift
steps from the prediction, without the integer search (the core's PointMatcher::match_started);
checked against ground truth and against searching every frame."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import Settings, synthetic

from conftest import final_rms, rms, strain_ramp

SHAPE = (256, 256)
OPTS = dict(block=32, step=16, search=4, progress=False, refine=None)   # the CSM mode (track refines with IC-GN by default)


def test_csm_start_from_the_prediction():
    """Every point of the frames after a base's first starts from the prediction; the result moves
    from searching every frame by a fraction of the CSM's noise, the error against the truth does
    not grow, and the result is the same for every thread count."""
    fields, frames = strain_ramp(SHAPE)
    opts = dict(update=4, **OPTS)
    started = optistrain.track(frames, **opts)
    searched = optistrain.track(frames, icgn_start="search", **opts)
    assert started.settings["icgn_start"] == "prediction" and searched.settings["icgn_start"] == "search"
    assert searched.timing["started"] == 0
    # frames 2-4, 6-8, 10 and 11 start from the prediction (1, 5 and 9 are a base's first)
    assert started.timing["started"] == 8 * len(started.points)
    np.testing.assert_array_equal(started.valid, searched.valid)
    assert np.abs(started.u - searched.u)[started.valid].max() < 0.045  # measured 0.032 px
    # measured 0.0438 px (searched: 0.0433): rigid blocks under 2 % strain
    assert final_rms(started, fields) < 0.05
    two = optistrain.track(frames, threads=2, **opts)
    np.testing.assert_array_equal(two.u, started.u)
    np.testing.assert_array_equal(two.score, started.score)


def test_csm_start_searches_where_the_prediction_misses():
    """A jump of 2.6 px the prediction cannot know: the CSM at the prediction does not peak at its
    centre, those points are searched as before and none is lost (no re-search)."""
    xs = [0.3 * k for k in range(5)] + [1.2 + 0.3 + 2.6 + 0.3 * k for k in range(4)]
    fields = [synthetic.Translation(x, 0.0) for x in xs]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    opts = dict(update="first", research=None, **OPTS)
    started = optistrain.track(frames, **opts)
    searched = optistrain.track(frames, icgn_start="search", **opts)
    np.testing.assert_array_equal(started.valid, searched.valid)
    assert started.valid[5].mean() > 0.9
    truth = np.array([xs[5], 0.0])
    np.testing.assert_array_equal(started.u[5], searched.u[5])  # frame 5: all searched
    assert rms((started.u[5] - truth)[started.valid[5]]) < 0.018  # measured 0.0121 px
    # frames 2-4, 7 and 8 start from the prediction; 5 (the jump) and 6 (the velocity it implies) miss
    textured = int(started.valid[2].sum())
    assert 0.9 * 5 * textured <= started.timing["started"] <= 5 * textured


def test_paper_preset_always_searches():
    """The paper's method searches every frame (icgn_start = "search"), and without image-shift steps
    (shift_iterations = 0) there is no predicted path even when asked for: identical either way."""
    fields = [synthetic.Translation(0.3 * k, 0.2 * k) for k in range(6)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    paper = Settings.paper()
    assert paper.track.icgn_start == "search"
    a = optistrain.track(frames, paper, **OPTS)
    b = optistrain.track(frames, paper, icgn_start="prediction", **OPTS)
    assert a.timing["started"] == b.timing["started"] == 0
    np.testing.assert_array_equal(a.u, b.u)


def test_starts_of_the_wrong_shape_or_type_are_refused():
    from optistrain.native import core, match_struct

    frames = list(synthetic.sequence(SHAPE, [synthetic.Translation(0.0, 0.0)] * 2, noise=1.0, seed=3))
    ref, cur = (np.asarray(f, np.float32) for f in frames)
    m = match_struct(Settings.default().match, block=32, search=4, min_std=1.0, threads=1)
    centres = np.array([[127.5, 127.5], [95.5, 95.5]])
    for bad in (np.zeros((2, 3)), np.zeros((3, 2)), np.zeros((2, 2), np.float32)):
        with pytest.raises(ValueError, match="starts must be"):
            core.match_points(ref, cur, centres, None, None, m, bad)
    u, score, status, started = core.match_points(ref, cur, centres, None, None, m, np.full((2, 2), np.nan))
    assert (started == 0).all() and (status == 0).all() and np.abs(u).max() < 0.05
