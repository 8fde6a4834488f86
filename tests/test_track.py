"""Lagrangian tracking through sequences (method.md §6) against exact ground truth."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import Status, synthetic

from conftest import final_rms, rms, shared_data, strain_ramp

SHAPE = (256, 256)
CENTRE = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)


def tensile_fields(frames: int):
    """Strain ramp to 2 % (Poisson 0.3) about the image centre plus a rigid drift of 20 px."""
    for k in range(frames):
        a = k / (frames - 1)
        yield synthetic.uniaxial(0.02 * a, 0.3, center=CENTRE, translation=(12.0 * a, 16.0 * a))


@pytest.fixture(scope="module")
def tensile():
    # The bench runs 200 frames; here 50 frames with the same total strain (2 %) and drift (20 px),
    # i.e. 4x the per-frame motion (0.4 px/frame, 0.04 % strain/frame).
    fields = list(tensile_fields(50))
    return list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3)), fields


def test_tensile_auto_accuracy(tensile):
    frames, fields = tensile
    t = optistrain.track(frames, block=32, step=16, search=4, update="auto", progress=False)
    assert t.u.shape == (50, len(t.points), 2) and t.score.shape == t.status.shape == (50, len(t.points))
    assert np.all(t.u[0] == 0) and t.base[0] == 0 and t.complete
    assert final_rms(t, fields) <= 0.05
    # most points stay valid; the ones whose material leaves the image are flagged, not dropped
    assert t.valid[-1].mean() > 0.8
    assert np.isfinite(t.u).all()


def test_policies_base_indices(tensile):
    frames, fields = tensile
    frames = frames[:12]
    first = optistrain.track(frames, update="first", block=32, progress=False)
    assert np.all(first.base == 0) and not first.updated.any()
    chain = optistrain.track(frames, update="previous", block=32, progress=False)
    assert list(chain.base) == [0] + list(range(11))
    every = optistrain.track(frames, update=4, block=32, progress=False)
    assert list(every.base) == [0, 0, 0, 0, 0, 4, 4, 4, 4, 8, 8, 8]
    disp = optistrain.track(frames, update="displacement", max_displacement=1.5, block=32, progress=False)
    moved = disp.updated.nonzero()[0]
    assert len(moved) >= 2
    for t in moved:  # each update happened when some point had moved >= 1.5 px since the base
        b = disp.base[t]
        assert np.linalg.norm(disp.u[t] - disp.u[b], axis=1)[disp.valid[t]].max() >= 1.5
    mm = optistrain.track(frames, update="displacement", max_displacement=0.015, scale=0.01, block=32,
                          progress=False)
    assert np.array_equal(mm.base, disp.base) and mm.scale == 0.01
    for t in (first, every, disp):
        assert final_rms(t, fields[:12]) < 0.05
    # chaining adds the sub-pixel bias of every frame-to-frame match (method.md §6)
    assert final_rms(first, fields[:12]) < final_rms(chain, fields[:12]) < 0.2


def test_long_translation_small_search():
    """0.3 px/frame for 60 frames (18 px) with a ±4 px search: points follow the material."""
    fields = [synthetic.Translation(0.3 * k, -0.15 * k) for k in range(60)]
    frames = synthetic.sequence(SHAPE, fields, noise=1.0, seed=5)  # a generator: read once
    t = optistrain.track(frames, block=32, step=16, search=4, update="auto", progress=False)
    assert len(t) == 60
    err = t.u - np.stack([synthetic.truth(f, t.points) for f in fields])
    assert rms(err[-1][t.valid[-1]]) <= 0.03
    # blocks that left the image on the right are flagged `outside` and follow their neighbours
    lost = ~t.valid[-1]
    assert lost.any() and np.all(t.status[-1][lost] != Status.ok)
    assert rms(err[-1][lost]) < 0.1  # not frozen: their estimate moved with the material


def test_lost_points_recover():
    """A patch of frames 10-12 is blanked: its points are flagged, predicted, then recovered."""
    fields = [synthetic.uniaxial(0.0004 * k, 0.3, center=CENTRE, translation=(0.35 * k, 0.2 * k))
              for k in range(25)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=9))
    for k in (10, 11, 12):
        frames[k] = frames[k].copy()
        frames[k][100:160, 100:160] = 120
    truth = np.stack([synthetic.truth(f, optistrain.grid.block_grid(SHAPE, 32, 16)[0]) for f in fields])
    # "auto" keeps frame 0 as base; with every=5 the blank frame 10 becomes a base, so the blanked
    # points stay lost (no texture in their base blocks) until the next update at frame 15
    # (a point lost when its base is updated keeps the error of its prediction at that moment)
    # The blocks that partly overlap the patch see its fixed edge and stay "valid" with a bias (up to
    # 0.7 px in the CSM mode, 1.2 px with IC-GN, which follows the edge further), and the blanked
    # points are predicted from them: the 0.3 px bound on that prediction holds in the CSM mode only
    # (with IC-GN and every=5 the blank frame 10 becomes a base and the lost points keep 0.44 px).
    for refine, update, back, bound in ((None, "auto", 13, 0.06), (None, 5, 16, 0.3),
                                        ("icgn", "auto", 13, 0.01)):
        t = optistrain.track(frames, block=32, step=16, search=4, update=update, refine=refine, progress=False)
        hit = np.all(np.abs(t.points + truth[11] - 130) < 14, axis=1)  # blocks inside the blank patch
        assert hit.any()
        assert not t.valid[11][hit].any()
        if refine is None:
            assert np.abs(t.u[11][hit] - truth[11][hit]).max() < 0.3    # predicted from the neighbours
        assert t.valid[back:, hit].all()                             # recovered
        assert rms((t.u[-1] - truth[-1])[hit]) < bound
        assert rms((t.u[-1] - truth[-1])[t.valid[-1]]) < bound


def test_threads_callback_and_stop(tensile):
    frames, _ = tensile
    frames = frames[:6]
    a = optistrain.track(frames, threads=1, progress=False)
    seen = []
    b = optistrain.track(frames, threads=2, progress=False, callback=lambda i, f: seen.append((i, f.u.copy())))
    assert np.array_equal(a.u, b.u) and np.array_equal(a.status, b.status)
    assert [i for i, _ in seen] == list(range(6))
    assert np.array_equal(seen[3][1], b.u[3])
    c = optistrain.track(frames, progress=False, callback=lambda i, f: i < 2)
    assert len(c) == 3 and not c.complete
    assert np.array_equal(c.u, a.u[:3])


def test_bad_arguments(tensile):
    frames = tensile[0][:3]
    with pytest.raises(ValueError, match="update"):
        optistrain.track(frames, update="sometimes", progress=False)
    with pytest.raises(ValueError, match="max_displacement"):
        optistrain.track(frames, update="displacement", progress=False)
    with pytest.raises(ValueError, match="single frame"):
        optistrain.track(frames[:1], progress=False)
    with pytest.raises(optistrain.FrameError, match="frame 2"):
        optistrain.track([frames[0], frames[1], frames[2][:200]], progress=False)


def _translation_series(folder, pattern):
    t = optistrain.track(folder, pattern=pattern, block=32, step=16, search=4, progress=False)
    k = np.arange(len(t))
    err = t.u - np.stack([0.05 * k, -0.05 * k], axis=1)[:, None, :]
    return t, [rms(err[i][t.valid[i]]) for i in range(len(t))]


def test_dic_challenge_sample1():
    t, errors = _translation_series(shared_data("dicc1_sample01"), "trxy_s2_*.tif")
    assert len(t) == 21 and t.names[0] == "trxy_s2_00.tif" and t.names[-1] == "trxy_s2_20.tif"
    assert max(errors) <= 0.02 and t.valid[-1].all()


def test_dic_challenge_sample2():
    t, errors = _translation_series(shared_data("dicc1_sample02"), "trs2_b8_*.tif")
    assert len(t) == 21 and max(errors) <= 0.2   # dark, low contrast: CSM ~0.6; measured 0.1925 (IC-GN)
    # measured 0.900 (0.818 without the retry of refused points, refine_retry=False)
    assert t.valid[-1].mean() > 0.88


def test_dic_challenge_sample15_eulerian_truth():
    folder = shared_data("dicc1_sample15")
    table = np.genfromtxt(folder / "CommandedDisplacementLineCut.csv", delimiter=",", names=True)
    files = [str(folder / n) for n in ("Reference.tif", "P200_K50_N2.tif", "P200_K400_N2.tif")]
    t = optistrain.track(optistrain.io.frames.ImageFolder(files, "sample 15"), block=32, step=32, search=12,
                         update="first", progress=False)
    rows = np.arange(len(table))
    for frame, column in ((1, "k50"), (2, "k400")):
        # the table is indexed by the deformed row: solve v = cmd(Y + v) at reference row Y
        y = t.points[:, 1]
        v = np.zeros_like(y)
        for _ in range(50):
            v = np.interp(y + v, rows, table[column])
        ok = t.valid[frame]
        assert ok.mean() > 0.6
        assert np.median(np.abs(t.u[frame][ok, 1] - v[ok])) < 0.03
        assert rms(np.column_stack([t.u[frame][ok, 0], 0 * v[ok]])) < 0.03


def test_calibration_scale_and_record(tensile):
    from optistrain.analysis.calibration import Calibration

    frames = tensile[0][:8]
    cal = Calibration.from_scale(0.01)   # 0.01 mm/px, no lens model: frames are used as they are
    a = optistrain.track(frames, update="displacement", max_displacement=0.015, calibration=cal, progress=False)
    b = optistrain.track(frames, update="displacement", max_displacement=1.5, progress=False)
    assert np.array_equal(a.base, b.base) and np.array_equal(a.u, b.u)
    assert a.scale == pytest.approx(0.01) and a.settings["calibration"]["units"] == "mm"


def test_refine_icgn_sequence(tmp_path):
    """IC-GN refinement in the tracker: much more accurate under strain; settings stored; resume exact."""
    fields, frames = strain_ramp(SHAPE)
    plain = optistrain.track(frames, block=32, step=16, search=4, refine=None, progress=False)
    refined = optistrain.track(frames, block=32, step=16, search=4, refine="icgn", progress=False)
    # measured: 0.035 px without, 0.005 px with the refinement
    assert final_rms(refined, fields) < 0.6 * final_rms(plain, fields)
    assert final_rms(refined, fields) < 0.01
    assert refined.settings["refine"] == "icgn" and refined.settings["shape"] == "affine"
    assert plain.settings["refine"] is None and "shape" not in plain.settings
    # with base updates (fractional offsets, gradient seeds since each base): an interrupted run resumed
    # with the same settings is identical to an uninterrupted one
    opts = dict(block=32, step=16, search=4, update=4, refine="icgn", progress=False)
    whole = optistrain.track(frames, **opts)
    assert final_rms(whole, fields) < 0.01
    out = tmp_path / "run.h5"
    part = optistrain.track(frames, out=out, callback=lambda t, f: t < 6, **opts)
    assert not part.complete and len(part) == 7
    with pytest.raises(ValueError, match="settings differ"):
        optistrain.track(frames, out=out, resume=True, **{**opts, "shape": "quadratic"})
    resumed = optistrain.track(frames, out=out, resume=True, **opts)
    assert resumed.complete
    for name in ("u", "score", "status", "base", "updated", "gradient"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(whole, name), err_msg=name)
    np.testing.assert_array_equal(optistrain.load(out).gradient, whole.gradient)


@pytest.mark.parametrize("update", ["first", 4])
def test_refined_track_gradient_and_shape_strain(update):
    """Track.gradient: the total shape-function gradient since frame 0, composed across base updates,
    against the exact uniaxial field (2 % x, Poisson 0.3, plus translation)."""
    fields, frames = strain_ramp(SHAPE)
    t = optistrain.track(frames, block=32, step=16, search=4, update=update, refine="icgn", progress=False)
    assert t.gradient.shape == (12, len(t.points), 2, 2) and np.isfinite(t.gradient).all()
    assert not t.gradient[0].any()
    assert (update == "first") == (t.updated.sum() == 0)
    for k in (5, 11):
        exact = np.array([[0.02 * k / 11, 0.0], [0.0, -0.006 * k / 11]])
        g = t.gradient[k][t.valid[k]]
        # measured: field mean within 1.2e-4, pointwise RMS 4.4-5.5e-4 (32 px subsets, noise 1 GL)
        np.testing.assert_allclose(g.mean(axis=0), exact, atol=2.5e-4)
        assert np.sqrt(np.mean((g - exact) ** 2)) < 1e-3
    sf = optistrain.strain(t, method="shape")
    assert sf.mean(sf.exx)[-1] == pytest.approx(0.02, abs=2.5e-4)
    assert t.field(11).gradient is t.gradient[11] or np.array_equal(t.field(11).gradient, t.gradient[11])
    plain = optistrain.track(frames[:3], block=32, step=16, search=4, refine=None, progress=False)
    assert plain.gradient is None
    with pytest.raises(ValueError, match="shape-function gradient"):
        optistrain.strain(plain, method="shape")


def test_icgn_start_from_the_prediction():
    """icgn_start = "prediction" (the default): IC-GN from the predicted sub-pixel displacement, no
    CSM search, for the points refined in the previous frame against the same base; the result moves
    by the order of IC-GN's tolerance (1e-3 px) from searching every frame, for every thread count."""
    fields, frames = strain_ramp(SHAPE)
    opts = dict(block=32, step=16, search=4, update=4, refine="icgn", progress=False)
    started = optistrain.track(frames, **opts)
    searched = optistrain.track(frames, icgn_start="search", **opts)
    assert started.settings["icgn_start"] == "prediction" and searched.settings["icgn_start"] == "search"
    assert searched.timing["started"] == 0
    # frames 2-4, 6-8, 10 and 11 start from the prediction (1, 5 and 9 are a base's first): measured
    # every point of them
    assert started.timing["started"] == 8 * len(started.points)
    np.testing.assert_array_equal(started.valid, searched.valid)
    # measured 1.7e-4 px
    assert np.abs(started.u - searched.u)[started.valid].max() < 2.5e-4
    assert final_rms(started, fields) < 0.01
    two = optistrain.track(frames, threads=2, **opts)
    np.testing.assert_array_equal(two.u, started.u)
    np.testing.assert_array_equal(two.gradient, started.gradient)


def test_icgn_start_searches_where_the_prediction_misses():
    """A jump of 2.6 px that the prediction cannot know: IC-GN from the prediction fails (it may move
    1 px from its start), those points are searched as before and none is lost (no re-search)."""
    xs = [0.3 * k for k in range(5)] + [1.2 + 0.3 + 2.6 + 0.3 * k for k in range(4)]
    fields = [synthetic.Translation(x, 0.0) for x in xs]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    opts = dict(block=32, step=16, search=4, update="first", refine="icgn", research=None, progress=False)
    started = optistrain.track(frames, **opts)
    searched = optistrain.track(frames, icgn_start="search", **opts)
    np.testing.assert_array_equal(started.valid, searched.valid)
    assert started.valid[5].mean() > 0.9
    truth = np.array([xs[5], 0.0])
    assert rms((started.u[5] - truth)[started.valid[5]]) < 0.008  # measured 0.0054 px
    assert np.abs(started.u - searched.u)[started.valid].max() < 1.7e-4  # measured 1.1e-4 px
    # the prediction misses by 2.6 px in frames 5 (the jump) and 6 (the velocity it implies); frames
    # 2-4, 7 and 8 start from it
    textured = int(started.valid[2].sum())
    assert 0.9 * 5 * textured <= started.timing["started"] <= 5 * textured


def test_icgn_track_stays_locked_under_large_strain():
    """15 % uniaxial strain (Poisson 0.4) over 31 frames with a base update every 5 frames: the
    rigid-block CSM loses sub-pixel accuracy (measured 0.23 px RMS at the end), IC-GN stays at the
    noise level (0.006 px) and its total gradient, composed over 6 updates, is exact to ~1e-4."""
    shape = (384, 384)
    centre = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
    fields = [synthetic.uniaxial(0.15 * k / 30, 0.4, center=centre) for k in range(31)]
    frames = list(synthetic.sequence(shape, fields, noise=1.0, seed=5))
    opts = dict(block=32, step=16, search=4, update=5, progress=False)
    plain = optistrain.track(frames, refine=None, **opts)
    refined = optistrain.track(frames, refine="icgn", **opts)
    assert refined.updated.sum() == 6
    assert final_rms(refined, fields) < 0.01 < 0.1 < final_rms(plain, fields)
    ok = refined.valid[-1]
    assert ok.mean() > 0.75  # the rest has left the 384 px frame
    np.testing.assert_allclose(refined.gradient[-1][ok].mean(axis=0), [[0.15, 0.0], [0.0, -0.06]], atol=3e-4)


def test_resume_a_file_written_before_a_setting_existed(tmp_path):
    """A results file whose stored settings predate `prefilter` resumes when prefilter is 0 (what it was
    computed with), and is refused with another value."""
    import h5py
    import json

    fields = [synthetic.Translation(0.3 * k, 0.1 * k) for k in range(6)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    opts = dict(block=32, step=16, search=4, progress=False)
    whole = optistrain.track(frames, **opts)
    out = tmp_path / "old.h5"
    optistrain.track(frames, out=out, callback=lambda t, f: t < 2, **opts)
    with h5py.File(out, "r+") as h5:
        settings = json.loads(h5.attrs["settings"])
        del settings["prefilter"]
        h5.attrs["settings"] = json.dumps(settings, sort_keys=True)
    with pytest.raises(ValueError, match="prefilter"):
        optistrain.track(frames, out=out, resume=True, prefilter=1.0, **opts)
    resumed = optistrain.track(frames, out=out, resume=True, **opts)
    np.testing.assert_array_equal(resumed.u, whole.u)


@pytest.mark.parametrize("refine", ["icgn", None])
def test_resume_a_file_written_before_icgn_start(tmp_path, refine):
    """A file stored before `icgn_start` existed was computed with the search every frame: it resumes
    with icgn_start='search' (identical to an uninterrupted run), also when the option is left out,
    and is refused when 'prediction' is asked for."""
    import h5py
    import json

    fields = [synthetic.Translation(0.3 * k, 0.1 * k) for k in range(6)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    opts = dict(block=32, step=16, search=4, refine=refine, progress=False)
    whole = optistrain.track(frames, icgn_start="search", **opts)
    out = tmp_path / "old.h5"
    optistrain.track(frames, out=out, callback=lambda t, f: t < 3, icgn_start="search", **opts)
    with h5py.File(out, "r+") as h5:
        settings = json.loads(h5.attrs["settings"])
        del settings["icgn_start"]
        h5.attrs["settings"] = json.dumps(settings, sort_keys=True)
    with pytest.raises(ValueError, match="icgn_start: stored 'search', now 'prediction'"):
        optistrain.track(frames, out=out, resume=True, icgn_start="prediction", **opts)
    resumed = optistrain.track(frames, out=out, resume=True, **opts)
    np.testing.assert_array_equal(resumed.u, whole.u)
    if refine is not None:
        np.testing.assert_array_equal(resumed.gradient, whole.gradient)


def test_a_callback_cannot_change_the_run():
    fields = [synthetic.uniaxial(0.002 * k, 0.3, center=CENTRE) for k in range(5)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    opts = dict(block=32, step=16, search=4, update=2, refine="icgn", progress=False)

    def vandal(t, f):
        f.u[:] = 7.0
        f.gradient[:] = 0.3
        f.status[:] = 5

    np.testing.assert_array_equal(optistrain.track(frames, callback=vandal, **opts).gradient,
                                  optistrain.track(frames, **opts).gradient)
