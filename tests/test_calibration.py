"""Calibration against chessboards rendered with a known camera matrix and distortion."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

import optistrain  # noqa: E402

W, H = 800, 600
K = np.array([[900.0, 0, 401.3], [0, 905.0, 298.7], [0, 0, 1]])
DIST = np.array([-0.18, 0.06, 0.0008, -0.0005, 0.0])
BOARD, SQUARE = (9, 6), 5.0


def render(rvec, tvec, dist=DIST):
    """A chessboard seen through the test camera, with exact geometry (the project's generator)."""
    return optistrain.synthetic.chessboard_view(K, dist, rvec, tvec, (H, W), BOARD, SQUARE)


POSES = [((0.1, -0.2, 0.05), (-20, -12, 110)), ((-0.3, 0.1, -0.1), (-25, -15, 120)),
         ((0.25, 0.3, 0.2), (-18, -14, 105)), ((-0.1, -0.35, 0.0), (-10, -10, 115)),
         ((0.35, -0.05, -0.2), (-28, -8, 125)), ((0.0, 0.4, 0.1), (-22, -18, 100)),
         ((-0.25, -0.25, 0.3), (-8, -20, 118)), ((0.15, 0.15, -0.3), (-30, -5, 112))]
# Eight more, spread at random (fixed seed): 16 views pin the principal point and distortion down.
_rng = np.random.default_rng(1)
POSES += [(tuple(np.r_[_rng.uniform(-0.4, 0.4, 2), _rng.uniform(-0.3, 0.3)]),
           (_rng.uniform(-35, -5), _rng.uniform(-22, -2), _rng.uniform(95, 125))) for _ in range(8)]


@pytest.fixture(scope="module")
def cal():
    imgs = [render(np.array(r, float), np.array(t, float)) for r, t in POSES]
    return optistrain.calibrate(imgs, board=BOARD, square=SQUARE, flags=cv2.CALIB_FIX_K3)  # true k3 = 0


def test_intrinsics(cal):
    fx, fy = cal.camera_matrix[0, 0], cal.camera_matrix[1, 1]
    assert abs(fx / K[0, 0] - 1) < 0.005 and abs(fy / K[1, 1] - 1) < 0.005
    assert len(cal.per_view_errors) == len(POSES)
    assert cal.rms < 0.045  # exact renderings: measured 0.03 px (bound 1.5x)


def test_undistortion_residual(cal):
    # Where the views cover the image, undistorting with the recovered model must give the ideal
    # pinhole image up to a projective transform (which the plane homography absorbs when the
    # scale is set): the rest is the undistortion error, in pixels.
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(150, 650, 500), rng.uniform(100, 500, 500)])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    ideal = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, DIST, criteria=crit).reshape(-1, 2) * K[[0, 1], [0, 1]]
    undone = cal.undistort_points(pts)
    undone = (undone - cal.camera_matrix[:2, 2]) / np.diag(cal.camera_matrix)[:2] * K[[0, 1], [0, 1]]
    projective, _ = cv2.findHomography(undone, ideal, 0)
    mapped = cv2.perspectiveTransform(undone.reshape(-1, 1, 2), projective).reshape(-1, 2)
    residual = np.linalg.norm(mapped - ideal, axis=1)
    assert np.sqrt(np.mean(residual ** 2)) < 0.1 and residual.max() < 0.1  # measured 0.0025 / 0.012 px


def test_plane_distance_and_storage(cal, tmp_path):
    r, t = np.array((0.05, -0.1, 0.02)), np.array((-20.0, -12.0, 110.0))
    cal.set_plane(render(r, t), BOARD, SQUARE)
    P = np.array([[2.5, 7.5, 0.0], [37.5, 17.5, 0.0]])  # board points off the corners, mm
    pix, _ = cv2.projectPoints(P, r, t, K, DIST)
    mm = cal.to_plane(pix.reshape(-1, 2), distorted=True)
    d_true = np.linalg.norm(P[1, :2] - P[0, :2])
    assert abs(np.linalg.norm(mm[1] - mm[0]) / d_true - 1) < 0.001
    cal.save(tmp_path / "cal.json")
    back = optistrain.Calibration.load(tmp_path / "cal.json")
    np.testing.assert_allclose(back.camera_matrix, cal.camera_matrix)
    np.testing.assert_allclose(back.to_plane([[100, 200]]), cal.to_plane([[100, 200]]))


def test_scale_bar_and_errors():
    c = optistrain.Calibration().set_scale_bar((10, 10), (110, 10), 25.0)
    np.testing.assert_allclose(c.to_plane([[50, 50]]), [[12.5, 12.5]])
    with pytest.raises(ValueError, match="found in 0"):
        optistrain.calibrate([np.zeros((100, 100), np.uint8)] * 3)


def distort(image: np.ndarray, camera: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """What a camera with this lens records of an ideal (undistorted) image: each recorded pixel
    p_d shows the ideal image at undistort(p_d)."""
    import cv2

    h, w = image.shape
    grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), -1)
    ideal = cv2.undistortPoints(grid.reshape(-1, 1, 2), camera, dist, P=camera).reshape(h, w, 2)
    return cv2.remap(image.astype(np.float32), ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32),
                     cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


def test_match_with_calibration_undistorts_first():
    field = optistrain.synthetic.Translation(3.3, -2.1)
    ref, cur = optistrain.synthetic.pair((320, 320), field=field, noise=0.5, seed=4, bits=None)
    camera = np.array([[400.0, 0, 159.5], [0, 400.0, 159.5], [0, 0, 1]])
    dist = np.array([-0.25, 0.05, 0, 0, 0])
    cal = optistrain.Calibration(camera_matrix=camera, dist_coeffs=dist, image_size=(320, 320))
    recorded = distort(ref, camera, dist), distort(cur, camera, dist)
    options = dict(block=32, step=16, search=8, roi=None)
    raw = optistrain.match(*recorded, **options)
    fixed = optistrain.match(*recorded, calibration=cal, **options)
    inner = (np.abs(fixed.points - 159.5) < 110).all(axis=1)  # away from the replicated border
    err_fixed = fixed.u[inner & fixed.valid] - [3.3, -2.1]
    err_raw = raw.u[inner & raw.valid] - [3.3, -2.1]
    assert np.sqrt(np.mean(np.sum(err_fixed ** 2, axis=1))) < 0.03
    assert np.sqrt(np.mean(np.sum(err_raw ** 2, axis=1))) > 0.1  # the lens really matters here
    assert fixed.settings["calibration"]["camera_matrix"][0][0] == 400.0


def test_to_mm_carries_the_shape_gradient_through_a_perspective_plane():
    """to_mm maps an IC-GN gradient F to J(x) F J(X)^-1: checked against central differences of the
    mapped motion X -> H(X + u(X)) for an affine pixel field under a tilted-plane homography."""
    from optistrain.data.field import Field

    c = optistrain.Calibration()
    c.homography = np.array([[0.05, 0.002, 1.0], [0.001, 0.049, 2.0], [2e-5, 3e-5, 1.0]])
    G = np.array([[0.01, 0.003], [-0.002, -0.004]])
    X = np.array([[100.0, 200.0], [350.0, 40.0], [10.0, 480.0]])
    u = X @ G.T + (1.5, -0.7)
    f = Field(points=X, u=u, score=np.ones(3), status=np.zeros(3, np.uint8), grid_shape=(1, 3),
              gradient=np.repeat(G[None], 3, axis=0))
    mm = c.to_mm(f)
    h = 1e-3
    for i, x in enumerate(X):
        dQ, dP = np.zeros((2, 2)), np.zeros((2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            q = [c.to_plane([(x + s * e) + G @ (x + s * e) + (1.5, -0.7)])[0] for s in (1, -1)]
            p = [c.to_plane([x + s * e])[0] for s in (1, -1)]
            dQ[:, j], dP[:, j] = (q[0] - q[1]) / (2 * h), (p[0] - p[1]) / (2 * h)
        np.testing.assert_allclose(mm.gradient[i], dQ @ np.linalg.inv(dP) - np.eye(2), atol=1e-8)
    # a pure scale leaves a gradient unchanged
    np.testing.assert_allclose(optistrain.Calibration.from_scale(0.02).to_mm(f).gradient, f.gradient, atol=1e-15)


@pytest.mark.parametrize("turn", [0.0, np.pi])
def test_plane_axes_run_the_way_the_image_does(cal, turn):
    """Whichever of its two 180-degree orientations OpenCV finds the board in, the plane's x runs to
    the right and y down in the image, with the origin at the top-left inner corner."""
    centre = np.array([20.0, 12.5, 0.0])   # the 9 x 6 board's middle, mm
    r = np.array([0.05, -0.08, turn])
    R, _ = cv2.Rodrigues(r)
    t = np.array([0.0, 0.0, 110.0]) - R @ centre
    plane = optistrain.Calibration(camera_matrix=cal.camera_matrix, dist_coeffs=cal.dist_coeffs,
                                   image_size=cal.image_size).set_plane(render(r, t), BOARD, SQUARE)
    P = np.array([[5.0, 5.0, 0.0], [35.0, 5.0, 0.0], [5.0, 20.0, 0.0]])
    pix, _ = cv2.projectPoints(P, r, t, K, DIST)
    mm = plane.to_plane(pix.reshape(-1, 2), distorted=True)
    expected = P[:, :2] if turn == 0 else np.array([40.0, 25.0]) - P[:, :2]   # board turned: origin opposite
    np.testing.assert_allclose(mm, expected, atol=0.02)
    x_step = plane.to_plane([[410.0, 300.0]]) - plane.to_plane([[400.0, 300.0]])
    y_step = plane.to_plane([[400.0, 310.0]]) - plane.to_plane([[400.0, 300.0]])
    assert x_step[0, 0] > 0.5 and y_step[0, 1] > 0.5
