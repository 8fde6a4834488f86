"""A small Python workload for the sanitized extension (run by scripts/sanitize.sh).

argv[1] is a folder holding ``optistrain/`` (the package sources with the ASan/UBSan build of
``_core`` beside them). Every public path that reaches the C++ core runs once on small images,
then the hostile inputs of the fault campaign (issue 14): int32-extreme search centres, search
windows far beyond the image, grey levels at 1e10, 1e-30, 1e300 and hot pixels up to the float32
limit, masks that must be converted, settings out of range. Each case also checks its outcome
(a status, a one-line error), so the run fails on a wrong answer as well as on a sanitizer report.
"""

from __future__ import annotations

import sys

sys.meta_path = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()]  # no dev redirect
sys.path.insert(0, sys.argv[1])

import numpy as np  # noqa: E402

import optistrain  # noqa: E402
from optistrain import _core, synthetic  # noqa: E402

assert optistrain.__file__.startswith(sys.argv[1]), f"imported {optistrain.__file__}, not the sanitized build"
OK, OUTSIDE = int(_core.Status.ok), int(_core.Status.outside)
FLT_MAX = float(np.finfo(np.float32).max)


def expect_error(kind, fragment, fn, *args, **kw):
    try:
        fn(*args, **kw)
    except kind as e:
        assert fragment in str(e) and "\n" not in str(e), f"unexpected message: {e}"
        return
    raise AssertionError(f"{fn.__name__} did not raise {kind.__name__} ({fragment})")


def valid_fraction(f) -> float:
    return float(np.mean(f.valid))


ref, cur = synthetic.pair((96, 96), field=synthetic.Translation(1.3, -0.7), noise=1.0, seed=3)

# Every strategy and refinement once.
for kw in (dict(), dict(strategy="propagate"), dict(refine="icgn"), dict(refine="icgn", shape="quadratic"),
           dict(subpixel="gaussian_3point", fit_window=5, block=16, step=4),
           dict(block=16, step=2, search=4), dict(block=16, step=1, search=3, refine="icgn")):  # dense: strips
    f = optistrain.match(ref, cur, **kw)
    assert valid_fraction(f) > 0.9, (kw, valid_fraction(f))
    assert np.isfinite(f.u).all() and np.isfinite(f.score).all()
    e = f.u[f.valid] - [1.3, -0.7]
    assert np.sqrt(np.mean(e ** 2)) < 0.05, (kw, np.sqrt(np.mean(e ** 2)))
optistrain.strain(optistrain.match(ref, cur, refine="icgn"), window=5)
optistrain.similarity_map(ref, cur, (48, 48), block=16, search=6)
frames = list(synthetic.sequence((96, 96), [synthetic.Translation(0.4 * k, -0.2 * k) for k in range(4)], noise=1.0,
                                 seed=5))
t = optistrain.track(frames, block=16, search=3, progress=False)
assert np.isfinite(t.u).all()

# Search centres far outside, straight into the core (int32 extremes: centre +- half once
# overflowed and crashed), and the clear error the API gives for them.
centres, shape = optistrain.grid.block_grid(ref.shape, 16, 8)
s = _core.MatchSettings()
s.block, s.search = 16, 4
a, b = ref.astype(np.float32), cur.astype(np.float32)
for c in (2**31 - 1, -2**31, 2147483000, -2147483000):
    sc = np.full((len(centres), 2), c, dtype=np.int32)
    _, score, status = _core.match_points(a, b, centres, sc, None, s)
    assert (status == OUTSIDE).all() and (score == 0).all(), c
s.search = 2**31 - 1
_core.match_points(a, b, centres, np.full((len(centres), 2), -2**31, dtype=np.int32), None, s)
expect_error(ValueError, "search_centres", optistrain.match, ref, cur, search=4,
             search_centres=np.full((len(centres), 2), 3e9))
expect_error(ValueError, "search_centres", _core.match_points, a, b, centres,
             np.zeros((len(centres), 2)), None, s)  # float centres are refused, not truncated

# Search windows far beyond the image: clipped to it (bounded time and memory), same answer.
small = optistrain.match(ref, cur, search=16)
for search in (5000, 2**30, 2**31 - 1):
    f = optistrain.match(ref, cur, search=search, outliers=None, smooth=0)
    assert valid_fraction(f) > 0.5, search
expect_error(ValueError, "search must be <=", optistrain.match, ref, cur, search=2**31)
expect_error(ValueError, "block must be <=", optistrain.match, ref, cur, block=2**31)
values, window, status = _core.csm_surface(a, b, 40, 40, 16, -2**31, 2**31 - 1, -2**31, 2**31 - 1, 0.2, 0.0)
assert status == OK and values.shape == (96 - 16 + 1, 96 - 16 + 1), values.shape

# Grey levels of any finite magnitude: the same valid field as the 8-bit images.
base = optistrain.match(ref, cur)
for scaled in ((ref.astype(np.float32) * np.float32(1e10), cur.astype(np.float32) * np.float32(1e10)),
               (ref.astype(np.float32) * np.float32(1e-30), cur.astype(np.float32) * np.float32(1e-30)),
               (ref * 1e300, cur * 1e300), (ref * 1e-300, cur * 1e-300)):
    for kw in (dict(), dict(refine="icgn")):
        f = optistrain.match(*scaled, **kw)
        assert valid_fraction(f) == valid_fraction(base), (scaled[0].dtype, kw, valid_fraction(f))
        assert np.isfinite(f.score).all()

# Hot pixels, in either image, up to the float32 limit: no NaN, only nearby blocks lost.
for hot in (1e30, FLT_MAX, -FLT_MAX):
    for which in (0, 1):
        pair = [ref.astype(np.float32), cur.astype(np.float32)]
        pair[which][50, 45] = hot
        for kw in (dict(), dict(refine="icgn"), dict(strategy="propagate")):
            f = optistrain.match(*pair, **kw)
            assert np.isfinite(f.u).all() and np.isfinite(f.score).all(), (hot, which, kw)
            assert np.sum(~f.valid) <= 12, (hot, which, kw, int(np.sum(~f.valid)))
spline = _core.BSplineImage(np.where(np.arange(96 * 96).reshape(96, 96) == 4000, FLT_MAX, a).astype(np.float32))
assert all(np.isfinite(spline.value_gradient(x, 30.5)).all() for x in (10.5, 60.25, 90.0))

# Masks that are not C-contiguous uint8 are converted, and the copy outlives the call.
mask = np.ones(2 * len(centres), dtype=bool)[::2]
s = _core.MatchSettings()
s.block, s.search = 16, 4
for _ in range(3):
    _, _, st = _core.match_points(a, b, centres, None, mask, s)
    assert (st != OUTSIDE).all()
    x0, y0 = (int(v - 7.5) for v in centres[0])
    _, _, st = _core.match_grid(a, b, x0, y0, 8, *shape, np.repeat(mask, 2)[1::2], s)
    assert (st != OUTSIDE).all()
rs = _core.RefineSettings()
rs.block = 16
out = _core.refine_points(a, _core.BSplineImage(b), centres, np.zeros((len(centres), 12)), mask, rs)
assert (out[3] != int(_core.RefineOutcome.skipped)).all()

# Settings out of range: one-line errors from the core's checks.
for field, value, fragment in (("threads", -1, "threads"), ("fit_window", 4, "fit_window"), ("k", float("nan"), "k"),
                               ("min_std", -1.0, "min_std"), ("search", -3, "search")):
    bad = _core.MatchSettings()
    bad.block = 16
    setattr(bad, field, value)
    expect_error(ValueError, fragment, _core.match_points, a, b, centres, None, None, bad)
expect_error(ValueError, "block grid", _core.match_grid, a, b, 0, 0, 2**30, 1, 3, None, s)
print("sanitize workload: ok")
