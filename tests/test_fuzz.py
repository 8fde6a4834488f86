"""Property-based fuzzing (hypothesis) of the public entry points: ``match``, ``similarity_map``,
``track``, ``strain``, the gauges, the run-option parser (``resolve`` and the command line's
argument parsing) and the results reader.

Every call either returns a result with the documented properties (right shapes, no NaN in
displacements, scores or strains, known status codes, results independent of the thread count)
or raises the documented ValueError / TypeError with a one-line message. Any other exception, a
warning other than optistrain's own, or a crash fails the test.

The example counts are small by default (a few tens of seconds in all, derandomised so CI sees the
same cases every run); ``OPTISTRAIN_FUZZ_EXAMPLES=N`` runs N examples per target with a random
seed (``bench/results/fuzz.md`` reports a run with N = 1250).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings, strategies as st  # noqa: E402

import optistrain  # noqa: E402
from optistrain import Status, synthetic  # noqa: E402
from optistrain.analysis.calibration import CalibrationWarning  # noqa: E402
from optistrain.analysis.refinement import RefinementWarning  # noqa: E402
from optistrain.app.cli import build_parser, config_from_args  # noqa: E402
from optistrain.app.run_config import GAUGE_KEY, resolve  # noqa: E402
from optistrain.io.hdf5 import ResultsFileError  # noqa: E402
from optistrain.settings import OPTION  # noqa: E402

LONG = int(os.environ.get("OPTISTRAIN_FUZZ_EXAMPLES", "0"))
CODES = {int(s) for s in Status}
OWN_WARNINGS = (RefinementWarning, CalibrationWarning)


def fuzz(examples: int):
    """Hypothesis settings of one target: `examples` cases (OPTISTRAIN_FUZZ_EXAMPLES overrides)."""
    return settings(max_examples=LONG or examples, deadline=None, derandomize=not LONG, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


def documented(call, *args, errors=(ValueError, TypeError), **kwargs):
    """The result of `call`, or None after a documented error with a one-line message. Other
    exceptions propagate (the test fails); so do warnings other than optistrain's own."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for kind in OWN_WARNINGS:
            warnings.simplefilter("ignore", kind)
        try:
            result = call(*args, **kwargs)
        except errors as exc:
            message = str(exc)
            assert message and "\n" not in message and len(message) < 1500, repr(message)
            event(f"{call.__name__}: refused ({type(exc).__name__})" + (os.environ.get("FUZZ_DEBUG") and message[:70] or ""))
            return None
    event(f"{call.__name__}: result")
    return result


def check_codes(status) -> None:
    assert status.dtype == np.uint8 and set(np.unique(status).tolist()) <= CODES


# ----------------------------------------------------------------------------------- images

DTYPES = [np.uint8, np.uint16, np.float32, np.float64]


@st.composite
def images(draw, min_side=1, max_side=48):
    """A pair of images: textured, constant, noisy, with NaN/inf, of random or mismatched shape,
    of accepted or refused dtypes, sometimes numpy masked arrays."""
    h = draw(mostly(st.integers(20, max_side), st.integers(min_side, max_side)))
    w = draw(mostly(st.integers(20, max_side), st.integers(min_side, max_side)))
    rng = np.random.default_rng(draw(st.integers(0, 2**20)))
    kind = draw(st.sampled_from(["speckle"] * 30 + ["constant", "noise", "nan", "inf", "other shape", "bad dtype",
                                                    "3-d", "list"]))
    base = cv2.GaussianBlur(rng.uniform(0, 255, (h + 8, w + 8)), (0, 0), 1.5)
    dx, dy = draw(st.integers(-3, 3)), draw(st.integers(-3, 3))
    ref = base[4:4 + h, 4:4 + w]
    cur = base[4 + dy:4 + dy + h, 4 + dx:4 + dx + w] + rng.normal(0, draw(st.sampled_from([0.0, 0.5, 3.0])), (h, w))
    dtype = draw(st.sampled_from(DTYPES))
    scale = {np.uint8: 1.0, np.uint16: 200.0, np.float32: draw(st.sampled_from([1.0, 1e-3, 1e4])), np.float64: 1.0}
    ref, cur = ref * scale[dtype], cur * scale[dtype]
    if kind == "constant":
        ref = np.full((h, w), 7.0)
    elif kind == "noise":
        cur = rng.uniform(0, 255, (h, w))
    if np.dtype(dtype).kind == "u":
        ref, cur = (np.clip(np.rint(a), 0, np.iinfo(dtype).max).astype(dtype) for a in (ref, cur))
    else:
        ref, cur = ref.astype(dtype), cur.astype(dtype)
    if kind == "nan" and dtype in (np.float32, np.float64):
        cur[rng.integers(0, h), rng.integers(0, w)] = np.nan
    if kind == "inf" and dtype in (np.float32, np.float64):
        ref[rng.integers(0, h), rng.integers(0, w)] = -np.inf
    if kind == "other shape":
        cur = cur[:, : max(1, w - 1)]
    if kind == "bad dtype":
        ref = ref.astype(draw(st.sampled_from([np.int32, np.bool_, np.complex64, object])))
    if kind == "3-d":
        ref = np.dstack([ref] * draw(st.sampled_from([1, 3])))
    if kind == "list":
        ref = ref.tolist()
    if draw(st.sampled_from([False, False, True])) and isinstance(ref, np.ndarray) and kind not in ("bad dtype", "3-d"):
        mask = rng.random(ref.shape[:2]) < draw(st.sampled_from([0.0, 0.002, 0.01, 0.05, 0.05, 0.2, 1.0]))
        which = draw(st.sampled_from(["ref", "cur", "both"]))
        if which in ("ref", "both"):
            ref = np.ma.masked_array(ref, mask)
        if which in ("cur", "both") and cur.shape == mask.shape:
            cur = np.ma.masked_array(cur, mask)
    return ref, cur


def maybe(strategy):
    return st.one_of(st.none(), strategy)


def mostly(good, bad, odds: int = 25):
    """`good`, and one time in `odds` `bad`: most cases reach the computation, the rest its checks.
    (``st.one_of(good, good, bad)`` would not do: hypothesis merges the equal branches.)"""
    return st.sampled_from([False] * (odds - 1) + [True]).flatmap(lambda fault: bad if fault else good)


MATCH_OPTIONS = st.fixed_dictionaries({}, optional={
    "block": mostly(st.integers(3, 24), st.one_of(st.integers(-2, 2), st.just(2**40), st.just(math.nan), st.just("16"))),
    "step": mostly(st.integers(1, 16), st.integers(-1, 0)),
    "search": mostly(st.integers(0, 6), st.one_of(st.just(-1), st.just(70000))),
    "k": mostly(st.floats(0, 10), st.one_of(st.floats(-1, -0.01), st.just(math.nan))),
    "subpixel": mostly(st.sampled_from(["gaussian", "gaussian_3point", "none"]), st.just("cubic")),
    "fit_window": mostly(st.sampled_from([3, 5]), st.just(4)),
    "shift_iterations": st.integers(0, 3),
    "strategy": mostly(st.sampled_from(["full", "propagate"]), st.just("fast")),
    "normalize": mostly(st.booleans(), st.just("yes")),
    "outliers": mostly(st.sampled_from(["rms", "median", None, "none"]), st.just("bogus")),
    "smooth": mostly(st.floats(0, 4), st.just(-1.0)),
    "min_std": maybe(st.floats(0, 50)),
    "min_score": mostly(st.floats(-1, 1), st.just(2.0)),
    "prefilter": st.floats(0, 3),
    "refine": st.sampled_from([None, None, "icgn"]),
    "threads": mostly(maybe(st.integers(1, 3)), st.just(0)),
})


@fuzz(160)
@given(pair=images(), options=MATCH_OPTIONS,
       roi_kind=st.sampled_from(["none", "none", "none", "random", "random", "empty", "wrong shape", "int"]))
def test_match(pair, options, roi_kind):
    ref, cur = pair
    roi = None
    if isinstance(ref, np.ndarray) and ref.ndim == 2:
        rng = np.random.default_rng(ref.size)
        roi = {"none": None, "random": rng.random(ref.shape) < 0.7, "empty": np.zeros(ref.shape, bool),
               "wrong shape": np.ones((3, 3), bool), "int": np.ones(ref.shape, np.int64)}[roi_kind]
    f = documented(optistrain.match, ref, cur, roi=roi, **options)
    if f is None:
        return
    n = f.grid_shape[0] * f.grid_shape[1]
    assert f.points.shape == (n, 2) and f.u.shape == (n, 2) and f.score.shape == (n,) and f.status.shape == (n,)
    assert np.isfinite(f.points).all() and np.isfinite(f.u).all() and np.isfinite(f.score).all()
    check_codes(f.status)
    if f.gradient is not None:
        assert f.gradient.shape == (n, 2, 2) and np.isfinite(f.gradient).all() and np.isfinite(f.zncc).all()
    # Same inputs, another thread count: the same numbers.
    other = documented(optistrain.match, ref, cur, roi=roi, **{**options, "threads": 1})
    np.testing.assert_array_equal(other.u, f.u)
    np.testing.assert_array_equal(other.status, f.status)


@fuzz(120)
@given(pair=images(min_side=3), fx=mostly(st.floats(0.25, 0.75), st.floats(-3, 3)), fy=st.floats(0.25, 0.75),
       bad_point=st.sampled_from([None] * 20 + [(math.nan, 0.0), (math.inf, 1.0), (1e300, 0.0), "xy", (1.0,)]),
       block=mostly(st.integers(3, 20), st.integers(-1, 2)), search=mostly(st.integers(0, 8), st.just(-1)),
       k=mostly(st.floats(0, 5), st.one_of(st.floats(-1, -0.01), st.just(math.nan))))
def test_similarity_map(pair, fx, fy, bad_point, block, search, k):
    ref, cur = pair
    h, w = np.shape(ref)[:2]
    point = (fx * w, fy * h) if bad_point is None else bad_point
    s = documented(optistrain.similarity_map, ref, cur, point, block, search, k=k)
    if s is None:
        return
    assert s.shape == (2 * search + 1, 2 * search + 1)
    finite = s[np.isfinite(s)]
    assert finite.size and np.all(np.abs(finite) <= 1 + 1e-6)   # NaN only for candidates outside cur
    assert not np.isinf(s).any()


# ------------------------------------------------------------------------------- sequences

TRACK_OPTIONS = st.fixed_dictionaries({}, optional={
    "block": mostly(st.integers(6, 20), st.integers(-1, 5)), "step": mostly(st.integers(3, 12), st.just(0)),
    "search": mostly(st.integers(1, 5), st.just(-1)),
    "update": mostly(st.one_of(st.sampled_from(["auto", "first", "previous", "every"]), st.integers(1, 4)),
                     st.one_of(st.sampled_from(["displacement", "sometimes"]), st.integers(-1, 0))),
    "every": mostly(st.integers(1, 3), st.just(0)), "max_displacement": maybe(st.floats(0, 5)),
    "min_quality": mostly(st.floats(0, 1), st.just(1.5)),
    "predict": mostly(st.sampled_from(["velocity", "previous"]), st.just("psychic")),
    "scale": maybe(st.floats(1e-3, 1)), "refine": st.sampled_from([None, None, None, "icgn"]),
    "outliers": st.sampled_from(["rms", "median", None]), "normalize": st.booleans(), "k": st.floats(0, 2),
    "threads": maybe(st.integers(1, 2)), "strategy": st.sampled_from(["full"] * 9 + ["propagate"]),
})


@st.composite
def sequences(draw):
    h, w = draw(st.integers(24, 56)), draw(st.integers(24, 56))
    frames = draw(mostly(st.integers(2, 5), st.integers(0, 1)))
    vx, vy = draw(st.floats(-1.5, 1.5)), draw(st.floats(-1.5, 1.5))
    strain = draw(st.floats(-0.02, 0.02))
    seed = draw(st.integers(0, 1000))
    fields = [synthetic.uniaxial(strain * k, 0.3, center=(w / 2, h / 2), translation=(vx * k, vy * k))
              for k in range(frames)]
    seq = list(synthetic.sequence((h, w), fields, noise=1.0, seed=seed))
    if draw(st.sampled_from([False] * 7 + [True])) and frames > 1:
        k = draw(st.integers(1, frames - 1))
        seq[k] = draw(st.sampled_from([seq[k][:-1], np.zeros_like(seq[k]), seq[k].astype(np.int32),
                                       np.ma.masked_array(seq[k], np.eye(h, w, dtype=bool))]))
    return seq


@fuzz(50)
@given(frames=sequences(), options=TRACK_OPTIONS, as_iterator=st.booleans())
def test_track(frames, options, as_iterator):
    t = documented(optistrain.track, iter(frames) if as_iterator else frames, progress=False, **options)
    if t is None:
        return
    T, n = len(frames), t.grid_shape[0] * t.grid_shape[1]
    assert len(t) == T and t.u.shape == (T, n, 2) and t.status.shape == (T, n) and t.score.shape == (T, n)
    assert np.isfinite(t.u).all() and np.isfinite(t.score).all() and np.isfinite(t.points).all()
    assert np.all(t.u[0] == 0)
    check_codes(t.status)
    assert np.all((t.base >= 0) & (t.base <= np.arange(T))) and len(t.names) == T
    if t.gradient is not None:
        assert t.gradient.shape == (T, n, 2, 2) and np.isfinite(t.gradient).all()


# ----------------------------------------------------------------------- strain and gauges

class Grid:
    """A displacement result as strain and the gauges take it (points, u, valid, grid_shape)."""

    def __init__(self, points, u, valid, grid_shape, units="px"):
        self.points, self.u, self.valid, self.grid_shape, self.units = points, u, valid, grid_shape, units


@st.composite
def grids(draw):
    rows = draw(mostly(st.integers(3, 10), st.integers(1, 10)))
    cols = draw(mostly(st.integers(3, 10), st.integers(1, 10)))
    frames = draw(st.sampled_from([None, 1, 3]))
    spacing = draw(st.sampled_from([1e-6, 0.05, 1.0, 8.0, 1e4]))
    ys, xs = np.mgrid[0:rows, 0:cols] * spacing
    points = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    rng = np.random.default_rng(draw(st.integers(0, 2**20)))
    shape = (rows * cols, 2) if frames is None else (frames, rows * cols, 2)
    G = rng.uniform(-0.5, 0.5, (2, 2)) * draw(st.sampled_from([0.0, 0.001, 1.0, 3.0]))
    u = np.einsum("ij,nj->ni", G, points) + rng.normal(0, draw(st.sampled_from([0.0, 0.01, 1.0])), shape)
    valid = rng.random(shape[:-1]) < draw(st.sampled_from([1.0, 1.0, 0.9, 0.6, 0.0]))
    if draw(st.sampled_from([False] * 9 + [True])):
        points = points.copy()
        points[rng.integers(0, len(points))] += draw(st.sampled_from([np.nan, 1e9, 0.0]))
    return Grid(points, u, valid, (rows, cols))


@fuzz(160)
@given(result=grids(), window=mostly(st.sampled_from([3, 5, 7, 9]), st.sampled_from([-1, 0, 4, 5.0, True])),
       method=mostly(st.sampled_from(["fit", "differences"]), st.sampled_from(["shape", "magic"])),
       measure=mostly(st.sampled_from(["small", "green", "log"]), st.just("true")))
def test_strain(result, window, method, measure):
    sf = documented(optistrain.strain, result, window, method=method, measure=measure)
    if sf is None:
        return
    shape = np.asarray(result.valid).shape
    for name in ("exx", "eyy", "exy", "e1", "e2", "von_mises"):
        values = getattr(sf, name)
        assert values.shape == shape and np.isfinite(values).all(), name
    assert sf.valid.shape == shape and not (sf.valid & ~np.asarray(result.valid)).any()


FRACTION = mostly(st.floats(0.2, 0.8), st.one_of(st.floats(-0.5, 1.5), st.just(math.nan)))


@fuzz(160)
@given(result=grids(), kind=st.sampled_from(["extensometer", "strain_gauge"]), a=st.tuples(FRACTION, FRACTION),
       b=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)), length=mostly(st.floats(0.05, 0.4), st.sampled_from([-1.0, 0.0, math.inf])),
       width=mostly(st.floats(0, 0.2), st.just(-1.0)), angle=st.floats(-7, 7),
       line=mostly(st.floats(0, 0.1), st.just(-1.0)), samples=mostly(st.integers(1, 7), st.integers(-1, 0)),
       window=mostly(st.sampled_from([3, 5]), st.integers(1, 9)),
       fit=mostly(st.sampled_from(["plane", "quadratic"]), st.just("spline")))
def test_gauges(result, kind, a, b, length, width, angle, line, samples, window, fit):
    """Gauge geometry as fractions of the grid's extent (so most gauges lie on it); b is the
    extensometer's second end relative to a."""
    finite = result.points[np.isfinite(result.points).all(axis=1)]
    lo, size = finite.min(axis=0), max(float(np.ptp(finite, axis=0).max()), 1e-9)
    at = lambda f: tuple(lo + np.asarray(f) * size)  # noqa: E731
    if kind == "extensometer":
        out = documented(optistrain.extensometer, result, at(a), at(np.add(a, b)), line=line * size, samples=samples,
                         window=window, fit=fit, return_valid=True)
    else:
        out = documented(optistrain.strain_gauge, result, at(a), length * size, width * size, angle, fibres=samples,
                         window=window, fit=fit, return_valid=True)
    if out is None:
        return
    reading, valid = (np.atleast_1d(v) for v in out)
    frames = 1 if np.asarray(result.u).ndim == 2 else np.asarray(result.u).shape[0]
    assert reading.shape == valid.shape == (frames,)
    assert np.isfinite(reading).all() and valid.dtype == bool and valid.any()


# -------------------------------------------------------------------------- option parsers

VALUES = st.one_of(st.none(), st.booleans(), st.integers(-5, 70000), st.just(2**63), st.floats(allow_nan=True),
                   st.text(max_size=8), st.sampled_from(["none", "auto", "icgn", "paper", "*.png", "16", "1e3"]),
                   st.lists(st.floats(-10, 200), max_size=5), st.dictionaries(st.text(max_size=4), st.integers(),
                                                                                max_size=2))


def option_values(o):
    """Values of one option: from its allowed domain (the settings model), or anything."""
    low = -10 if o.minimum is None else o.minimum
    high = 200 if o.maximum is None else min(o.maximum, 1e4)
    good = {"int": st.integers(int(math.ceil(low)), int(high)), "float": st.floats(low, high),
            "str": st.text("abc*.?", min_size=1, max_size=6), "bool": st.booleans(),
            "path": st.sampled_from(["frames", "cal.json", "~/load.csv", "../out.h5"]),
            "update": st.one_of(st.sampled_from(list(o.choices or ())), st.integers(1, 20)),
            "roi": st.one_of(st.lists(st.floats(0, 100), min_size=4, max_size=4), st.just("mask.png")),
            "point": st.lists(st.floats(0, 100), min_size=2, max_size=2), "gauges": st.just([])}[o.kind]
    if o.choices and o.kind != "update":
        good = st.sampled_from(list(o.choices))
    return mostly(good, VALUES)


GAUGE = st.fixed_dictionaries({"name": mostly(st.sampled_from(["E1", "E2"]), st.sampled_from(["a,b", ""])),
                               "type": mostly(st.sampled_from(["extensometer", "strain_gauge"]), st.just("rosette"))},
                              optional={k: option_values(GAUGE_KEY[k]) for k in ("a", "b", "center", "length", "width",
                                                                                 "window", "fit", "line")})


@st.composite
def configurations(draw):
    keys = draw(st.lists(st.sampled_from(sorted(k for k in OPTION if k != "gauges")), max_size=5, unique=True))
    values = {k: draw(option_values(OPTION[k])) for k in keys}
    if draw(st.sampled_from([False] * 9 + [True])):
        values[draw(st.sampled_from(["blok", "", "preset"]))] = draw(VALUES)
    if draw(st.sampled_from([False, False, True])):
        values["gauges"] = draw(st.lists(GAUGE, max_size=3))
    if draw(mostly(st.just(True), st.just(False))):
        values["images"] = "frames"
    return values


@fuzz(400)
@given(values=configurations())
def test_resolve(values):
    cfg = documented(resolve, values)
    if cfg is None:
        return
    assert set(OPTION) | {"preset"} <= set(cfg)
    assert resolve(cfg) == cfg   # a resolved configuration is a fixed point
    json.dumps(cfg)              # storable in the results file


FLAGS = {o.flag: o for o in OPTION.values() if o.kind != "gauges"}
SWITCHES = ["--resume", "--overwrite", "--no-normalize"]
JUNK = st.sampled_from(["abc", "-3", "1e999", "nan", "", "none", "3,4", "name=E1 a=1"])


@st.composite
def command_lines(draw):
    argv = ["run"] + (["--images", "frames"] if draw(mostly(st.just(True), st.just(False))) else [])
    for _ in range(draw(st.integers(0, 5))):
        choice = draw(st.sampled_from(range(10)))
        if choice == 0:
            argv.append(draw(st.sampled_from(SWITCHES + ["--bogus"])))
        elif choice == 1:
            argv += ["--gauge", draw(st.sampled_from(["name=E1 type=extensometer a=1,2 b=30,2",
                                                      "name=G type=strain_gauge center=5,5 length=9", "name=E1 a=1",
                                                      "type=extensometer a=x,2 b=1,1"]))]
        else:
            flag = draw(st.sampled_from(sorted(FLAGS)))
            o = FLAGS[flag]
            if o.kind == "bool":
                argv.append(flag if draw(st.booleans()) else "--no-" + flag[2:])
                continue
            value = draw(mostly(option_values(o).filter(lambda v: isinstance(v, (int, float, str))), JUNK))
            argv += [flag, str(value)]
    return argv


@fuzz(300)
@given(argv=command_lines())
def test_command_line_options(argv):
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr):
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:            # argparse's own refusal: status 2 and a usage line
            assert exc.code == 2 and "error:" in stderr.getvalue()
            return
    cfg = documented(config_from_args, args)
    if cfg is not None:
        assert resolve(cfg) == cfg


# --------------------------------------------------------------------------- results reader

_CACHE: dict = {}


def stored_run() -> tuple[Path, optistrain.Track]:
    """A small results file (module-wide; hypothesis reruns each example without fixtures)."""
    if not _CACHE:
        folder = Path(tempfile.mkdtemp(prefix="optistrain-fuzz-"))
        fields = [synthetic.Translation(0.4 * k, -0.2 * k) for k in range(5)]
        frames = list(synthetic.sequence((48, 64), fields, noise=1.0, seed=1))
        path = folder / "run.h5"
        _CACHE["track"] = optistrain.track(frames, out=path, block=16, step=8, search=3, progress=False)
        _CACHE["path"], _CACHE["folder"] = path, folder
    return _CACHE["path"], _CACHE["track"]


@pytest.fixture(scope="module", autouse=True)
def _clean_stored_run():
    yield
    if _CACHE:
        shutil.rmtree(_CACHE["folder"], ignore_errors=True)


def chunk_spans(path) -> list[tuple[str, int, int]]:
    """(dataset, byte offset, size) of every stored data chunk of the file."""
    spans = []
    with h5py.File(path, "r") as h5:
        for name in ("points", "active", "u", "score", "status", "base", "updated", "frame_name", "timestamp"):
            ds = h5[name]
            for k in range(ds.id.get_num_chunks()):
                info = ds.id.get_chunk_info(k)
                spans.append((name, info.byte_offset, info.size))
    return spans


@fuzz(150)
@given(which=st.integers(0, 10**6), where=st.integers(0, 10**6), bit=st.integers(0, 7))
def test_results_reader_finds_every_flipped_bit_in_the_data(which, where, bit, tmp_path_factory):
    path, track = stored_run()
    spans = chunk_spans(path)
    name, offset, size = spans[which % len(spans)]
    damaged = tmp_path_factory.mktemp("flip") / "run.h5"
    shutil.copy(path, damaged)
    with open(damaged, "r+b") as fh:
        fh.seek(offset + where % size)
        byte = fh.read(1)[0]
        fh.seek(offset + where % size)
        fh.write(bytes([byte ^ (1 << bit)]))
    with pytest.raises(ResultsFileError) as info:
        optistrain.load(damaged)
    message = str(info.value)
    assert "\n" not in message and "run.h5" in message and f"'{name}'" in message


@fuzz(150)
@given(name=st.sampled_from(["u", "score", "status", "base", "updated", "timestamp"]), frame=st.integers(0, 4),
       point=st.integers(0, 10**4), value=st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                                    st.integers(-(2**40), 2**40)))
def test_results_reader_checks_the_values_it_reads(name, frame, point, value, tmp_path_factory):
    """A value written into the file afterwards (valid checksum, as in a file of format 1 that has
    none): impossible values are reported, the others read back."""
    path, track = stored_run()
    edited = tmp_path_factory.mktemp("edit") / "run.h5"
    shutil.copy(path, edited)
    with h5py.File(edited, "r+") as h5:
        ds = h5[name]
        index = (frame,) + ((point % ds.shape[1],) if ds.ndim > 1 else ()) + ((0,) if ds.ndim > 2 else ())
        dtype = ds.dtype
        if dtype.kind in "iu":
            info = np.iinfo(dtype)
            if not (isinstance(value, int) and info.min <= value <= info.max):
                return
        elif dtype.kind == "b":
            value = bool(value == value and value)
        ds[index] = value
    t = documented(optistrain.load, edited)
    if t is None:
        return
    assert np.isfinite(t.u).all() and np.isfinite(t.points).all()
    check_codes(t.status)
    assert np.all((t.base >= 0) & (t.base <= np.arange(len(t))))


@fuzz(100)
@given(data=st.binary(max_size=3000), signature=st.booleans())
def test_results_reader_on_files_that_are_not_results(data, signature, tmp_path_factory):
    path = tmp_path_factory.mktemp("junk") / "junk.h5"
    path.write_bytes((b"\x89HDF\r\n\x1a\n" if signature else b"") + data)
    assert documented(optistrain.load, path) is None
