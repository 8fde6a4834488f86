"""Calibration against chessboards rendered with a known camera matrix and distortion."""

from __future__ import annotations

import json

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


# ------------------------------------------------------------------ degenerate input, bad files

from optistrain.analysis.calibration import CalibrationError, CalibrationWarning  # noqa: E402


@pytest.fixture(scope="module")
def views():
    return [render(np.array(r, float), np.array(t, float)) for r, t in POSES[:6]]


def test_repeated_and_parallel_views_are_refused(views):
    """One view four times (OpenCV alone returns fx = 7718 px for a true 800 with RMS 0.013 px), views
    whose board planes are parallel (only turned about the optical axis and shifted: fx comes out
    428 px for a true 900, with a covariance that says +-0.06 %), and near-identical views."""
    with pytest.raises(CalibrationError, match=r"only 1 of the 4 views .* \(repeated: 1 = 0, 2 = 0, 3 = 0\)"):
        optistrain.calibrate([views[0]] * 4, board=BOARD, square=SQUARE)
    parallel = [render(np.array([0.0, 0.0, 0.1 * k]), np.array([-20.0 + 3 * k, -12.0 + 2 * k, 110.0])) for k in range(5)]
    with pytest.raises(CalibrationError, match="parallel planes"):
        optistrain.calibrate(parallel, board=BOARD, square=SQUARE)
    r, t = (np.array(v, float) for v in POSES[0])
    near = [render(r + 0.002 * k, t + 0.05 * k) for k in range(5)]
    with pytest.raises(CalibrationError, match="parallel planes|not determine"):
        optistrain.calibrate(near, board=BOARD, square=SQUARE)


def test_a_repeated_view_among_good_ones_is_left_out(views):
    with pytest.warns(CalibrationWarning, match=r"views 4 = 0 show the board where an earlier view does"):
        with_repeat = optistrain.calibrate(views[:4] + [views[0]], board=BOARD, square=SQUARE)
    alone = optistrain.calibrate(views[:4], board=BOARD, square=SQUARE)
    np.testing.assert_array_equal(with_repeat.camera_matrix, alone.camera_matrix)
    assert abs(alone.camera_matrix[0, 0] / K[0, 0] - 1) < 0.005


def test_too_few_corners_and_implausible_focal_length():
    """A 3x3-corner board, small in noisy images: the calibration's own standard deviation of fx
    (15 % here) refuses it; a 125-image-width focal length is computed but warned about."""
    rng = np.random.default_rng(0)
    small = [np.clip(optistrain.synthetic.chessboard_view(K, DIST, np.array(r, float), np.array(t, float), (H, W),
                                                          (3, 3), 4.0) + rng.normal(0, 25, (H, W)), 0, 255).astype(np.uint8)
             for r, t in POSES[:3]]
    with pytest.raises(CalibrationError, match=r"do not determine the focal length .* more corners"):
        optistrain.calibrate(small, board=(3, 3), square=4.0)
    tele = np.array([[1e5, 0, 400.0], [0, 1e5, 300.0], [0, 0, 1]])   # 125 image widths
    far = [optistrain.synthetic.chessboard_view(tele, np.zeros(5), np.array(r, float),
                                                np.array([t[0], t[1], t[2] * 12000 / 110]), (H, W), BOARD, SQUARE)
           for r, t in POSES[:8]]
    with pytest.warns(CalibrationWarning, match="implausible focal length"):
        optistrain.calibrate(far, board=BOARD, square=SQUARE)


def test_bad_arguments_give_one_line(views):
    for kwargs, message in ((dict(square=np.inf), "square must be the square size in mm, a finite number > 0"),
                            (dict(square="5mm"), "square must be"), (dict(board=(9, 6.5)), "board must be"),
                            (dict(board=(2, 6)), "board must be .* 3..1000")):
        with pytest.raises(ValueError, match=message) as info:
            optistrain.calibrate(views[:3], **{"board": BOARD, "square": SQUARE, **kwargs})
        assert "\n" not in str(info.value)
    for images, message in (([np.zeros((0, 0))] * 3, r"images\[0\] must be at least 16 x 16"),
                            ([np.full((60, 80), np.nan)] * 3, r"images\[0\] contains NaN"),
                            ([views[0], "view.png", views[1]], r"images\[1\] must be an array of numbers"),
                            (views[0], "one 2-D array"), (5, "sequence of 2-D arrays")):
        with pytest.raises((ValueError, TypeError), match=message):
            optistrain.calibrate(images, board=BOARD, square=SQUARE)


def test_calibration_files_are_checked_against_their_schema(cal, tmp_path):
    path = tmp_path / "cal.json"
    cal.save(path)
    loaded = optistrain.Calibration.load(path)
    np.testing.assert_array_equal(loaded.camera_matrix, cal.camera_matrix)
    good = {**cal.to_dict(), "homography": None, "units": "px"}  # (other tests may have set a scale on cal)
    cases = [({"a": 1}, "unknown key 'a'"), ({}, "neither a camera model"), ([1, 2], "must be a JSON object"),
             ({**good, "camera_matrix": [[1, 0], [0, 1]]}, "camera_matrix must be null or 3x3"),
             ({**good, "camera_matrix": [[-900, 0, 400], [0, 900, 300], [0, 0, 1]]}, "fx and fy > 0"),
             ({**good, "dist_coeffs": [0.1, 0.2, 0.3]}, "dist_coeffs must be"),
             ({**good, "image_size": [800.5, 600]}, "image_size must be"),
             ({**good, "homography": [[0, 0, 0], [0, 0, 0], [0, 0, 1]]}, "determinant is 0"),
             ({**good, "units": "mm"}, "units must be"), ({**good, "rms": "low"}, "rms must be")]
    for content, message in cases:
        path.write_text(json.dumps(content))
        with pytest.raises(CalibrationError, match=message) as info:
            optistrain.Calibration.load(path)
        assert str(path) in str(info.value) and "\n" not in str(info.value)
    path.write_text("{not json")
    with pytest.raises(CalibrationError, match="is not a JSON calibration file"):
        optistrain.Calibration.load(path)


def test_run_refuses_a_calibration_file_that_is_not_one(tmp_path, capsys):
    from optistrain.app.cli import main

    folder = tmp_path / "frames"
    folder.mkdir()
    for k, img in enumerate(optistrain.synthetic.sequence((64, 64), [optistrain.synthetic.Translation(0.2 * k, 0)
                                                                      for k in range(3)], noise=1.0, seed=1)):
        cv2.imwrite(str(folder / f"f_{k}.png"), img)
    (tmp_path / "cal.json").write_text('{"a": 1}')
    code = main(["run", "--images", str(folder), "--calibration", str(tmp_path / "cal.json"), "--out",
                 str(tmp_path / "r.h5"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "cal.json: unknown key 'a'" in err, err
    assert not (tmp_path / "r.h5").exists()
