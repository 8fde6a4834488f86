"""Camera calibration and real scale (method.md §1 and §7, the paper's §3.4, eq. 10-11).

Zhang's method through OpenCV: chessboard inner corners found (``findChessboardCorners``, refined
by ``cornerSubPix``) in several views, intrinsics and lens distortion (radial k1, k2, k3 and
tangential p1, p2: OpenCV's model) by ``calibrateCamera``. Frames are undistorted with maps
precomputed once (``initUndistortRectifyMap`` + ``remap``). The scale onto the specimen plane is
a plane homography from undistorted pixels to millimetres (from one view of the target lying on
the specimen, from a known mm/px factor, or from a scale bar); positions and displacements are
converted by mapping reference and current positions through it, never by scaling displacements
where the mapping is not uniform.

Pixel coordinates follow the project's convention: (x, y) = (column, row), origin at the centre of
the top-left pixel (OpenCV's convention too).
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from dataclasses import dataclass, field as dataclass_field

import numpy as np

from ..io.grey import to_grey

__all__ = ["CALIBRATION_KEYS", "Calibration", "CalibrationError", "CalibrationWarning", "calibrate"]


class CalibrationError(ValueError):
    """Calibration input that cannot give a trustworthy camera model, or a calibration file that
    does not follow its schema (:data:`CALIBRATION_KEYS`); the message names what and why."""


class CalibrationWarning(UserWarning):
    """A calibration that was computed but is poorly determined or implausible (the message says
    which value and what to do)."""


# The schema of a calibration (JSON file, ``Calibration.to_dict``): key -> what it holds.
CALIBRATION_KEYS = {
    "camera_matrix": "null or 3x3 numbers [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], fx and fy > 0 (px)",
    "dist_coeffs": "null or 4, 5, 8, 12 or 14 numbers (OpenCV: k1, k2, p1, p2[, k3, ...])",
    "image_size": "null or two positive integers [width, height] (px)",
    "rms": "a number >= 0: RMS reprojection error (px)",
    "per_view_errors": "null or a list of numbers >= 0 (px)",
    "homography": "null or 3x3 numbers, invertible: undistorted px -> specimen-plane mm",
    "units": "'px' (no homography) or 'mm' (with one)",
}
_DIST_SIZES = (4, 5, 8, 12, 14)
# Relative standard deviation of fx or fy (from the calibration's own covariance) above which the
# views do not determine the focal length: refused; above _WARN_STD: a warning.
_MAX_STD, _WARN_STD = 0.05, 0.01
_MIN_TILT_DEG, _WARN_TILT_DEG = 2.0, 8.0  # spread of the board normals over the views
_SAME_VIEW_PX = 0.5  # views whose corners agree to this RMS (px) show the board in the same place


def _cv2():
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - opencv is a dependency of calibration only
        raise ImportError("optistrain.calibrate needs OpenCV: pip install opencv-python-headless") from exc
    return cv2


def _gray8(image, name="image") -> np.ndarray:
    img = np.asarray(image)
    if img.dtype.kind not in "uif" and img.dtype != bool:
        raise TypeError(f"{name} must be an array of numbers, got dtype {img.dtype}")
    if img.ndim == 3 and img.shape[2] in (1, 3, 4):
        img = to_grey(img)  # the package's one colour rule (BT.601), RGB order as numpy images have it
    if img.ndim != 2:
        raise ValueError(f"{name} must be a 2-D greyscale (or H x W x 3) image, got shape {img.shape}")
    if min(img.shape) < 16:
        raise ValueError(f"{name} must be at least 16 x 16 pixels to show a chessboard, got shape {img.shape}")
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    if img.dtype != np.uint8:
        lo, hi = float(np.min(img)), float(np.max(img))
        img = np.zeros(img.shape, np.uint8) if hi <= lo else np.rint(255 * (img - lo) / (hi - lo)).astype(np.uint8)
    return np.ascontiguousarray(img)


def _board(board, square) -> tuple[tuple[int, int], float, np.ndarray]:
    try:
        cols, rows = (int(v) for v in board)
        ok = (cols, rows) == tuple(board) and 3 <= cols <= 1000 and 3 <= rows <= 1000
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"board must be (inner corners per row, per column), two integers 3..1000 (OpenCV's limits), got {board!r}")
    try:
        square = float(square)
    except (TypeError, ValueError):
        square = math.nan
    if not (math.isfinite(square) and square > 0):
        raise ValueError(f"square must be the square size in mm, a finite number > 0, got {square!r}")
    obj = np.zeros((rows * cols, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return (cols, rows), square, obj


def find_corners(image, board=(9, 6)) -> np.ndarray | None:
    """Chessboard inner corners (cols*rows, 2) in pixels, refined to sub-pixel, or None if not found.

    Corners are ordered row by row as OpenCV returns them (matching board coordinates
    ``(i * square, j * square)``, i along a row).
    """
    cv2 = _cv2()
    img = _gray8(image)
    size = (int(board[0]), int(board[1]))
    found, corners = cv2.findChessboardCorners(img, size, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    corners = cv2.cornerSubPix(img, corners, (7, 7), (-1, -1), criteria)
    return corners.reshape(-1, 2).astype(np.float64)


@dataclass
class Calibration:
    """Camera model and plane scale.

    Attributes
    ----------
    camera_matrix : (3, 3) ndarray or None
        Intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels. None when only a scale is known
        (then images are used as they are).
    dist_coeffs : (5,) ndarray or None
        OpenCV distortion (k1, k2, p1, p2, k3).
    image_size : (width, height) or None
    rms : float
        RMS reprojection error of the calibration, pixels (0 without one).
    per_view_errors : (views,) ndarray
        RMS reprojection error of each view, pixels.
    homography : (3, 3) ndarray or None
        Undistorted pixel -> specimen-plane millimetres (homogeneous). None: no scale set.
    """

    camera_matrix: np.ndarray | None = None
    dist_coeffs: np.ndarray | None = None
    image_size: tuple[int, int] | None = None
    rms: float = 0.0
    per_view_errors: np.ndarray = dataclass_field(default_factory=lambda: np.zeros(0))
    homography: np.ndarray | None = None
    _maps: tuple | None = dataclass_field(default=None, repr=False, compare=False)

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_scale(cls, mm_per_px: float, **kw) -> "Calibration":
        """A calibration with a known uniform scale only (mm per undistorted pixel)."""
        cal = cls(**kw)
        return cal.set_scale(mm_per_px)

    @property
    def units(self) -> str:
        """Unit positions convert to: "mm" once a scale is set, else "px"."""
        return "px" if self.homography is None else "mm"

    # ---------------------------------------------------------------- undistortion
    def _check_image(self, img: np.ndarray) -> None:
        if self.image_size is not None and (img.shape[1], img.shape[0]) != tuple(self.image_size):
            raise ValueError(f"image of shape {img.shape} does not match the calibrated size "
                             f"(width, height) = {tuple(self.image_size)}")

    def undistort(self, image, interpolation: str = "cubic") -> np.ndarray:
        """Image with lens distortion removed (same camera matrix, same size), by remapping with maps
        precomputed on first use. Returns the input unchanged without a camera model; float images
        stay float (float32), integer images keep their dtype."""
        if self.camera_matrix is None:
            return np.asarray(image)
        cv2 = _cv2()
        img = np.asarray(image)
        if img.ndim != 2:
            raise ValueError(f"image must be 2-D, got shape {img.shape}")
        self._check_image(img)
        if self._maps is None:
            size = tuple(int(v) for v in self.image_size) if self.image_size is not None else (img.shape[1], img.shape[0])
            self._maps = cv2.initUndistortRectifyMap(self.camera_matrix, self.dist_coeffs, None, self.camera_matrix,
                                                     size, cv2.CV_32FC1)
        inter = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "lanczos": cv2.INTER_LANCZOS4}[interpolation]
        src = img.astype(np.float32) if img.dtype not in (np.uint8, np.uint16, np.float32) else img
        return cv2.remap(src, self._maps[0], self._maps[1], inter, borderMode=cv2.BORDER_REPLICATE)

    def undistort_points(self, points) -> np.ndarray:
        """Distorted pixel positions (n, 2) -> undistorted pixel positions (same camera matrix)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.camera_matrix is None:
            return pts.copy()
        cv2 = _cv2()
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs, None,
                                  self.camera_matrix, criteria=criteria)
        return out.reshape(-1, 2)

    # ---------------------------------------------------------------- scale
    def set_scale(self, mm_per_px: float) -> "Calibration":
        """Uniform scale: undistorted pixel (x, y) -> (x, y) * mm_per_px millimetres."""
        s = float(mm_per_px)
        if not (np.isfinite(s) and s > 0):
            raise ValueError(f"mm_per_px must be a positive number, got {mm_per_px!r}")
        self.homography = np.diag([s, s, 1.0])
        return self

    def set_scale_bar(self, p1, p2, distance_mm: float, *, distorted: bool = True) -> "Calibration":
        """Uniform scale from two image points a known distance apart (a scale bar on the plane).

        p1, p2 are pixel positions in the camera's (distorted, unless ``distorted=False``) image.
        """
        pts = np.array([p1, p2], dtype=np.float64).reshape(2, 2)
        if distorted:
            pts = self.undistort_points(pts)
        d = float(np.linalg.norm(pts[1] - pts[0]))
        if not d > 0:
            raise ValueError("scale bar end points must differ")
        return self.set_scale(float(distance_mm) / d)

    def set_plane(self, image, board=(9, 6), square: float = 5.0, *, distorted: bool = True) -> "Calibration":
        """Plane homography (undistorted px -> mm) from one view of the chessboard lying on the
        specimen plane. Plane coordinates (mm) run along the board's rows and columns, oriented
        the way the image runs (x to the right, y down, within 90 degrees: OpenCV finds a board in
        either of its two 180-degree orientations, and the one closer to the image's axes is
        taken), with the origin at the inner corner that is then first (top left)."""
        (cols, rows), square, obj = _board(board, square)
        img = self.undistort(image) if (distorted and self.camera_matrix is not None) else np.asarray(image)
        corners = find_corners(img, (cols, rows))
        if corners is None:
            raise ValueError(f"no {cols}x{rows} chessboard found in the plane image")
        along_x, along_y = corners[cols - 1] - corners[0], corners[-1] - corners[cols - 1]
        if along_x[0] + along_y[1] < 0:  # board axes within 90 degrees of the image's: same corners, reversed
            corners = corners[::-1].copy()
        cv2 = _cv2()
        H, _ = cv2.findHomography(corners, obj[:, :2].astype(np.float64), 0)
        self.homography = H / H[2, 2]
        return self

    def to_plane(self, points, *, distorted: bool = False) -> np.ndarray:
        """Pixel positions (n, 2) -> specimen-plane positions (n, 2), mm. ``distorted=True`` undistorts
        the points first (raw camera pixels); the default takes undistorted pixels (as measured on
        undistorted frames)."""
        if self.homography is None:
            raise ValueError("no scale set: use set_plane, set_scale or set_scale_bar first")
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if distorted:
            pts = self.undistort_points(pts)
        h = np.column_stack([pts, np.ones(len(pts))]) @ self.homography.T
        return h[:, :2] / h[:, 2:3]

    def to_mm(self, result):
        """A copy of a displacement result (``points``, ``u`` (n, 2) or (T, n, 2)) in millimetres on
        the specimen plane: points -> H(points), u -> H(points + u) - H(points), ``units="mm"``; a
        shape-function ``gradient`` is carried over as ``J(x) F J(X)^-1 - I`` with J the plane map's
        derivative. Pixels are taken as undistorted (frames undistorted before matching)."""
        if getattr(result, "units", "px") == "mm":
            raise ValueError("result is already in mm")
        points = np.asarray(result.points, dtype=np.float64)
        u = np.asarray(result.u, dtype=np.float64)
        P = self.to_plane(points)
        U = (self.to_plane((points + u).reshape(-1, 2)).reshape(u.shape) - P)
        if dataclasses.is_dataclass(result):
            extra = {}
            gradient = getattr(result, "gradient", None)
            if gradient is not None:  # F_mm = J(x) F J(X)^-1, J = d(plane)/d(pixel)
                eye = np.eye(2)
                F = eye + np.asarray(gradient, dtype=np.float64).reshape(u.shape[:-1] + (2, 2))
                J0 = self._plane_jacobian(points)
                J1 = self._plane_jacobian((points + u).reshape(-1, 2)).reshape(F.shape)
                extra["gradient"] = J1 @ F @ np.linalg.inv(J0) - eye
            return dataclasses.replace(result, points=P, u=U, units="mm", **extra)
        raise TypeError(f"to_mm needs a dataclass result (Field or a tracking result), got {type(result).__name__}")

    def _plane_jacobian(self, pixels: np.ndarray) -> np.ndarray:
        """(n, 2, 2) derivative of :meth:`to_plane` at (undistorted) pixel positions, mm/px: for
        the homography q = (H p)[:2] / (H p)[2], dq_i/dp_j = (H[i, j] - q_i H[2, j]) / (H p)[2]."""
        pts = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        H = self.homography
        h = np.column_stack([pts, np.ones(len(pts))]) @ H.T
        q = h[:, :2] / h[:, 2:3]
        return (H[None, :2, :2] - q[:, :, None] * H[None, 2:3, :2]) / h[:, 2, None, None]

    # ---------------------------------------------------------------- storage
    def to_dict(self) -> dict:
        """JSON-serialisable description (lists and numbers)."""
        arr = lambda a: None if a is None else np.asarray(a, dtype=np.float64).tolist()  # noqa: E731
        return {"camera_matrix": arr(self.camera_matrix), "dist_coeffs": arr(self.dist_coeffs),
                "image_size": None if self.image_size is None else [int(v) for v in self.image_size],
                "rms": float(self.rms), "per_view_errors": arr(self.per_view_errors),
                "homography": arr(self.homography), "units": self.units}

    @classmethod
    def from_dict(cls, d: dict, where: str = "calibration") -> "Calibration":
        """A calibration from its description (:meth:`to_dict`), validated against
        :data:`CALIBRATION_KEYS`: CalibrationError (one line, naming `where` and the key) for an
        unknown or missing key, a value of the wrong shape, or impossible intrinsics."""
        if not isinstance(d, dict):
            raise CalibrationError(f"{where} must be a JSON object with keys {', '.join(CALIBRATION_KEYS)}, got "
                                   f"{type(d).__name__}")
        unknown = [k for k in d if k not in CALIBRATION_KEYS]
        if unknown:
            raise CalibrationError(f"{where}: unknown key {unknown[0]!r}; a calibration has the keys "
                                   f"{', '.join(CALIBRATION_KEYS)} (written by 'optistrain calibrate')")
        if d.get("camera_matrix") is None and d.get("homography") is None:
            raise CalibrationError(f"{where} holds neither a camera model (camera_matrix) nor a scale (homography)")

        def matrix(key, shape):
            value = d.get(key)
            if value is None:
                return None
            try:
                a = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                a = None
            if a is None or (shape is not None and a.shape != shape) or (shape is None and a.ndim != 1) \
                    or not np.isfinite(a).all():
                raise CalibrationError(f"{where}: {key} must be {CALIBRATION_KEYS[key]}, got {value!r}"[:300])
            return a

        K, H = matrix("camera_matrix", (3, 3)), matrix("homography", (3, 3))
        dist, errors = matrix("dist_coeffs", None), matrix("per_view_errors", None)
        if K is not None and not (K[0, 0] > 0 and K[1, 1] > 0 and K[1, 0] == 0 and np.array_equal(K[2], [0, 0, 1])):
            raise CalibrationError(f"{where}: camera_matrix must be {CALIBRATION_KEYS['camera_matrix']}, got "
                                   f"{K.tolist()}")
        if dist is not None and (K is None or dist.size not in _DIST_SIZES):
            raise CalibrationError(f"{where}: dist_coeffs must be {CALIBRATION_KEYS['dist_coeffs']} and needs a "
                                   f"camera_matrix, got {dist.tolist()}")
        if K is not None and dist is None:
            dist = np.zeros(5)
        if H is not None and not abs(np.linalg.det(H)) > 0:
            raise CalibrationError(f"{where}: homography must be {CALIBRATION_KEYS['homography']} (its determinant "
                                   "is 0)")
        if errors is not None and (errors < 0).any():
            raise CalibrationError(f"{where}: per_view_errors must be {CALIBRATION_KEYS['per_view_errors']}")
        size = d.get("image_size")
        if size is not None:
            if not (isinstance(size, (list, tuple)) and len(size) == 2
                    and all(isinstance(v, int) and not isinstance(v, bool) and 0 < v < 2**31 for v in size)):
                raise CalibrationError(f"{where}: image_size must be {CALIBRATION_KEYS['image_size']}, got {size!r}")
            size = (int(size[0]), int(size[1]))
        rms = d.get("rms", 0.0)
        if isinstance(rms, bool) or not isinstance(rms, (int, float)) or not (math.isfinite(rms) and rms >= 0):
            raise CalibrationError(f"{where}: rms must be {CALIBRATION_KEYS['rms']}, got {rms!r}")
        units = d.get("units", "px" if H is None else "mm")
        if units != ("px" if H is None else "mm"):
            raise CalibrationError(f"{where}: units must be {CALIBRATION_KEYS['units']}, got {units!r}")
        return cls(camera_matrix=K, dist_coeffs=dist, image_size=size, rms=float(rms),
                   per_view_errors=np.zeros(0) if errors is None else errors, homography=H)

    def save(self, path) -> None:
        """Write the calibration as JSON."""
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(self.to_dict(), fh, indent=1)

    @classmethod
    def load(cls, path) -> "Calibration":
        """Read a calibration JSON file (:meth:`save`), validated against :data:`CALIBRATION_KEYS`.

        Raises FileNotFoundError, or CalibrationError naming the file for a file that is not JSON
        or does not follow the schema."""
        try:
            with open(path, encoding="utf-8") as fh:
                d = json.load(fh)
        except FileNotFoundError:
            raise FileNotFoundError(f"no calibration file at {path}") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"{path} is not a JSON calibration file ({exc})") from None
        return cls.from_dict(d, str(path))


def calibrate(images, board=(9, 6), square: float = 5.0, *, min_views: int = 3, flags: int = 0) -> Calibration:
    """Zhang calibration from several views of a planar chessboard.

    Parameters
    ----------
    images : sequence of (H, W) arrays
        Views of the board (all the same size), greyscale (or colour, averaged).
    board : (cols, rows)
        Inner corners per row and per column.
    square : float
        Square size, mm.
    min_views : int
        Views with the board found needed (>= 3: Zhang's method needs three for the five intrinsics).
    flags : int
        ``cv2.calibrateCamera`` flags (e.g. ``cv2.CALIB_FIX_K3``).

    Returns
    -------
    Calibration
        With camera matrix, distortion, RMS and per-view reprojection errors (pixels); no plane scale
        (use :meth:`Calibration.set_plane` etc.).

    Raises
    ------
    ValueError
        Images of different sizes or not images; CalibrationError (a ValueError) for fewer than
        `min_views` views with the board found (the message lists the views where it was not), fewer
        distinct views (a view repeated is left out with a :class:`CalibrationWarning`), board
        planes parallel in all views (Zhang's degenerate case), or views that do not determine the
        focal length (too few corners, too little tilt or noise: its standard deviation from the
        calibration's covariance above 5 % of it; above 1 % is a warning, as is an implausible
        focal length).
    """
    cv2 = _cv2()
    (cols, rows), square, obj = _board(board, square)
    if isinstance(images, np.ndarray) and images.ndim == 2:
        raise TypeError("images must be a sequence of views (a list of 2-D arrays), got one 2-D array")
    try:
        images = list(images)
    except TypeError:
        raise TypeError(f"images must be a sequence of 2-D arrays, got {type(images).__name__}") from None
    if not images:
        raise ValueError("calibrate needs at least one image")
    size = None
    objpoints, imgpoints, found, missing = [], [], [], []
    for k, image in enumerate(images):
        img = _gray8(image, f"images[{k}]")
        if size is None:
            size = (img.shape[1], img.shape[0])
        elif (img.shape[1], img.shape[0]) != size:
            raise ValueError(f"images[{k}] has shape {img.shape}, the first image {size[::-1]}")
        corners = find_corners(img, (cols, rows))
        if corners is None:
            missing.append(k)
            continue
        objpoints.append(obj)
        imgpoints.append(corners.astype(np.float32).reshape(-1, 1, 2))
        found.append(k)
    needed = max(3, int(min_views))
    if len(imgpoints) < needed:
        raise CalibrationError(f"a {cols}x{rows} chessboard was found in {len(imgpoints)} of {len(images)} views "
                               f"(not in views {missing}); at least {needed} are needed")
    objpoints, imgpoints, found = _distinct_views(objpoints, imgpoints, found, needed)
    try:
        rms, K, dist, rvecs, tvecs, std, _, _ = cv2.calibrateCameraExtended(objpoints, imgpoints, size, None, None,
                                                                            flags=flags)
    except cv2.error as exc:
        detail = " ".join(str(exc).split())[-200:]
        raise CalibrationError(f"OpenCV could not calibrate from these {len(imgpoints)} views ({detail})") from None
    _check_tilts(rvecs)
    _check_intrinsics(K, np.ravel(std), size)
    errors = []
    for o, p, r, t in zip(objpoints, imgpoints, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        errors.append(float(np.sqrt(np.mean(np.sum((proj - p).reshape(-1, 2) ** 2, axis=1)))))
    return Calibration(camera_matrix=K, dist_coeffs=dist.ravel()[:5].copy() if dist.size >= 5 else dist.ravel(),
                       image_size=size, rms=float(rms), per_view_errors=np.array(errors))


def _distinct_views(objpoints, imgpoints, found, needed: int):
    """The views that show the board somewhere new: a view whose corners agree with an earlier
    view's to _SAME_VIEW_PX (RMS) adds no information (it is the same pose) and is left out with a
    CalibrationWarning; fewer than `needed` distinct views raise CalibrationError."""
    keep, repeats = [], []
    for k, corners in enumerate(imgpoints):
        same = next((j for j in keep if float(np.sqrt(np.mean(np.sum((imgpoints[j] - corners) ** 2, axis=-1))))
                     < _SAME_VIEW_PX), None)
        if same is None:
            keep.append(k)
        else:
            repeats.append(f"{found[k]} = {found[same]}")
    if len(keep) < needed:
        raise CalibrationError(f"only {len(keep)} of the {len(imgpoints)} views with the board show it in different "
                               f"positions (repeated: {', '.join(repeats)}); at least {needed} distinct views are "
                               "needed, with the board tilted in different directions")
    if repeats:
        warnings.warn(f"views {', '.join(repeats)} show the board where an earlier view does (corners within "
                      f"{_SAME_VIEW_PX} px): left out of the calibration", CalibrationWarning, stacklevel=3)
    return [objpoints[k] for k in keep], [imgpoints[k] for k in keep], [found[k] for k in keep]


def _check_tilts(rvecs) -> None:
    """Refuse views whose board planes are all (nearly) parallel: Zhang's method is then degenerate
    (any focal length fits, and the covariance does not show it: 0.06 % for a true 900 px found as
    428 px); warn when they are hardly tilted against each other."""
    normals = np.array([_cv2().Rodrigues(np.asarray(r, dtype=np.float64))[0][:, 2] for r in rvecs])
    mean = normals.mean(axis=0)
    mean /= np.linalg.norm(mean)
    spread = float(np.degrees(np.arccos(np.clip(normals @ mean, -1.0, 1.0))).max())
    advice = "tilt the board in different directions between views (about 20-40 degrees)"
    if spread < _MIN_TILT_DEG:
        raise CalibrationError(f"the board lies in parallel planes in all views (normals within {spread:.2f} "
                               f"degrees of each other): the focal length is not determined; {advice}")
    if spread < _WARN_TILT_DEG:
        warnings.warn(f"the board is hardly tilted between views (normals within {spread:.1f} degrees): the focal "
                      f"length is poorly determined; {advice}", CalibrationWarning, stacklevel=3)


def _check_intrinsics(K: np.ndarray, std: np.ndarray, size: tuple[int, int]) -> None:
    """Refuse a focal length the views do not determine (its standard deviation from the
    calibration's covariance above _MAX_STD of it), warn above _WARN_STD or for an implausible
    focal length (outside 0.1-50 image widths, or fx/fy far from 1)."""
    fx, fy = float(K[0, 0]), float(K[1, 1])
    sx, sy = (float(v) for v in std[:2]) if std.size >= 2 else (math.inf, math.inf)
    rel = max(sx / fx, sy / fy) if fx > 0 and fy > 0 else math.inf
    advice = ("add views with the board tilted in different directions (about 20-40 degrees) and filling the image, "
              "or use a board with more corners")
    if not (math.isfinite(rel) and rel <= _MAX_STD):
        raise CalibrationError(f"the views do not determine the focal length (fx = {fx:.1f} +- {sx:.1f} px, "
                               f"fy = {fy:.1f} +- {sy:.1f} px): {advice}")
    if rel > _WARN_STD:
        warnings.warn(f"the focal length is poorly determined (fx = {fx:.1f} +- {sx:.1f} px, fy = {fy:.1f} +- "
                      f"{sy:.1f} px): {advice}", CalibrationWarning, stacklevel=3)
    width = max(size)
    if not (0.1 * width <= min(fx, fy) and max(fx, fy) <= 50 * width) or not 0.8 <= fx / fy <= 1.25:
        warnings.warn(f"implausible focal length fx = {fx:.1f}, fy = {fy:.1f} px for {size[0]} x {size[1]} px images "
                      "(expected 0.1-50 image widths and fx close to fy): check the board size and the views",
                      CalibrationWarning, stacklevel=3)
