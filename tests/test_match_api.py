"""The match / similarity_map contract: shapes, CSM values, flags, options, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import Status, synthetic
from conftest import rms


def direct_csm(a: np.ndarray, b: np.ndarray, k: float) -> float:
    """method.md §3 written out literally, in float64."""
    a, b = a.astype(np.float64).ravel(), b.astype(np.float64).ravel()
    ta, tb = a - a.mean(), b - b.mean()
    r = (ta @ tb) / np.sqrt((ta @ ta) * (tb @ tb))
    nmse = np.sum((a - b) ** 2) / (ta @ ta)
    return r / (1.0 + k * nmse)


def test_result_shapes_and_types(shifted_pair):
    ref, cur, _ = shifted_pair
    f = optistrain.match(ref, cur, block=32, step=16, search=6)
    rows, cols = f.grid_shape
    n = rows * cols
    assert f.points.shape == (n, 2) and f.points.dtype == np.float64
    assert f.u.shape == (n, 2) and f.u.dtype == np.float64
    assert f.score.shape == (n,) and f.status.shape == (n,) and f.valid.dtype == bool
    assert np.isfinite(f.u).all() and np.isfinite(f.score).all()
    # Row-major grid: x varies along a row, y down the columns, spacing = step.
    grid = f.grid(f.points)
    assert np.all(np.diff(grid[..., 0], axis=1) == 16) and np.all(np.diff(grid[..., 1], axis=0) == 16)
    assert f.settings["block"] == 32 and f.units == "px"


def test_default_block_and_step_follow_image_size():
    small = np.zeros((600, 800), np.uint8)
    assert optistrain.grid.default_block(small.shape) == 16
    assert optistrain.grid.default_block((1500, 1500)) == 32
    assert optistrain.grid.default_block((2500, 2500)) == 64
    ref, cur = synthetic.pair((256, 256), field=synthetic.Translation(0.5, 0.5), seed=1)
    f = optistrain.match(ref, cur, search=3)
    assert f.settings["block"] == 16 and f.settings["step"] == 8


@pytest.mark.parametrize("k", [0.0, 0.2, 1.0])
def test_similarity_map_equals_direct_sums(shifted_pair, k):
    ref, cur, _ = shifted_pair
    x, y, block, search = 150.5, 170.5, 32, 5
    s = optistrain.similarity_map(ref, cur, point=(x, y), block=block, search=search, k=k)
    x0, y0 = int(x - 15.5), int(y - 15.5)
    a = ref[y0:y0 + block, x0:x0 + block]
    for dy in range(-search, search + 1):
        for dx in range(-search, search + 1):
            b = cur[y0 + dy:y0 + dy + block, x0 + dx:x0 + dx + block]
            assert s[dy + search, dx + search] == pytest.approx(direct_csm(a, b, k), rel=1e-5, abs=2e-6)
    # The peak is the integer displacement nearest the truth (2.35, -1.6).
    dy, dx = np.unravel_index(np.argmax(s), s.shape)
    assert (dx - search, dy - search) == (2, -2)


def test_similarity_map_marks_candidates_outside_the_image(shifted_pair):
    ref, cur, _ = shifted_pair
    s = optistrain.similarity_map(ref, cur, point=(17.5, 100.5), block=32, search=4)
    assert np.isnan(s[:, :2]).all() and np.isfinite(s[:, 2:]).all()  # dx = -4, -3 leave the image


def test_textureless_blocks_are_flagged_not_nan():
    ref, cur = synthetic.pair((256, 256), field=synthetic.Translation(1.2, 0.4), seed=2)
    ref[:, :96] = 120  # flat left part in both images
    cur[:, :96] = 120
    f = optistrain.match(ref, cur, block=32, step=16, search=4)
    flat = f.points[:, 0] + 16 < 96
    assert np.all(f.status[flat] == Status.low_texture)
    assert not f.valid[flat].any()
    assert np.isfinite(f.u).all() and np.isfinite(f.score).all()
    textured = f.points[:, 0] - 16 > 100
    assert f.valid[textured].all()
    with pytest.raises(ValueError, match="no texture"):
        optistrain.similarity_map(ref, cur, point=(40.5, 100.5), block=32)


def test_noise_only_blocks_get_low_score():
    rng = np.random.default_rng(0)
    ref = rng.normal(128, 3, (256, 256)).astype(np.float32)
    cur = rng.normal(128, 3, (256, 256)).astype(np.float32)  # unrelated noise: nothing to match
    f = optistrain.match(ref, cur, block=32, step=16, search=4, outliers=None)
    assert np.mean(f.status == Status.low_score) > 0.9


def test_results_do_not_depend_on_thread_count(shifted_pair):
    ref, cur, _ = shifted_pair
    for strategy in ("full", "propagate"):
        one = optistrain.match(ref, cur, block=32, step=16, search=8, strategy=strategy, threads=1)
        two = optistrain.match(ref, cur, block=32, step=16, search=8, strategy=strategy, threads=2)
        three = optistrain.match(ref, cur, block=32, step=16, search=8, strategy=strategy, threads=3)
        for other in (two, three):
            np.testing.assert_array_equal(one.u, other.u)
            np.testing.assert_array_equal(one.score, other.score)
            np.testing.assert_array_equal(one.status, other.status)


@pytest.mark.parametrize("block, step", [(32, 16), (32, 8), (30, 10), (32, 12)])
def test_shared_cell_search_equals_per_point_search(shifted_pair, block, step):
    # strategy="full" shares correlations between overlapping blocks (when block is a multiple
    # of step); giving explicit zero search centres takes the plain per-point path.
    ref, cur, _ = shifted_pair
    raw = dict(block=block, step=step, search=6, outliers=None, smooth=0)
    shared = optistrain.match(ref, cur, **raw)
    plain = optistrain.match(ref, cur, search_centres=np.zeros((len(shared.points), 2)), **raw)
    np.testing.assert_array_equal(shared.status, plain.status)
    np.testing.assert_allclose(shared.u, plain.u, atol=1e-4)
    np.testing.assert_allclose(shared.score, plain.score, atol=1e-5)


def test_same_inputs_same_outputs(shifted_pair):
    ref, cur, _ = shifted_pair
    a = optistrain.match(ref, cur, block=32, step=16, search=6)
    b = optistrain.match(ref, cur, block=32, step=16, search=6)
    np.testing.assert_array_equal(a.u, b.u)


def test_roi_only_measures_blocks_inside(shifted_pair):
    ref, cur, field = shifted_pair
    roi = np.zeros(ref.shape, bool)
    roi[100:300, 50:250] = True
    f = optistrain.match(ref, cur, block=32, step=16, search=6, roi=roi)
    cx, cy = np.floor(f.points + 0.5).astype(int).T
    inside = roi[cy, cx]
    assert np.all(f.status[~inside] == Status.outside)
    assert f.valid[inside].all()
    assert rms(f.u[inside] - synthetic.truth(field, f.points[inside])) < 0.03


def test_search_centres_follow_a_prediction():
    field = synthetic.Translation(20.3, -14.6)
    ref, cur = synthetic.pair((320, 320), field=field, seed=4)
    f = optistrain.match(ref, cur, block=32, step=16, search=3)  # the true peak is out of reach
    assert f.valid.mean() < 0.5
    predicted = np.tile([20.0, -15.0], (len(f.points), 1))
    g = optistrain.match(ref, cur, block=32, step=16, search=3, search_centres=predicted)
    inside = g.valid
    assert inside.mean() > 0.7
    assert rms(g.u[inside] - synthetic.truth(field, g.points[inside])) < 0.03


def test_local_corruption_is_flagged_or_replaced():
    field = synthetic.Translation(3.3, 1.1)
    ref, cur = synthetic.pair((320, 320), field=field, seed=6)
    cur = cur.copy()
    cur[150:170, 150:170] = np.random.default_rng(1).integers(0, 255, (20, 20))  # local corruption
    f = optistrain.match(ref, cur, block=32, step=16, search=8, outliers="median", smooth=0, refine=None)
    assert np.all(np.abs(f.u[f.valid] - [3.3, 1.1]) < 0.3)
    assert np.sum(~f.valid) >= 4  # the blocks that are mostly corruption
    # The defaults (IC-GN, with the neighbour-seeded retry of refused points, then the half-size
    # subsets' try) may recover a block the corruption covers partly (ZNCC >= min_zncc), within the
    # same 0.3 px; the blocks whose centre it covers stay refused.
    d = optistrain.match(ref, cur, block=32, step=16, search=8, outliers="median")
    assert np.all(np.abs(d.u[d.valid] - [3.3, 1.1]) < 0.3) and np.sum(~d.valid) >= 2


def planted_field(value=(2.0, -1.0), rows=9, cols=11):
    """A uniform valid field with three planted outliers, and a low-texture hole."""
    u = np.tile(np.asarray(value, float), (rows * cols, 1))
    status = np.zeros(rows * cols, np.uint8)
    planted = [12, 50, 97]
    u[planted] += [[5.0, 0.0], [0.0, -4.0], [3.0, 3.0]]
    status[30] = Status.low_texture
    u[30] = [100.0, 100.0]  # must be neither used nor changed
    points = np.zeros((rows * cols, 2))
    return optistrain.Field(points, u, np.ones(rows * cols), status, (rows, cols)), planted


@pytest.mark.parametrize("method", ["rms", "median"])
def test_planted_outliers_are_replaced_exactly(method):
    field, planted = planted_field()
    out = optistrain.filters.replace_outliers(field, method)
    assert sorted(np.flatnonzero(out.status == Status.replaced)) == planted
    np.testing.assert_allclose(out.u[planted], [[2.0, -1.0]] * 3, atol=1e-12)
    assert out.status[30] == Status.low_texture and np.all(out.u[30] == 100.0)
    keep = np.setdiff1d(np.arange(len(out.u)), planted + [30])
    np.testing.assert_array_equal(out.u[keep], field.u[keep])
    assert not np.any(field.status == Status.replaced)  # the input is not modified


def test_smoothing_keeps_linear_fields_and_ignores_invalid_points():
    rows, cols = 8, 10
    r, c = np.mgrid[0:rows, 0:cols]
    u = np.column_stack([0.3 * c.ravel() - 0.1 * r.ravel() + 1.0, 0.05 * r.ravel()])
    status = np.zeros(rows * cols, np.uint8)
    status[[0, 33, 34]] = Status.outside
    u[[0, 33, 34]] = 50.0
    field = optistrain.Field(np.zeros((rows * cols, 2)), u.copy(), np.ones(rows * cols), status, (rows, cols))
    out = optistrain.filters.smooth(field, sigma=1.0)
    valid = status == 0
    np.testing.assert_allclose(out.u[valid], u[valid], atol=1e-9)
    np.testing.assert_array_equal(out.u[~valid], u[~valid])


def test_smoothing_reduces_random_error(shifted_pair):
    ref, cur, field = shifted_pair
    errs = []
    for sigma in (0.0, 0.5, 1.0):
        f = optistrain.match(ref, cur, block=32, step=16, search=6, smooth=sigma)
        errs.append(rms(f.u[f.valid] - synthetic.truth(field, f.points[f.valid])))
    assert errs[2] < errs[1] < errs[0]


def test_uint16_and_float_inputs_agree(shifted_pair):
    ref, cur, _ = shifted_pair
    base = optistrain.match(ref, cur, block=32, step=16, search=6)
    for dtype, scale in ((np.uint16, 256), (np.float32, 1 / 255), (np.float64, 1.0)):
        f = optistrain.match((ref * float(scale)).astype(dtype), (cur * float(scale)).astype(dtype), block=32, step=16,
                             search=6)
        np.testing.assert_allclose(f.u, base.u, atol=2e-3)


# --- bad input: a clear error naming what was expected -----------------------------------

GOOD = np.zeros((64, 64), np.uint8)


@pytest.mark.parametrize(
    "ref, cur, error, message",
    [
        (GOOD.tolist(), GOOD, TypeError, "numpy array"),
        (GOOD.astype(np.int32), GOOD, TypeError, "dtype"),
        (GOOD.astype(bool), GOOD, TypeError, "dtype"),
        (np.zeros((64, 64, 3), np.uint8), GOOD, ValueError, "colour"),
        (np.zeros((2, 64, 64), np.uint8), GOOD, ValueError, "2-D"),
        (np.zeros((0, 64), np.uint8), GOOD, ValueError, "empty"),
        (GOOD, np.zeros((64, 65), np.uint8), ValueError, "same shape"),
        (np.full((64, 64), np.nan, np.float32), GOOD, ValueError, "NaN"),
        (GOOD, np.full((64, 64), np.inf), ValueError, "NaN or infinite"),
    ],
)
def test_bad_images(ref, cur, error, message):
    with pytest.raises(error, match=message):
        optistrain.match(ref, cur, block=16)


@pytest.mark.parametrize(
    "options, error, message",
    [
        (dict(block=0), ValueError, "block"),
        (dict(block=200), ValueError, "does not fit"),
        (dict(block=2.5), TypeError, "block"),
        (dict(step=0), ValueError, "step"),
        (dict(search=-1), ValueError, "search"),
        (dict(k=-1.0), ValueError, "k"),
        (dict(k=float("nan")), ValueError, "k"),
        (dict(subpixel="spline"), ValueError, "subpixel"),
        (dict(fit_window=4), ValueError, "fit_window"),
        (dict(strategy="pyramid"), ValueError, "strategy"),
        (dict(outliers="mad"), ValueError, "outliers"),
        (dict(smooth=-1), ValueError, "smooth"),
        (dict(threads=0), ValueError, "threads"),
        (dict(roi=np.ones((10, 10), bool)), ValueError, "roi"),
        (dict(roi=np.ones((128, 128), np.uint8)), TypeError, "roi"),
        (dict(roi=np.zeros((128, 128), bool)), ValueError, "roi selects no pixel"),
        (dict(search_centres=np.zeros((3, 2))), ValueError, "search_centres"),
        (dict(search_centres=np.zeros((1, 2)), strategy="propagate"), ValueError, "search_centres"),
    ],
)
def test_bad_settings(options, error, message):
    ref, cur = synthetic.pair((128, 128), field=synthetic.Translation(1, 1), seed=0)
    with pytest.raises(error, match=message):
        optistrain.match(ref, cur, **{"block": 16, **options})


def test_tiny_image_with_one_block():
    ref, cur = synthetic.pair((20, 20), field=synthetic.Translation(0.5, 0.0), seed=0)
    f = optistrain.match(ref, cur, block=16, search=2)
    assert f.grid_shape == (1, 1) and np.isfinite(f.u).all()


def test_crop_to_points_puts_the_grid_on_another_codes_points():
    from optistrain.analysis.grid import block_grid, crop_to_points, indices_of

    xs, ys = 61 + 35 * np.arange(8), 40 + 35 * np.arange(5)
    pts = np.array([(x, y) for y in ys for x in xs], dtype=np.float64)
    rows, cols = crop_to_points((260, 400), pts, 27, 35)
    centres, _ = block_grid((rows.stop - rows.start, cols.stop - cols.start), 27, 35)
    shifted = {(x + cols.start, y + rows.start) for x, y in centres}
    assert all((x, y) in shifted for x, y in pts)
    at = indices_of(centres + [cols.start, rows.start], pts)
    np.testing.assert_array_equal(centres[at] + [cols.start, rows.start], pts)
    with pytest.raises(ValueError, match="not one of the points"):
        indices_of(centres, [[0.25, 0.0]])
    with pytest.raises(ValueError, match="no crop"):
        crop_to_points((260, 400), pts + 0.5, 27, 35)  # odd blocks have integer centres
    with pytest.raises(ValueError, match="empty"):
        crop_to_points((260, 400), np.zeros((0, 2)), 27, 35)
    with pytest.raises(ValueError, match="finite"):
        crop_to_points((260, 400), [[np.nan, 40.0]], 27, 35)
