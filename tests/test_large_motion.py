"""Large motion in sequences: lost points searched again (``research``) and strain only where a point
has neighbour support (``strain_support``), against exact ground truth and on a real tension test."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile
from scipy import ndimage

import optistrain
from optistrain import Status, synthetic

from conftest import rms, shared_data

SHAPE = (256, 256)
BLOCK = 32
# 15 px per frame, beyond the ±4 px search of a sequence, with turns: at frames 3 and 4 the velocity
# prediction is 20 and 30 px off (the window lies outside the image for points near the top).
ZIGZAG = [(0, 0), (15, -10), (30, -20), (45, -10), (30, 0), (15, 10), (0, 20)]


@pytest.fixture(scope="module")
def zigzag():
    fields = [synthetic.Translation(x, y) for x, y in ZIGZAG]
    return list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=4)), fields


def inside_throughout(points, fields) -> np.ndarray:
    """Points whose block stays inside the image in every frame (the others may leave it)."""
    half = (BLOCK - 1) / 2
    pos = points[None] + np.stack([synthetic.truth(f, points) for f in fields])
    return np.all((pos >= half) & (pos <= np.array([SHAPE[1], SHAPE[0]]) - 1 - half), axis=(0, 2))


def test_large_translation_tracked_with_the_defaults(zigzag):
    frames, fields = zigzag
    t = optistrain.track(frames, block=BLOCK, step=16, progress=False)
    truth = np.stack([synthetic.truth(f, t.points) for f in fields])
    inside = inside_throughout(t.points, fields)
    assert inside.sum() > 100
    assert t.valid[:, inside].all()
    # README: 0.035 px final RMS on the tensile sequence; measured here <= 0.014 px in every frame
    for k in range(1, len(t)):
        assert rms((t.u[k] - truth[k])[inside]) <= 0.05, k
    # the points measured again are few compared with n points x 6 frames at ±64 px
    assert 0 < t.timing["researched"] < 8 * len(t.points)
    # without the re-search the ±4 px search loses nearly every point from frame 1 on
    plain = optistrain.track(frames, block=BLOCK, step=16, progress=False, research=None)
    assert plain.valid[1:, inside].mean() < 0.05
    assert plain.timing["researched"] == 0


def test_widen_only_and_icgn(zigzag):
    frames, fields = zigzag
    truth = np.stack([synthetic.truth(f, optistrain.grid.block_grid(SHAPE, BLOCK, 16)[0]) for f in fields])
    widen = optistrain.track(frames, block=BLOCK, step=16, progress=False, research="widen")
    inside = inside_throughout(widen.points, fields)
    assert widen.valid[:, inside].mean() > 0.97  # two points stay lost for two frames after the turn
    ok = widen.valid & inside
    assert all(rms((widen.u[k] - truth[k])[ok[k]]) <= 0.05 for k in range(1, len(widen)))
    refined = optistrain.track(frames, block=BLOCK, step=16, progress=False, refine="icgn")
    assert refined.valid[:, inside].all()
    # README: IC-GN sequences 0.005 px RMS, mean total gradient exact to 1e-4; measured here
    # <= 0.0053 px and <= 9.4e-5 in every frame (the re-searched points' shapes merged correctly)
    assert all(rms((refined.u[k] - truth[k])[inside]) <= 0.0075 for k in range(1, len(refined)))
    assert np.abs(refined.gradient[:, inside].mean(axis=1)).max() <= 1.5e-4  # a translation


def test_nothing_lost_nothing_searched_again():
    """An easy sequence (all points stay in view, 0.2 px per frame): no point is measured twice, and
    the result is that of a run without the re-search."""
    c = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    fields = [synthetic.uniaxial(0.02 * k / 11, 0.3, center=c, translation=(0.1 * k, 0.15 * k)) for k in range(12)]
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    on = optistrain.track(frames, block=BLOCK, step=16, progress=False)
    off = optistrain.track(frames, block=BLOCK, step=16, progress=False, research=None)
    assert on.valid.all()
    assert on.timing["researched"] == 0
    np.testing.assert_array_equal(on.u, off.u)
    np.testing.assert_array_equal(on.status, off.status)


def test_research_threads_and_resume(zigzag, tmp_path):
    frames, _ = zigzag
    opts = dict(block=BLOCK, step=16, progress=False)
    one = optistrain.track(frames, threads=1, **opts)
    two = optistrain.track(frames, threads=2, **opts)
    for name in ("u", "score", "status"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))
    # stopped after frame 3; frame 4 (30 px off its prediction) needs the stored statuses of frame 3
    out = tmp_path / "run.h5"
    part = optistrain.track(frames, out=out, callback=lambda t, f: t < 3, **opts)
    assert len(part) == 4 and not part.complete
    resumed = optistrain.track(frames, out=out, resume=True, **opts)
    for name in ("u", "score", "status"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(one, name))
    with pytest.raises(ValueError, match="research"):
        optistrain.track(frames, out=out, resume=True, research="widen", **opts)


def test_paper_preset_does_not_search_again(zigzag):
    frames, _ = zigzag
    t = optistrain.track(frames[:3], optistrain.Settings.paper(), block=BLOCK, step=16, search=4, progress=False)
    assert t.timing["researched"] == 0
    assert optistrain.Settings.paper().track.research is None
    assert optistrain.Settings.paper().run.strain_support == 0.0


# ---------------------------------------------------------------------------------------------
# muDIC uniaxial tension test (../shared/data/mudic_uniaxial_tension, every 10th camera frame):
# the moving end travels about 15 px per step, 140 px in all; no ground truth.

def specimen_widths(image: np.ndarray, rows) -> list[int]:
    """Width (px) of the speckled specimen around each of `rows` (rows y-5..y+5): from the first to
    the last column whose 9 x 9 grey-level standard deviation, averaged over those rows, exceeds 15
    grey levels (the smooth background stays below 8, the speckle above 30)."""
    a = image.astype(np.float64)
    m = ndimage.uniform_filter(a, 9)
    s = np.sqrt(np.maximum(ndimage.uniform_filter(a * a, 9) - m * m, 0.0))
    widths = []
    for y in rows:
        on = np.flatnonzero(s[y - 5:y + 5].mean(axis=0) > 15)
        widths.append(int(on[-1] - on[0] + 1))
    return widths


@pytest.fixture(scope="module")
def mudic():
    """Runs of the folder in both modes: IC-GN (the default) and the CSM fits (``refine=None``),
    each with the defaults, a hand-tuned ±16 search and the ±4 search without re-search."""
    folder = shared_data("mudic_uniaxial_tension")
    runs = {}
    for mode, refine in (("", "auto"), ("csm ", None)):
        runs[mode + "default"] = optistrain.track(folder, refine=refine, progress=False)
        runs[mode + "search 16"] = optistrain.track(folder, refine=refine, search=16, research=None, progress=False)
        runs[mode + "search 4"] = optistrain.track(folder, refine=refine, research=None, progress=False)
    return folder, runs


def textured_valid_fraction(t, in_view: bool = True) -> float:
    """Fraction of the textured points (frame 0 neither low_texture nor outside) valid in the last
    frame; `in_view`: only points with Y >= 180 px, whose material is still in the image (the end
    travels 140 px upwards, and a block reaches 16 px above its centre: the material above
    Y = 156 px has left the frame, and what matches there can only be spurious)."""
    textured = ~np.isin(t.status[0], (int(Status.low_texture), int(Status.outside)))
    if in_view:
        textured &= t.points[:, 1] >= 180
    return float(t.valid[-1][textured].mean())


@pytest.mark.parametrize("mode", ["", "csm "])
def test_mudic_default_tracks_what_a_wide_search_tracks(mudic, mode):
    _, runs = mudic
    frac = {name: textured_valid_fraction(runs[mode + name]) for name in ("default", "search 16", "search 4")}
    # measured, CSM / IC-GN: default 0.3944 / 0.3781, search 16 0.3930 / 0.3781, search 4 without
    # re-search 0.188 / 0.166 (the rest of the textured points is the smooth background beside the
    # specimen, low_score in every run, and the neck, where the blocks decorrelate)
    assert frac["default"] >= (0.995 if mode == "" else 1.0) * frac["search 16"]
    assert frac["search 4"] < 0.6 * frac["search 16"]
    # over all textured points (the figures: 18 % against 37 %) search 16 keeps a few
    # spurious matches of points that have left the image: measured 0.366 against 0.368 (CSM)
    assert (textured_valid_fraction(runs[mode + "default"], False)
            >= 0.98 * textured_valid_fraction(runs[mode + "search 16"], False))
    assert runs[mode + "default"].timing["researched"] > 0


def test_mudic_icgn_recovers_refused_points(mudic):
    """IC-GN's refused points retried from their neighbours' solution (refine_retry,
    optistrain.analysis.tracking.retry): textured points valid in the last frame 0.341 without the
    retry, 0.3514 with it (in view 0.367 -> 0.3781; the CSM mode 0.367 and 0.394: what is left is
    mostly blocks on the smooth background or straddling the specimen's moving edge)."""
    _, runs = mudic
    t = runs["default"]
    assert textured_valid_fraction(t, False) >= 0.345 and textured_valid_fraction(t) >= 0.372
    assert t.timing["recovered"] > 0 and runs["csm default"].timing["recovered"] == 0


def test_mudic_strain_has_no_isolated_outliers(mudic):
    """The strain in the last frame stays within what the specimen's necked width allows.

    The width of the speckled gauge section, read from the images alone (``specimen_widths``), is
    ~244 px in frame 0 and narrows to ~200 px at the neck in the last frame: a transverse strain
    e_w ~ -0.18 across the neck. The lateral strain of the DIC map cannot exceed it much, and with
    volume conserved in plastic flow (thickness contracting like the width) the axial strain is at
    most (1 + e_w)^-2 - 1 ~ 0.48. The 99th percentiles of |exx| and |eyy| over the valid points
    must stay within these; in the CSM mode the ±4 px search without re-search and without the support rule breaks
    the axial bound (isolated points beside lost ones read up to several hundred per cent)."""
    folder, runs = mudic
    first, last = (tifffile.imread(folder / f"ut_{k}.tif") for k in (151, 236))
    rows = range(300, 1701, 25)
    e_w = min(specimen_widths(last, rows)) / np.median(specimen_widths(first, rows)) - 1.0
    assert -0.25 < e_w < -0.1  # measured -0.18
    lateral, axial = -e_w, (1.0 + e_w) ** -2 - 1.0

    def p99(t, support):
        e = optistrain.strain(t.field(len(t) - 1), support=support)
        return np.percentile(np.abs(e.exx[e.valid]), 99), np.percentile(np.abs(e.eyy[e.valid]), 99)

    exx, eyy = p99(runs["default"], 0.5)
    assert exx <= lateral and eyy <= axial  # measured 0.090 and 0.197 (IC-GN)
    exx, eyy = p99(runs["csm default"], 0.5)
    assert exx <= lateral and eyy <= axial  # measured 0.104 and 0.376 (0.106 and 0.347 before shift_tolerance 0.05)
    # IC-GN refuses the wrong matches of the narrow search (they are lost, not outliers): measured
    # 0.095 and 0.214 without the support rule
    exx4, eyy4 = p99(runs["search 4"], 0.0)
    assert exx4 <= lateral and eyy4 <= axial
    assert p99(runs["csm search 4"], 0.0)[1] > axial  # measured 0.65 (max 7.6)
    exx4, eyy4 = p99(runs["csm search 4"], 0.5)
    assert exx4 <= lateral and eyy4 <= axial  # measured 0.095 and 0.244: the support rule alone
