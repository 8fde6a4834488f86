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
    """Anti-aliased chessboard seen through the camera: every pixel is undistorted exactly
    (cv2.undistortPointsIter to 1e-12), cast onto the board plane, and the checker value is a
    linear ramp over the pixel footprint across each edge."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    pix = np.column_stack([xs.ravel(), ys.ravel()]).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    nrm = cv2.undistortPointsIter(pix, K, dist, None, None, crit).reshape(-1, 2)
    R, _ = cv2.Rodrigues(rvec)
    Hb = np.column_stack([R[:, 0], R[:, 1], np.ravel(tvec)])  # board (X, Y, 1) -> normalised ray
    b = np.column_stack([nrm, np.ones(len(nrm))]) @ np.linalg.inv(Hb).T
    X = (b[:, 0] / b[:, 2]).reshape(H, W) / SQUARE + 1.0  # board squares; inner corner (0, 0) at 1
    Y = (b[:, 1] / b[:, 2]).reshape(H, W) / SQUARE + 1.0
    def ramp(t):  # ±1 square wave of period 2 with linear edges over one pixel's footprint
        fx, fy = np.gradient(t)
        w = np.hypot(fx, fy) + 1e-12
        d = (np.mod(t + 0.5, 2.0) - 1.0)  # distance-like coordinate in (-1, 1]
        dist_edge = 0.5 - np.abs(np.abs(d) - 0.5)
        s = np.sign(0.5 - np.abs(d))
        return s * np.clip(dist_edge / w, 0, 1)
    inside = (X > 0) & (X < BOARD[0] + 1) & (Y > 0) & (Y < BOARD[1] + 1)
    val = 0.5 + 0.5 * ramp(X) * ramp(Y)
    img = np.where(inside, 30 + 190 * val, 128.0)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


POSES = [((0.1, -0.2, 0.05), (-20, -12, 110)), ((-0.3, 0.1, -0.1), (-25, -15, 120)),
         ((0.25, 0.3, 0.2), (-18, -14, 105)), ((-0.1, -0.35, 0.0), (-10, -10, 115)),
         ((0.35, -0.05, -0.2), (-28, -8, 125)), ((0.0, 0.4, 0.1), (-22, -18, 100)),
         ((-0.25, -0.25, 0.3), (-8, -20, 118)), ((0.15, 0.15, -0.3), (-30, -5, 112))]


@pytest.fixture(scope="module")
def cal():
    imgs = [render(np.array(r, float), np.array(t, float)) for r, t in POSES]
    return optistrain.calibrate(imgs, board=BOARD, square=SQUARE)


def test_intrinsics(cal):
    fx, fy = cal.camera_matrix[0, 0], cal.camera_matrix[1, 1]
    assert abs(fx / K[0, 0] - 1) < 0.005 and abs(fy / K[1, 1] - 1) < 0.005
    assert cal.rms < 0.2 and len(cal.per_view_errors) == len(POSES)


def test_undistortion_residual(cal):
    img = render(np.array((0.2, -0.3, 0.1)), np.array((-24.0, -16.0, 95.0)))
    obj = np.mgrid[0:BOARD[0], 0:BOARD[1]].T.reshape(-1, 2) * SQUARE
    def residual(image):
        c = optistrain.calibration.find_corners(image, BOARD)
        Hm, _ = cv2.findHomography(obj, c, 0)
        p = cv2.perspectiveTransform(obj.reshape(-1, 1, 2).astype(np.float64), Hm).reshape(-1, 2)
        return np.sqrt(np.mean(np.sum((p - c) ** 2, axis=1)))
    assert residual(img) > 0.5  # distortion is visible: a planar board is not a homography
    assert residual(cal.undistort(img)) < 0.1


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
