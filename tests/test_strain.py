"""Strain fields against exact ground truth: analytic fields (exact to rounding) and fields
measured on the synthetic generator (block 32, step 16, noise sigma 1), and DIC Challenge Sample 14."""

from __future__ import annotations

import math

import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.analysis.grid import block_grid

from conftest import GridResult as Result, shared_data

SIZE = 512
C = (SIZE - 1) / 2




def exact(field, shape=(256, 256)):
    pts, gs = block_grid(shape, 32, 16)
    return Result(pts, field(pts), np.ones(len(pts), bool), gs)


@pytest.mark.parametrize("method", ["fit", "differences"])
def test_affine_fields_exact(method):
    G = np.array([[0.012, -0.004], [0.007, -0.003]])
    e = optistrain.strain(exact(synthetic.Affine(G, (1.5, -2.0), (100, 80))), method=method)
    assert e.valid.all()
    np.testing.assert_allclose(e.grad, np.broadcast_to(G, e.grad.shape), atol=1e-12)
    np.testing.assert_allclose(e.exx, G[0, 0], atol=1e-12)
    np.testing.assert_allclose(e.exy, 0.5 * (G[0, 1] + G[1, 0]), atol=1e-12)
    F = np.eye(2) + G
    Eg = 0.5 * (F.T @ F - np.eye(2))
    np.testing.assert_allclose(e.green.exx, Eg[0, 0], atol=1e-12)
    np.testing.assert_allclose(e.green.eyy, Eg[1, 1], atol=1e-12)
    np.testing.assert_allclose(e.green.exy, Eg[0, 1], atol=1e-12)
    w, v = np.linalg.eigh(F.T @ F)
    H = v @ np.diag(0.5 * np.log(w)) @ v.T
    np.testing.assert_allclose(e.log.exy, H[0, 1], atol=1e-12)
    s = 0.5 * (G + G.T)
    ev = np.linalg.eigvalsh(s)
    np.testing.assert_allclose(e.e1, ev[1], atol=1e-12)
    np.testing.assert_allclose(e.e2, ev[0], atol=1e-12)
    np.testing.assert_allclose(e.von_mises, 2 / math.sqrt(3) * math.sqrt(ev[0] ** 2 + ev[0] * ev[1] + ev[1] ** 2),
                               atol=1e-12)
    # eq. 16 along x and eq. 17 between x and y fibres, from F directly
    np.testing.assert_allclose(e.longitudinal(0.0), np.linalg.norm(F[:, 0]) - 1, atol=1e-12)
    cos = F[:, 0] @ F[:, 1] / (np.linalg.norm(F[:, 0]) * np.linalg.norm(F[:, 1]))
    np.testing.assert_allclose(e.angular(0.0), math.degrees(math.acos(cos)) - 90, atol=1e-9)


def test_rotation_green_zero_small_not():
    e = optistrain.strain(exact(synthetic.rotation(5.0, center=(128, 128))))
    np.testing.assert_allclose(e.green.exx, 0, atol=1e-12)
    np.testing.assert_allclose(e.green.exy, 0, atol=1e-12)
    np.testing.assert_allclose(e.log.eyy, 0, atol=1e-12)
    np.testing.assert_allclose(e.exx, math.cos(math.radians(5)) - 1, atol=1e-12)
    np.testing.assert_allclose(e.longitudinal(0.7), 0, atol=1e-12)


def test_principal_direction_uniaxial_at_angle():
    e = optistrain.strain(exact(synthetic.uniaxial(0.01, 0.3, angle=30.0)))
    np.testing.assert_allclose(e.angle, math.radians(30), atol=1e-12)
    np.testing.assert_allclose(e.e1, 0.01, atol=1e-12)
    np.testing.assert_allclose(e.e2, -0.003, atol=1e-12)


def test_linear_strain_gradient_exact_inside():
    # exx = a + b x  <=>  ux = a x + b x^2 / 2: the symmetric plane fit and central differences are exact
    a, b = 0.002, 2e-5
    fld = synthetic.FunctionField(lambda X: np.column_stack([a * X[:, 0] + 0.5 * b * X[:, 0] ** 2, 0 * X[:, 1]]))
    r = exact(fld, (320, 320))
    for method in ("fit", "differences"):
        e = optistrain.strain(r, method=method)
        cols = e.grid(np.arange(len(r.points)) % r.grid_shape[1])
        inside = ((cols >= 2) & (cols < r.grid_shape[1] - 2)).ravel()
        np.testing.assert_allclose(e.exx[inside], a + b * r.points[inside, 0], atol=1e-12)


def test_invalid_points_and_errors():
    r = exact(synthetic.uniaxial(0.01))
    r.valid[::3] = False
    r.u[5] = np.nan
    e = optistrain.strain(r)
    assert not e.valid[::3].any() and not e.valid[5]
    assert np.isfinite(e.exx).all() and np.isfinite(e.grad).all()
    np.testing.assert_allclose(e.exx[e.valid], 0.01, atol=1e-12)
    none = Result(r.points, r.u, np.zeros(len(r.points), bool), r.grid_shape)
    e0 = optistrain.strain(none)
    assert not e0.valid.any() and (e0.exx == 0).all()
    with pytest.raises(ValueError, match="no valid"):
        e0.mean(e0.exx)
    with pytest.raises(ValueError, match="window"):
        optistrain.strain(r, window=1)
    with pytest.raises(ValueError, match="window"):
        optistrain.strain(r, window=4)
    with pytest.raises(ValueError, match="method"):
        optistrain.strain(r, method="spline")
    with pytest.raises(TypeError):
        optistrain.strain(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="valid"):
        optistrain.strain(Result(r.points, r.u, r.valid[:-1], r.grid_shape))


def measured(field, seed=1, search=16, roi_half=200):
    yy, xx = np.mgrid[:SIZE, :SIZE]
    roi = (np.abs(xx - C) < roi_half) & (np.abs(yy - C) < roi_half)  # material that stays in view
    ref, cur = synthetic.pair((SIZE, SIZE), field, noise=1.0, seed=seed)
    return optistrain.match(ref, cur, block=32, step=16, search=search, roi=roi)


# strain, bound on the strain-field mean error (µε). 0.1 % and 1 %: the 50 µε target (measured
# <= 30 µε over seeds 1-3). 5 %: a 32 px block that only translates sees 1.6 px of internal
# deformation; its displacement noise (~0.05 px) gives up to ~110 µε in the mean (seeds 1-3).
@pytest.mark.parametrize("eps,bound", [(0.001, 50), (0.01, 50), (0.05, 150)])
def test_uniform_uniaxial_measured(eps, bound):
    f = measured(synthetic.uniaxial(eps, 0.3, center=(C, C)), search=16)
    e = optistrain.strain(f, window=5)
    assert e.valid.sum() > 500
    assert abs(e.mean(e.exx) - eps) * 1e6 <= bound
    assert abs(e.mean(e.eyy) + 0.3 * eps) * 1e6 <= bound
    assert abs(e.mean(e.exy)) * 1e6 <= bound
    assert abs(e.mean(e.green.exx) - (eps + eps**2 / 2)) * 1e6 <= bound


def test_pure_shear_measured():
    f = measured(synthetic.pure_shear(0.01, center=(C, C)))
    e = optistrain.strain(f)
    assert abs(e.mean(e.exy) - 0.005) * 1e6 <= 45
    assert abs(e.mean(e.exx)) * 1e6 <= 45 and abs(e.mean(e.eyy)) * 1e6 <= 45
    assert abs(np.median(e.angle[e.valid]) - math.pi / 4) < 0.02


def test_rigid_rotation_measured():
    f = measured(synthetic.rotation(5.0, center=(C, C)), search=20, roi_half=180)
    e = optistrain.strain(f)
    assert e.valid.sum() > 300
    # A 32 px block turned by 5° (corners move 1.4 px relative to a translation) is matched with a
    # bias: measured 244 µε in the mean (seed 1), hence the looser bound than for pure strain.
    small = math.cos(math.radians(5)) - 1  # -3805 µε: the small strain is not zero
    assert abs(e.mean(e.exx) - small) * 1e6 <= 400
    assert abs(e.mean(e.eyy) - small) * 1e6 <= 400
    for comp in (e.green.exx, e.green.eyy, e.green.exy):
        assert abs(e.mean(comp)) * 1e6 <= 400


def test_linear_strain_gradient_measured():
    a, b = 0.001, 1.5e-5  # exx from 0.1 % to ~0.8 % across the image, about the centre
    fx = lambda X: a * (X[:, 0] - C) + 0.5 * b * (X[:, 0] - C) ** 2  # noqa: E731
    fld = synthetic.FunctionField(lambda X: np.column_stack([fx(X), np.zeros(len(X))]))
    f = measured(fld)
    e = optistrain.strain(f, window=5)
    truth = a + b * (f.points[:, 0] - C)
    err = (e.exx - truth)[e.valid]
    assert abs(err.mean()) * 1e6 <= 45
    assert np.sqrt(np.mean(err**2)) * 1e6 <= 400


def test_sequence_frames():
    strains = [0.0, 0.004, 0.008]
    frames = list(synthetic.sequence((256, 256), [synthetic.uniaxial(s, 0.3, center=(127.5, 127.5)) for s in strains],
                                     noise=1.0, seed=5))
    fields = [optistrain.match(frames[0], cur, block=32, step=16, search=8) for cur in frames]
    r = Result(fields[0].points, np.stack([f.u for f in fields]), np.stack([f.valid for f in fields]),
               fields[0].grid_shape)
    e = optistrain.strain(r)
    assert e.exx.shape == (3, len(r.points)) and e.valid.shape == (3, len(r.points))
    np.testing.assert_allclose(e.mean(e.exx), strains, atol=80e-6)
    d = e.to_dict()
    assert d["small_exx"].shape == (3, len(r.points)) and d["units"] == "px"


def test_dic_challenge_sample14():
    path = shared_data("dicc1_sample14")
    import cv2
    ref = cv2.imread(str(path / "Sample14 Reference.tif"), cv2.IMREAD_UNCHANGED)
    cur = cv2.imread(str(path / "Sample 14 L1 Amp0.1.tif"), cv2.IMREAD_UNCHANGED)
    table = np.loadtxt(path / "Sample 14 Commanded Displacement.csv", delimiter=",", skiprows=3)
    f = optistrain.match(ref, cur, block=32, step=16, search=4)
    e = optistrain.strain(f, window=5)
    x = f.points[:, 0]
    truth = np.interp(x, table[:, 0], table[:, 2]) * 1e-6  # commanded exx, µε -> dimensionless
    keep = e.valid & (x > 150) & (x < 1200)  # L1's low-frequency part, well resolved by a 5 x 16 px window
    err = (e.exx - truth)[keep]
    rms = np.sqrt(np.mean(err**2)) * 1e6
    assert rms <= 250, rms
    assert np.corrcoef(e.exx[keep], truth[keep])[0, 1] > 0.8  # measured 0.87


def test_pointwise_strain_from_the_icgn_shape_function():
    # method="shape" takes each subset's own gradient: no window. Measured: field mean within
    # 16 µε, pointwise scatter ~500 µε (no averaging over neighbours).
    field = synthetic.uniaxial(0.01, 0.3, center=(C, C))
    ref, cur = synthetic.pair((SIZE, SIZE), field=field, noise=1.0, seed=2)
    f = optistrain.match(ref, cur, block=32, step=16, search=8, refine="icgn")
    e = optistrain.strain(f, method="shape")
    assert e.window == 1 and e.valid.mean() > 0.9
    assert abs(e.mean(e.exx) - 0.01) < 45e-6 and abs(e.mean(e.eyy) + 0.003) < 45e-6
    with pytest.raises(ValueError, match="refine"):
        optistrain.strain(optistrain.match(ref, cur, block=32, step=16, search=8, refine=None), method="shape")


def test_strain_and_filters_do_not_depend_on_threads():
    """Every OpenMP loop takes the threads setting: the same bits with 1 and 2 threads."""
    field = synthetic.uniaxial(0.01, center=(127.5, 127.5))
    ref, cur = synthetic.pair((256, 256), field=field, noise=1.0, seed=8)
    one = optistrain.match(ref, cur, block=24, search=4, threads=1)
    two = optistrain.match(ref, cur, block=24, search=4, threads=2)
    assert one.u.tobytes() == two.u.tobytes()
    for method in ("fit", "differences"):
        a = optistrain.strain(one, method=method, threads=1)
        b = optistrain.strain(one, method=method, threads=2)
        assert a.grad.tobytes() == b.grad.tobytes() and a.von_mises.tobytes() == b.von_mises.tobytes()


def test_neighbour_support():
    """A valid point among lost ones gets no strain; a region's straight edges and corners keep
    theirs when the points beside them were not measurable (low_texture, outside)."""
    from optistrain import Status

    r = exact(synthetic.uniaxial(0.01), (320, 320))  # 19 x 19 grid
    rows, cols = r.grid_shape
    grid = np.arange(rows * cols).reshape(rows, cols)
    lost = np.zeros((rows, cols), bool)
    lost[2:12, 2:12] = True                      # a region the tracking lost ...
    lost[5:8, 5:8] = False                       # ... holding a 3 x 3 cluster of valid points
    lost[9, 9] = False                           # ... and one isolated valid point
    r.valid[:] = ~lost.ravel()
    r.u[grid[5, 5]] += (8.0, -6.0)               # a spurious match in the cluster (a search-window away)
    cluster = grid[5:8, 5:8].ravel()
    plain = optistrain.strain(Result(r.points, r.u, r.valid, r.grid_shape), support=0.0)
    assert plain.valid[cluster].all() and plain.valid[grid[9, 9]] is np.False_  # 1 point: no plane
    assert np.abs(plain.exx[cluster] - 0.01).max() > 0.05                      # 8 % off (measured 0.08)
    e = optistrain.strain(Result(r.points, r.u, r.valid, r.grid_shape))
    assert not e.valid[cluster].any()
    away = np.zeros((rows, cols), bool)
    away[14:, :] = True                          # far from the lost region: untouched
    assert e.valid[away.ravel()].all()
    np.testing.assert_allclose(e.exx[away.ravel()], 0.01, atol=1e-12)
    # a measured rectangle on a background that was never measurable: its edges and corners keep strain
    inside = np.zeros((rows, cols), bool)
    inside[4:15, 6:13] = True
    status = np.where(inside, np.uint8(Status.ok), np.uint8(Status.low_texture)).ravel()
    field = optistrain.Field(points=r.points, u=exact(synthetic.uniaxial(0.01), (320, 320)).u,
                             score=np.ones(rows * cols), status=status, grid_shape=r.grid_shape)
    e = optistrain.strain(field)
    assert np.array_equal(e.valid, inside.ravel())
    np.testing.assert_allclose(e.exx[e.valid], 0.01, atol=1e-12)
    # without statuses the background counts against the corners (9 of their 25 window points valid)
    bare = optistrain.strain(Result(field.points, field.u, inside.ravel(), field.grid_shape))
    assert not bare.valid[grid[4, 6]] and bare.valid[grid[9, 9]]
    with pytest.raises(ValueError, match="support"):
        optistrain.strain(field, support=1.5)
