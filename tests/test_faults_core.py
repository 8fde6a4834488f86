"""Regression tests of the fault campaign on the C++ core (issue 14): each hostile input that once
crashed, hung, overflowed or silently ruined a field now gives a clear one-line error or an
explicit status, and the field itself where the input is legitimate (checked against the clean
result or the ground truth, not just for running)."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.native import core as _core
from optistrain.analysis.grid import block_grid

FLT_MAX = float(np.finfo(np.float32).max)
SHIFT = (1.3, -0.7)


@pytest.fixture(scope="module")
def pair():
    """A 128 x 128 8-bit pair translated by SHIFT (noise sigma 1)."""
    return synthetic.pair((128, 128), field=synthetic.Translation(*SHIFT), noise=1.0, seed=3)


@pytest.fixture(scope="module")
def random64():
    return (np.random.default_rng(0).random((64, 64)) * 255).astype(np.uint8)


def one_line(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message
    return message


def assert_same_field(a, b):
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.score, b.score)


# --- 1. out-of-range search centres (SIGSEGV: int overflow of centre +- half, then a wild read)

@pytest.mark.parametrize("value, kw", [(3e9, dict(search=4)), (-1e10, dict(search=4)),
                                       (3e9, dict(search=4, refine="icgn")), (2147483000, dict(search=1000)),
                                       (np.nan, dict(search=4)), (65.0, dict(search=4))])
def test_search_centres_out_of_range_is_a_clear_error(random64, value, kw):
    n = len(block_grid(random64.shape, 16, 8)[0])
    with pytest.raises(ValueError, match=r"search_centres must be a finite \(\d+, 2\) array with \|values\| <= 64 px"):
        optistrain.match(random64, random64, search_centres=np.full((n, 2), value), **kw)


def test_search_centres_at_the_image_size_are_accepted(random64):
    n = len(block_grid(random64.shape, 16, 8)[0])
    f = optistrain.match(random64, random64, search=4, search_centres=np.full((n, 2), 64.0))
    assert (f.status == int(optistrain.Status.outside)).all()  # nothing of the image is there


@pytest.mark.parametrize("centre", [2**31 - 1, -2**31, 2147483000, -2147483000])
def test_core_reports_outside_for_int32_extreme_search_centres(random64, centre):
    """Straight into the core (past the Python check): 64-bit window arithmetic, explicit status."""
    img = random64.astype(np.float32)
    centres, _ = block_grid(img.shape, 16, 8)
    s = _core.MatchSettings()
    s.block, s.search = 16, 1000
    _, score, status = _core.match_points(img, img, centres, np.full((len(centres), 2), centre, np.int32), None, s)
    assert (status == int(_core.Status.outside)).all()
    assert (score == 0).all()


def test_core_refuses_float_search_centres(random64):
    img = random64.astype(np.float32)
    centres, _ = block_grid(img.shape, 16, 8)
    with pytest.raises(ValueError, match="int32") as e:
        _core.match_points(img, img, centres, np.zeros((len(centres), 2)), None, _core.MatchSettings())
    one_line(e)


# --- 2. huge search windows (minutes, gigabytes, "vector larger than max_size()")

def test_search_beyond_the_image_is_clipped_to_it(pair):
    """Every window is clipped to the displacements the image allows (<= 128 - 16 px here), so a
    search of 5000 or 2^30 is exactly the search of 200: same field, bounded work and memory."""
    ref, cur = pair
    base = optistrain.match(ref, cur, search=200)
    for search in (5000, 2**30, 2**31 - 1):
        assert_same_field(optistrain.match(ref, cur, search=search), base)
    e = base.u[base.valid] - SHIFT
    assert base.valid.mean() > 0.9 and np.sqrt(np.mean(e ** 2)) < 0.05


@pytest.mark.parametrize("name", ["block", "step", "search", "threads", "seeds", "local_search"])
def test_integers_beyond_int32_are_clear_errors(pair, name):
    ref, cur = pair
    kw = {name: 2**31}
    if name in ("seeds", "local_search"):
        kw["strategy"] = "propagate"
    with pytest.raises(ValueError, match=f"{name} must be <= 2147483647, got 2147483648") as e:
        optistrain.match(ref, cur, **kw)
    one_line(e)


def test_similarity_map_search_is_bounded_by_the_image(pair):
    ref, cur = pair
    with pytest.raises(ValueError, match="search must be <= 128") as e:
        optistrain.similarity_map(ref, cur, (64, 64), block=16, search=5000)
    one_line(e)
    s = optistrain.similarity_map(ref, cur, (64, 64), block=16, search=128)
    assert s.shape == (257, 257)
    assert np.nanargmax(s) == np.ravel_multi_index((128 - 1, 128 + 1), s.shape)  # the integer shift (1, -1)


def test_absurd_thread_count_is_capped_and_changes_nothing(pair):
    ref, cur = pair
    assert_same_field(optistrain.match(ref, cur, threads=2**31 - 1), optistrain.match(ref, cur, threads=1))


# --- 3. grey levels of any finite magnitude, hot pixels

@pytest.mark.parametrize("factor", [2.0 ** 60, 2.0 ** -100])
@pytest.mark.parametrize("refine", [None, "icgn"])
def test_power_of_two_grey_scale_gives_the_same_bits(pair, factor, refine):
    """CSM and ZNSSD are scale-free and so is their evaluation: float images scaled by a power of two
    (exact) give the uint8 images' field bit for bit."""
    ref, cur = pair
    base = optistrain.match(ref, cur, refine=refine)
    scaled = optistrain.match(ref.astype(np.float32) * np.float32(factor), cur.astype(np.float32) * np.float32(factor),
                              refine=refine)
    assert_same_field(scaled, base)


@pytest.mark.parametrize("make", [
    lambda a: a.astype(np.float32) * np.float32(1e10),
    lambda a: a.astype(np.float32) * np.float32(1e-30),
    lambda a: a.astype(np.float64) * 1e300,
    lambda a: a.astype(np.float64) * 1e-300,
], ids=["f32*1e10", "f32*1e-30", "f64*1e300", "f64*1e-300"])
@pytest.mark.parametrize("refine", [None, "icgn"])
def test_any_finite_grey_scale_gives_the_same_field(pair, make, refine):
    """Once 0 valid points (float32 overflow of the CSM denominators) or all-NaN scores; float64
    beyond float32's range is brought into it by an exact power of two before conversion."""
    ref, cur = pair
    base = optistrain.match(ref, cur, refine=refine)
    f = optistrain.match(make(ref), make(cur), refine=refine)
    np.testing.assert_array_equal(f.status, base.status)
    np.testing.assert_allclose(f.u, base.u, atol=1e-4)
    np.testing.assert_allclose(f.score, base.score, atol=1e-5)


def test_user_min_std_follows_the_grey_scale(pair):
    """min_std is in the input's grey levels, also when float64 input had to be rescaled."""
    ref, cur = pair
    base = optistrain.match(ref, cur, min_std=20.0)
    f = optistrain.match(ref * 1e300, cur * 1e300, min_std=20.0 * 1e300)
    np.testing.assert_array_equal(f.status, base.status)
    assert (base.status == int(optistrain.Status.low_texture)).any()
    assert f.settings["min_std"] == pytest.approx(20.0 * 1e300, rel=1e-12)


def near(points, pixel, radius):
    """Points whose (square) neighbourhood of half-width `radius` contains `pixel` (x, y)."""
    return np.all(np.abs(points - np.asarray(pixel, float)) <= radius, axis=1)


@pytest.mark.parametrize("hot", [1e30, FLT_MAX, -FLT_MAX])
@pytest.mark.parametrize("where", ["ref", "cur"])
@pytest.mark.parametrize("normalize", [False, True])
def test_hot_pixel_affects_only_the_blocks_containing_it(pair, hot, where, normalize):
    """One hot pixel once invalidated the whole field (global brightness map, grid grey-level mean,
    sliding box sums). Now only points whose 16 px block (at its reference position for a hot pixel
    in ref, at its matched position for one in cur, plus the 2 px the peak fit reads) contains it
    can change: every other point keeps the clean result exactly. With normalize=True the global
    brightness map, a statistic of every pixel but the hot one, differs from the clean image's in
    the 7th digit, which moves the sub-pixel fits by < 1e-4 px (measured 6e-5)."""
    ref, cur = pair
    kw = dict(outliers=None, smooth=0, normalize=normalize, refine=None)   # the CSM path (IC-GN: the next test)
    clean = optistrain.match(ref.astype(np.float32), cur.astype(np.float32), **kw)
    a, b = ref.astype(np.float32), cur.astype(np.float32)
    (a if where == "ref" else b)[70, 61] = hot
    f = optistrain.match(a, b, **kw)
    assert np.isfinite(f.u).all() and np.isfinite(f.score).all()
    at = clean.points + (SHIFT if where == "cur" else 0.0)
    touched = near(at, (61, 70), 7.5 + 2)
    assert 4 <= touched.sum() <= 9 and (~f.valid).sum() <= touched.sum()
    np.testing.assert_array_equal(f.status[~touched], clean.status[~touched])
    np.testing.assert_allclose(f.u[~touched], clean.u[~touched], rtol=0, atol=1e-4 if normalize else 0)
    # and the CSM pipeline (outlier replacement, smoothing) keeps the field usable (IC-GN's reach: the next test)
    assert optistrain.match(a, b, refine=None).valid.mean() >= clean.valid.mean() - touched.sum() / len(clean.valid)


@pytest.mark.parametrize("hot", [1e30, FLT_MAX])
def test_hot_pixel_with_icgn_stays_local(pair, hot):
    """IC-GN samples cur through its cubic B-spline, which is not local: a 1e30 sample rang through
    the whole image (every point refine_failed). Gross outliers are clamped before the prefilter, so
    points whose subset stays 30 px (L1) away refine exactly as on the clean image."""
    ref, cur = pair
    kw = dict(refine="icgn", outliers=None, smooth=0, normalize=False)
    clean = optistrain.match(ref.astype(np.float32), cur.astype(np.float32), **kw)
    b = cur.astype(np.float32)
    b[70, 61] = hot
    f = optistrain.match(ref.astype(np.float32), b, **kw)
    assert np.isfinite(f.u).all() and np.isfinite(f.gradient).all() and np.isfinite(f.zncc).all()
    gap = np.sum(np.maximum(np.abs(clean.points - (61, 70)) - 8, 0), axis=1)
    far = gap > 30
    assert far.sum() > 0.6 * len(far)
    np.testing.assert_array_equal(f.status[far], clean.status[far])
    np.testing.assert_array_equal(f.u[far], clean.u[far])
    assert f.valid.mean() > 0.9


def test_hot_pixel_results_are_thread_invariant(pair):
    ref, cur = pair
    b = cur.astype(np.float32)
    b[70, 61] = 1e30
    assert_same_field(optistrain.match(ref, b, threads=1, refine="icgn"), optistrain.match(ref, b, threads=2, refine="icgn"))


# --- 4. bindings: converted masks outlive their use; settings are range-checked

def test_converted_masks_give_the_uint8_mask_result(pair):
    """optional_mask once returned a pointer into a local converted copy (read after free)."""
    ref, cur = (x.astype(np.float32) for x in pair)
    centres, shape = block_grid(ref.shape, 16, 8)
    s = _core.MatchSettings()
    s.block, s.search = 16, 4
    keep = np.arange(len(centres)) % 3 != 0
    want = _core.match_points(ref, cur, centres, None, keep.astype(np.uint8), s)
    for mask in (keep, np.repeat(keep, 2)[::2], np.repeat(keep.astype(np.uint8), 2)[1::2]):  # bool, strided
        got = _core.match_points(ref, cur, centres, None, mask, s)
        for w, g in zip(want, got):
            np.testing.assert_array_equal(g, w)
    x0, y0 = (int(v - 7.5) for v in centres[0])
    np.testing.assert_array_equal(_core.match_grid(ref, cur, x0, y0, 8, *shape, keep, s)[2],
                                  _core.match_grid(ref, cur, x0, y0, 8, *shape, keep.astype(np.uint8), s)[2])
    with pytest.raises(ValueError, match=r"active must be None or a \(\d+,\) uint8 array"):
        _core.match_points(ref, cur, centres, None, keep[:-1], s)
    with pytest.raises(TypeError, match="int64"):  # a lossy conversion is refused, not made
        _core.match_points(ref, cur, centres, None, keep.astype(np.int64), s)


@pytest.mark.parametrize("field, value", [("block", 0), ("search", -1), ("fit_window", 4), ("threads", -1),
                                          ("shift_iterations", -1), ("k", float("nan")), ("gain", float("inf")),
                                          ("min_std", -1.0), ("min_score", float("nan"))])
def test_core_refuses_settings_out_of_range(pair, field, value):
    ref, cur = (x.astype(np.float32) for x in pair)
    centres, _ = block_grid(ref.shape, 16, 8)
    s = _core.MatchSettings()
    s.block = 16
    setattr(s, field, value)
    with pytest.raises(ValueError, match=f"match settings: {field} must be") as e:
        _core.match_points(ref, cur, centres, None, None, s)
    one_line(e)


def test_core_refuses_a_grid_reaching_past_the_image(pair):
    ref, cur = (x.astype(np.float32) for x in pair)
    s = _core.MatchSettings()
    s.block = 16
    with pytest.raises(ValueError, match="block grid") as e:
        _core.match_grid(ref, cur, 0, 0, 2**30, 1, 3, None, s)  # (cols - 1) * step overflowed an int
    one_line(e)
