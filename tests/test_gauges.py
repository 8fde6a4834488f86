"""Virtual extensometer and strain gauge against the exact strain of synthetic fields."""

from __future__ import annotations


import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.analysis.grid import block_grid
from conftest import GridResult as Result




def test_exact_affine_gauges():
    G = np.array([[0.01, 0.002], [-0.001, -0.003]])
    pts, gs = block_grid((256, 256), 32, 16)
    r = Result(pts, synthetic.Affine(G, (0.4, 0.1))(pts), np.ones(len(pts), bool), gs)
    F = np.eye(2) + G
    for ang in (0.0, 0.5, np.pi / 2):
        n = np.array([np.cos(ang), np.sin(ang)])
        want = np.linalg.norm(F @ n) - 1.0  # eq. 16 of a homogeneous field
        a = np.array([128.0, 128.0]) - 60 * n
        b = np.array([128.0, 128.0]) + 60 * n
        assert optistrain.extensometer(r, a, b) == pytest.approx(want, abs=1e-12)
        assert optistrain.extensometer(r, a, b, line=30) == pytest.approx(want, abs=1e-12)
        assert optistrain.strain_gauge(r, (128, 128), 120, 30, ang) == pytest.approx(want, abs=1e-12)


def test_quadratic_fit_follows_a_strain_gradient():
    """u_x = a X + c X^3 / 6: the strain a + c X^2 / 2 peaks in the middle (like a neck), u'' = c X
    changes sign. The plane fit biases u at the two gauge ends in opposite directions (~ u'' h^2 / 3
    each: 400-500 µε on these gauges); the quadratic fit is exact where the ends fall on grid nodes and
    within 55 µε elsewhere (the cubic term)."""
    a, c = 0.01, 2e-6
    pts, gs = block_grid((256, 256), 32, 16)
    X = pts[:, 0] - 127.5
    u = np.column_stack([a * X + c * X ** 3 / 6, np.zeros(len(X))])
    r = Result(pts, u, np.ones(len(pts), bool), gs)
    for x0, L, exact_fit in ((127.5, 64.0, True), (150.0, 96.0, True), (100.0, 40.0, False)):
        lo, hi = x0 - 127.5 - L / 2, x0 - 127.5 + L / 2
        want = (a * (hi - lo) + c * (hi ** 3 - lo ** 3) / 6) / L   # exact elongation / length
        quad = optistrain.strain_gauge(r, (x0, 120.0), L, 0.0, fit="quadratic")
        plane = optistrain.strain_gauge(r, (x0, 120.0), L, 0.0)
        assert abs(plane - want) > 3e-4
        assert abs(quad - want) < (1e-9 if exact_fit else 8e-5)
    with pytest.raises(ValueError, match="fit must be"):
        optistrain.extensometer(r, (60, 120), (190, 120), fit="cubic")


def test_outside_and_bad_input():
    pts, gs = block_grid((256, 256), 32, 16)
    r = Result(pts, np.zeros_like(pts), np.ones(len(pts), bool), gs)
    with pytest.raises(ValueError, match="outside"):
        optistrain.extensometer(r, (0.0, 128.0), (128.0, 128.0))
    with pytest.raises(ValueError, match="outside"):
        optistrain.strain_gauge(r, (128, 128), 400, 10)
    with pytest.raises(ValueError, match="differ"):
        optistrain.extensometer(r, (100, 100), (100, 100))
    with pytest.raises(ValueError):
        optistrain.strain_gauge(r, (128, 128), 0, 10)
    with pytest.raises(ValueError):
        optistrain.extensometer(r, (np.nan, 1), (100, 100))


@pytest.fixture(scope="module")
def tensile_sequence():
    strains = [0.0, 0.0025, 0.005, 0.0075, 0.01]
    size, c = 384, 191.5
    frames = list(synthetic.sequence((size, size), [synthetic.uniaxial(s, 0.3, center=(c, c)) for s in strains],
                                     noise=1.0, seed=7))
    fields = [optistrain.match(frames[0], cur, block=32, step=16, search=8) for cur in frames]
    r = Result(fields[0].points, np.stack([f.u for f in fields]), np.stack([f.valid for f in fields]),
               fields[0].grid_shape)
    return r, np.array(strains), c


def test_gauges_on_tensile_sequence(tensile_sequence, tmp_path):
    r, strains, c = tensile_sequence
    # 200 px gauge length, knife-edge ends. Measured error: <= 20 µε at these strains except
    # where the matcher's own sub-pixel bias dominates (see the report); bound 40 µε per frame.
    x = optistrain.extensometer(r, (c - 100, c), (c + 100, c), window=9)
    assert x.shape == (5,)
    assert np.max(np.abs(x - strains)) * 1e6 <= 40
    gy = optistrain.strain_gauge(r, (c, c), 200, 40, np.pi / 2, window=9)
    assert np.max(np.abs(gy + 0.3 * strains)) * 1e6 <= 60  # measured 41 µε
    g = optistrain.Gauges().add_extensometer("E1", (c - 100, c), (c + 100, c), window=9)
    g.add_strain_gauge("SG1", (c, c), 120, 20, 0.0)
    out = g.to_csv(tmp_path / "g.csv", r, time=np.arange(5) * 0.5)
    text = (tmp_path / "g.csv").read_text(encoding="utf-8").splitlines()
    assert text[0].startswith("# E1") and text[2] == "frame,time (s),E1 (µε),SG1 (µε)"
    table = np.loadtxt(tmp_path / "g.csv", delimiter=",", skiprows=3)
    np.testing.assert_allclose(table[:, 2], out["E1"] * 1e6)
    assert np.max(np.abs(out["SG1"] - strains)) * 1e6 <= 80


def test_invalid_frame_flagged(tensile_sequence):
    r, strains, c = tensile_sequence
    valid = r.valid.copy()
    valid[2] = False
    bad = Result(r.points, r.u, valid, r.grid_shape)
    with pytest.raises(ValueError, match="frame"):
        optistrain.extensometer(bad, (c - 100, c), (c + 100, c))
    x, ok = optistrain.extensometer(bad, (c - 100, c), (c + 100, c), return_valid=True)
    assert ok.tolist() == [True, True, False, True, True] and x[2] == 0.0


@pytest.mark.parametrize("strain_value", [0.001, 0.01])
def test_extensometer_within_20_microstrain_with_icgn(strain_value):
    # The bound (block 32, step 16, noise 1, 200 px gauge length) with IC-GN refinement and
    # 80 px end lines (each end is the mean of a short line of points); measured <= 14 µε here.
    for seed in range(3):
        field = optistrain.synthetic.uniaxial(strain_value, 0.3, center=(255.5, 255.5))
        ref, cur = optistrain.synthetic.pair((512, 512), field=field, noise=1.0, seed=seed)
        f = optistrain.match(ref, cur, block=32, step=16, search=8, refine="icgn")
        e = optistrain.extensometer(f, a=(155.5, 255.5), b=(355.5, 255.5), line=80.0, window=7)
        assert abs(e - strain_value) * 1e6 <= 20.0, (seed, e)


def _reference_plane(points, u, valid, grid_shape, window, query):
    """Brute force: the grid point nearest to each query (lowest index among equals), then a
    least-squares plane over the valid points of its window, valid only inside their bounding box."""
    rows, cols = grid_shape
    h = window // 2
    out, ok = np.zeros((len(query), 2)), np.zeros(len(query), bool)
    for q, x in enumerate(query):
        k = int(np.argmin(np.sum((points - x) ** 2, axis=1)))
        r, c = divmod(k, cols)
        box = np.zeros(grid_shape, bool)
        box[max(0, r - h): r + h + 1, max(0, c - h): c + h + 1] = True
        use = box.ravel() & valid
        d = points[use] - x
        if use.sum() < 3 or (d.min(axis=0) > 0).any() or (d.max(axis=0) < 0).any():
            continue
        coef = np.linalg.lstsq(np.column_stack([np.ones(use.sum()), d]), u[use], rcond=None)[0]
        out[q], ok[q] = coef[0], True
    return out, ok


def test_interpolation_uses_the_nearest_grid_point():
    """The bucket-grid nearest-point search picks the same grid point as a scan of all points
    (ties included: queries half-way between grid points), on a jittered grid with holes, for
    queries inside, on and far outside the grid: a quadratic field makes the plane fit's value depend
    on which window is used."""
    from optistrain.native import core

    rng = np.random.default_rng(5)
    rows, cols, step = 23, 31, 7.0
    yy, xx = np.mgrid[0:rows, 0:cols]
    points = np.column_stack([xx.ravel() * step, yy.ravel() * step]).astype(np.float64)
    points[::3] += rng.uniform(-2.0, 2.0, size=points[::3].shape)  # not a regular grid everywhere
    u = np.column_stack([1e-3 * points[:, 0] ** 2, 2e-3 * points[:, 0] * points[:, 1]])
    valid = rng.random(len(points)) > 0.15
    query = np.concatenate([rng.uniform(-20.0, cols * step + 20.0, size=(300, 2)),
                            np.array([[3.5 * step, 4.0 * step], [7.0 * step, 2.5 * step], [-1e6, 5.0],
                                      [1e6, 1e6], [10.5 * step, 11.5 * step]])])
    want, want_ok = _reference_plane(points, u, valid, (rows, cols), 5, query)
    got, ok = core.interpolate_displacement(points, np.ascontiguousarray(u), valid.astype(np.uint8), rows, cols, 5,
                                            query, 1, 2)
    assert np.array_equal(ok.astype(bool), want_ok)
    assert want_ok.sum() > 120
    np.testing.assert_allclose(got[want_ok], want[want_ok], rtol=0, atol=1e-9)
    nan = core.interpolate_displacement(points, np.ascontiguousarray(u), valid.astype(np.uint8), rows, cols, 5,
                                        np.array([[np.nan, 1.0]]), 1, 1)[1]
    assert nan[0] == 0
