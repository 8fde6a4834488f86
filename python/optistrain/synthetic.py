"""Synthetic speckle images with exactly known displacement fields.

This module renders random speckle patterns, optionally deformed by a
prescribed displacement field, so that image-correlation code can be tested
against ground truth.

Conventions
-----------
* Image coordinates ``(x, y) = (column, row)`` in pixels (px), origin at the
  centre of the top-left pixel: pixel ``image[r, c]`` sits at ``x = c, y = r``.
  The y axis points *down* the screen.
* A displacement ``u = (ux, uy)`` (px) is the current position minus the
  reference position of a material point.  Fields are Lagrangian: they are
  functions of the reference position ``X`` (px).
* Displacement gradients are ``du_i/dX_j`` (dimensionless), laid out as
  ``[[dux/dx, dux/dy], [duy/dx, duy/dy]]``.

Image model
-----------
The pattern is a set of Gaussian blobs with reference centres ``c_k`` (px),
size parameters ``r_k`` (px, the Gaussian standard deviation) and peak
amplitudes ``a_k``.  In a deformed image blob ``k`` is moved to
``c_k + u(c_k)`` and sheared by ``F_k = I + grad u(c_k)``; its profile is
``a_k * exp(-0.5 d^T S_k^{-1} d)`` with ``S_k = r_k^2 F_k F_k^T + I/12``
(truncated at Mahalanobis radius 4, see :func:`render`).  Blobs are summed and
soft-saturated: ``I = background + contrast * (1 - exp(-sum_k blob_k))``.

Because the profile of a blob depends on the pixel position only through
``x - (c_k + u(c_k))``, a pure :class:`Translation` produces an image that is
exactly the reference model shifted by the translation, at any sub-pixel
amount: the ground truth is exact, not interpolated.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Affine",
    "DisplacementField",
    "FunctionField",
    "Sinusoid",
    "SpecklePattern",
    "Translation",
    "default_margin",
    "model_intensity",
    "pair",
    "pure_shear",
    "render",
    "rotation",
    "sequence",
    "speckle_pattern",
    "truth",
    "uniaxial",
]

SeedLike = int | np.random.SeedSequence | np.random.Generator | None

# Blob profiles are cut off at this Mahalanobis radius.  exp(-0.5 * 4**2) is
# 3.4e-4 of the peak, i.e. < 0.07 grey levels at the default contrast.
_CUTOFF = 4.0
_CUTOFF_LEVEL = math.exp(-0.5 * _CUTOFF**2)

# A unit box (the pixel footprint) convolved with a Gaussian adds variance
# 1/12 px^2 per axis; adding it to every blob covariance approximates
# integrating the blob over the pixel area while still point-sampling.
_PIXEL_VARIANCE = 1.0 / 12.0

# Number of (blob, pixel) samples handled at once by the renderer.  Keeps the
# temporary arrays around 2 MiB each, which is both cache friendly and bounded
# in memory for any image size.  Chosen by measurement (see tests).
_CHUNK_SAMPLES = 1 << 18


# --------------------------------------------------------------------------
# Speckle pattern
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SpecklePattern:
    """A random set of Gaussian speckle blobs in reference coordinates.

    Attributes
    ----------
    centres : ndarray, shape (n, 2), float64
        Blob centres ``(x, y)`` in reference image coordinates (px).
    radii : ndarray, shape (n,), float64
        Gaussian standard deviation of each blob (px).
    amplitudes : ndarray, shape (n,), float64
        Peak value of each blob before saturation (dimensionless, >= 0; the
        rendered grey level is scaled by ``contrast``, which may be negative
        for dark speckles on a bright background).
    shape : tuple of int or None
        ``(rows, cols)`` of the image the pattern was made for (px), used as
        the default image shape by :func:`render`.

    Notes
    -----
    The arrays are made read-only so that the frozen dataclass really is
    immutable.
    """

    centres: np.ndarray
    radii: np.ndarray
    amplitudes: np.ndarray
    shape: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        centres = np.array(self.centres, dtype=np.float64).reshape(-1, 2)
        radii = np.array(self.radii, dtype=np.float64).reshape(-1)
        amplitudes = np.array(self.amplitudes, dtype=np.float64).reshape(-1)
        if not len(centres) == len(radii) == len(amplitudes):
            raise ValueError("centres, radii and amplitudes must have the same length")
        if np.any(radii <= 0):
            raise ValueError("radii must be positive")
        if np.any(amplitudes < 0):
            # Dark speckles are made with a negative ``contrast`` instead.
            raise ValueError("amplitudes must be non-negative")
        for name, value in (("centres", centres), ("radii", radii), ("amplitudes", amplitudes)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.shape is not None:
            object.__setattr__(self, "shape", _check_shape(self.shape))

    def __len__(self) -> int:
        return len(self.radii)


def default_margin(shape: Sequence[int], radius: float) -> float:
    """Default margin (px) added around the image when placing blobs.

    It covers the visible extent of a blob lying outside the image
    (4 standard deviations of the largest radius, ``4 * 1.2 * radius``) plus
    10 % of the larger image side, so that displacements up to about
    ``0.1 * max(shape)`` px (e.g. a rotation of ~8 degrees about the image
    centre) still leave the image fully covered by speckles.

    Parameters
    ----------
    shape : (int, int)
        Image ``(rows, cols)`` (px).
    radius : float
        Nominal blob radius (px).

    Returns
    -------
    float
        Margin (px).
    """
    rows, cols = _check_shape(shape)
    return _CUTOFF * 1.2 * radius + 0.1 * max(rows, cols)


def speckle_pattern(
    shape: Sequence[int],
    *,
    radius: float = 2.5,
    density: float = 0.6,
    seed: SeedLike = 0,
    margin: float | None = None,
) -> SpecklePattern:
    """Draw a random speckle pattern.

    Blob centres are a Poisson point process over the image extended by
    ``margin`` on every side, so that the image edges stay covered after the
    pattern is displaced.

    Parameters
    ----------
    shape : (int, int)
        Image ``(rows, cols)`` (px).
    radius : float, default 2.5
        Nominal blob radius, i.e. Gaussian standard deviation (px).  Each
        blob's radius is drawn uniformly in ``[0.8, 1.2] * radius``.
    density : float, default 0.6
        Expected covered area fraction (dimensionless): the expected number
        of blobs is ``density * area / (pi * radius**2)``.
    seed : int, SeedSequence, Generator or None, default 0
        Seed for :func:`numpy.random.default_rng`; the same seed gives the
        same pattern.
    margin : float, optional
        Width (px) of the band around the image that is also seeded with
        blobs.  Defaults to :func:`default_margin`.

    Returns
    -------
    SpecklePattern
        Amplitudes are drawn uniformly in ``[0.6, 1.0]``.
    """
    rows, cols = _check_shape(shape)
    if not radius > 0:
        raise ValueError("radius must be positive")
    if not density > 0:
        raise ValueError("density must be positive")
    if margin is None:
        margin = default_margin((rows, cols), radius)
    if margin < 0:
        raise ValueError("margin must be non-negative")
    rng = np.random.default_rng(seed)
    # The image covers [-0.5, cols - 0.5] x [-0.5, rows - 0.5] (pixel edges).
    x0, x1 = -0.5 - margin, cols - 0.5 + margin
    y0, y1 = -0.5 - margin, rows - 0.5 + margin
    area = (x1 - x0) * (y1 - y0)
    count = rng.poisson(density * area / (math.pi * radius**2))
    centres = np.column_stack([rng.uniform(x0, x1, count), rng.uniform(y0, y1, count)])
    radii = radius * rng.uniform(0.8, 1.2, count)
    amplitudes = rng.uniform(0.6, 1.0, count)
    return SpecklePattern(centres, radii, amplitudes, shape=(rows, cols))


# --------------------------------------------------------------------------
# Displacement fields
# --------------------------------------------------------------------------


class DisplacementField:
    """Base class of displacement fields ``u(X)``.

    Subclasses implement ``_displacement(X)`` and ``_gradient(X)`` for
    ``X`` of shape (n, 2).  The public methods accept any array of shape
    ``(..., 2)`` and return matching shapes.
    """

    def __call__(self, X) -> np.ndarray:
        """Displacement at reference positions.

        Parameters
        ----------
        X : array_like, shape (..., 2)
            Reference positions ``(x, y)`` (px).

        Returns
        -------
        ndarray, shape (..., 2), float64
            Displacement ``(ux, uy)`` (px).
        """
        points = _as_points(X)
        u = np.asarray(self._displacement(points.reshape(-1, 2)), dtype=np.float64)
        return u.reshape(points.shape)

    def gradient(self, X) -> np.ndarray:
        """Displacement gradient at reference positions.

        Parameters
        ----------
        X : array_like, shape (..., 2)
            Reference positions ``(x, y)`` (px).

        Returns
        -------
        ndarray, shape (..., 2, 2), float64
            ``du_i/dX_j`` (dimensionless):
            ``[[dux/dx, dux/dy], [duy/dx, duy/dy]]``.
        """
        points = _as_points(X)
        g = np.asarray(self._gradient(points.reshape(-1, 2)), dtype=np.float64)
        return g.reshape(points.shape[:-1] + (2, 2))

    def _displacement(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _gradient(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class Affine(DisplacementField):
    """Homogeneous (affine) displacement ``u(X) = t + G (X - center)``.

    Parameters
    ----------
    gradient : array_like, shape (2, 2)
        Constant displacement gradient ``G = du_i/dX_j`` (dimensionless).
    translation : (float, float), default (0, 0)
        Displacement ``t`` (px) of the point ``center``.
    center : (float, float), default (0, 0)
        Reference point (px) about which ``G`` acts.

    Attributes
    ----------
    matrix : ndarray, shape (2, 2)
        ``G``.
    translation, center : ndarray, shape (2,)
        ``t`` and ``center`` (px).
    """

    def __init__(self, gradient, translation=(0.0, 0.0), center=(0.0, 0.0)):
        self.matrix = _readonly(np.array(gradient, dtype=np.float64).reshape(2, 2))
        self.translation = _readonly(np.array(translation, dtype=np.float64).reshape(2))
        self.center = _readonly(np.array(center, dtype=np.float64).reshape(2))

    def _displacement(self, X):
        return self.translation + (X - self.center) @ self.matrix.T

    def _gradient(self, X):
        return np.repeat(self.matrix[None], len(X), axis=0)

    def __repr__(self) -> str:
        return (
            f"Affine(gradient={self.matrix.tolist()}, "
            f"translation={tuple(self.translation.tolist())}, "
            f"center={tuple(self.center.tolist())})"
        )


class Translation(Affine):
    """Rigid translation ``u(X) = (ux, uy)``.

    Parameters
    ----------
    ux, uy : float
        Displacement along x (columns) and y (rows, downwards) (px).
    """

    def __init__(self, ux: float, uy: float):
        super().__init__(np.zeros((2, 2)), translation=(ux, uy))

    def _displacement(self, X):
        # Exact copy of t, so that shifted renderings are bit-for-bit shifts.
        return np.broadcast_to(self.translation, X.shape).copy()

    def __repr__(self) -> str:
        ux, uy = self.translation.tolist()
        return f"Translation({ux!r}, {uy!r})"


def _rotation_matrix(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def uniaxial(
    strain: float,
    poisson: float = 0.3,
    center=(0.0, 0.0),
    angle: float = 0.0,
    translation=(0.0, 0.0),
) -> Affine:
    """Homogeneous uniaxial strain (small-strain, linear displacement).

    Parameters
    ----------
    strain : float
        Normal strain along the loading direction (dimensionless).
    poisson : float, default 0.3
        Poisson's ratio; the transverse strain is ``-poisson * strain``.
    center : (float, float), default (0, 0)
        Reference point (px) that moves by ``translation`` only.
    angle : float, default 0
        Loading direction (degrees), measured from +x towards +y.  Since y
        points down, positive angles look clockwise on screen.
    translation : (float, float), default (0, 0)
        Displacement of ``center`` (px).

    Returns
    -------
    Affine
        With ``G = Q diag(strain, -poisson*strain) Q^T``, ``Q`` the rotation
        by ``angle``; for ``angle=0``, ``G = [[e, 0], [0, -nu e]]``.
    """
    q = _rotation_matrix(angle)
    g = q @ np.diag([strain, -poisson * strain]) @ q.T
    return Affine(g, translation=translation, center=center)


def rotation(angle_deg: float, center=(0.0, 0.0), translation=(0.0, 0.0)) -> Affine:
    """Finite rigid rotation ``u = t + (R - I)(X - center)``.

    Parameters
    ----------
    angle_deg : float
        Rotation angle (degrees).  ``R = [[cos, -sin], [sin, cos]]`` turns
        +x towards +y; because image y points down, a positive angle is a
        **clockwise** rotation as seen on screen.
    center : (float, float), default (0, 0)
        Fixed point of the rotation (px).
    translation : (float, float), default (0, 0)
        Extra rigid translation (px).

    Returns
    -------
    Affine
        With gradient ``R - I``.
    """
    g = _rotation_matrix(angle_deg) - np.eye(2)
    return Affine(g, translation=translation, center=center)


def pure_shear(gamma: float, center=(0.0, 0.0), translation=(0.0, 0.0)) -> Affine:
    """Pure (symmetric) shear with engineering shear strain ``gamma``.

    Parameters
    ----------
    gamma : float
        Engineering shear strain (dimensionless); the tensor shear strain is
        ``exy = gamma / 2``, i.e. ``G = [[0, gamma/2], [gamma/2, 0]]``.
    center : (float, float), default (0, 0)
        Fixed point (px).
    translation : (float, float), default (0, 0)
        Displacement of ``center`` (px).

    Returns
    -------
    Affine
    """
    half = 0.5 * gamma
    return Affine([[0.0, half], [half, 0.0]], translation=translation, center=center)


class FunctionField(DisplacementField):
    """Arbitrary displacement field given as a function.

    Parameters
    ----------
    func : callable
        ``func(X) -> u`` with ``X`` of shape (n, 2) (px) returning (n, 2) (px).
    gradient : callable, optional
        ``gradient(X) -> du/dX`` of shape (n, 2, 2) (dimensionless).  If not
        given, central differences with step ``step`` are used.
    step : float, default 1e-3
        Finite-difference step (px).
    """

    def __init__(
        self,
        func: Callable[[np.ndarray], np.ndarray],
        gradient: Callable[[np.ndarray], np.ndarray] | None = None,
        step: float = 1e-3,
    ):
        self.func = func
        self.gradient_func = gradient
        self.step = float(step)

    def _displacement(self, X):
        return np.asarray(self.func(X), dtype=np.float64).reshape(X.shape)

    def _gradient(self, X):
        if self.gradient_func is not None:
            return self.gradient_func(X)
        grad = np.empty((len(X), 2, 2))
        for j in range(2):
            offset = np.zeros(2)
            offset[j] = self.step
            grad[:, :, j] = (self._displacement(X + offset) - self._displacement(X - offset)) / (
                2.0 * self.step
            )
        return grad

    def __repr__(self) -> str:
        return f"FunctionField({self.func!r})"


_AXES = {"x": 0, "y": 1}


class Sinusoid(DisplacementField):
    """Sinusoidal field ``u_component = A sin(2 pi X_axis / period)``.

    Parameters
    ----------
    amplitude : float
        ``A`` (px).
    period : float
        Spatial period (px) along ``axis``.
    axis : {"x", "y"}, default "x"
        Reference coordinate the displacement varies with.
    component : {"x", "y"}, default "x"
        Displacement component that is non-zero (the other one is 0).
    """

    def __init__(self, amplitude: float, period: float, axis: str = "x", component: str = "x"):
        if axis not in _AXES or component not in _AXES:
            raise ValueError("axis and component must be 'x' or 'y'")
        if not period > 0:
            raise ValueError("period must be positive")
        self.amplitude = float(amplitude)
        self.period = float(period)
        self.axis = axis
        self.component = component

    def _displacement(self, X):
        u = np.zeros_like(X)
        phase = 2.0 * math.pi * X[:, _AXES[self.axis]] / self.period
        u[:, _AXES[self.component]] = self.amplitude * np.sin(phase)
        return u

    def _gradient(self, X):
        grad = np.zeros((len(X), 2, 2))
        k = 2.0 * math.pi / self.period
        phase = k * X[:, _AXES[self.axis]]
        grad[:, _AXES[self.component], _AXES[self.axis]] = self.amplitude * k * np.cos(phase)
        return grad

    def __repr__(self) -> str:
        return (
            f"Sinusoid({self.amplitude!r}, {self.period!r}, "
            f"axis={self.axis!r}, component={self.component!r})"
        )


def truth(field: DisplacementField | None, points) -> np.ndarray:
    """Ground-truth displacement at reference points.

    Parameters
    ----------
    field : DisplacementField or None
        The field used to render the current image; ``None`` means no motion.
    points : array_like, shape (n, 2)
        Reference positions ``(x, y)`` (px).

    Returns
    -------
    ndarray, shape (n, 2)
        Displacement ``(ux, uy)`` (px).
    """
    points = _as_points(points)
    if field is None:
        return np.zeros_like(points)
    return field(points)


# --------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Blobs:
    """Deformed blobs: centres (px), covariance entries (px^2), amplitudes."""

    x: np.ndarray
    y: np.ndarray
    sxx: np.ndarray
    sxy: np.ndarray
    syy: np.ndarray
    amplitude: np.ndarray

    def subset(self, index) -> _Blobs:
        return _Blobs(*(getattr(self, f)[index] for f in self.__dataclass_fields__))

    def precision(self):
        """Entries (pxx, pxy, pyy) of the inverse covariance (1/px^2)."""
        det = self.sxx * self.syy - self.sxy**2
        return self.syy / det, -self.sxy / det, self.sxx / det

    def scaled_amplitude(self):
        """Amplitude of the truncated profile ``(exp(-q/2) - level) / (1 - level)``."""
        return self.amplitude / (1.0 - _CUTOFF_LEVEL)


def _deform(pattern: SpecklePattern, field: DisplacementField | None) -> _Blobs:
    """Move and shear the blobs of ``pattern`` by ``field``."""
    centres = pattern.centres
    r2 = pattern.radii**2
    if field is None:
        moved = centres
        f = np.broadcast_to(np.eye(2), (len(centres), 2, 2))
    else:
        moved = centres + field(centres)
        f = np.eye(2) + field.gradient(centres)
    # S = r^2 F F^T + I/12 (the 1/12 approximates pixel-area integration).
    sxx = r2 * (f[:, 0, 0] ** 2 + f[:, 0, 1] ** 2) + _PIXEL_VARIANCE
    sxy = r2 * (f[:, 0, 0] * f[:, 1, 0] + f[:, 0, 1] * f[:, 1, 1])
    syy = r2 * (f[:, 1, 0] ** 2 + f[:, 1, 1] ** 2) + _PIXEL_VARIANCE
    return _Blobs(
        np.ascontiguousarray(moved[:, 0]),
        np.ascontiguousarray(moved[:, 1]),
        sxx,
        sxy,
        syy,
        pattern.amplitudes,
    )


def _half_widths(blobs: _Blobs) -> np.ndarray:
    """Patch half-width (px) so the square patch holds the whole support.

    The truncated profile is non-zero only where ``q < CUTOFF**2``, whose
    x-extent is ``CUTOFF * sqrt(Sxx)`` (same for y).  The patch is centred on
    the nearest pixel, at most 0.5 px from the blob centre, hence the +0.5.
    Because the support is defined in continuous coordinates, the rendered
    values do not depend on where the patch happens to start: this is what
    makes sub-pixel translations exact.
    """
    extent = _CUTOFF * np.sqrt(np.maximum(blobs.sxx, blobs.syy))
    return np.ceil(extent + 0.5).astype(np.int64)


def _blob_load(pattern: SpecklePattern, shape: tuple[int, int], field) -> np.ndarray:
    """Sum of all blob profiles sampled at the pixel centres, shape ``shape``."""
    rows, cols = shape
    blobs = _deform(pattern, field)
    half = _half_widths(blobs)
    ix = np.floor(blobs.x + 0.5).astype(np.int64)
    iy = np.floor(blobs.y + 0.5).astype(np.int64)
    # Drop blobs whose patch cannot touch the image.
    visible = (ix >= -half) & (ix <= cols - 1 + half) & (iy >= -half) & (iy <= rows - 1 + half)
    index = np.flatnonzero(visible)
    load = np.zeros((rows, cols))
    if len(index) == 0:
        return load
    # Group equal patch sizes (one array shape per chunk) and sort by row so
    # that each chunk covers a narrow band of image rows.
    index = index[np.lexsort((iy[index], half[index]))]
    sizes = half[index]
    starts = np.flatnonzero(np.r_[True, sizes[1:] != sizes[:-1]])
    stops = np.r_[starts[1:], len(index)]
    for start, stop in zip(starts, stops):
        h = int(sizes[start])
        chunk = max(1, _CHUNK_SAMPLES // (2 * h + 1) ** 2)
        for lo in range(start, stop, chunk):
            sel = index[lo : min(lo + chunk, stop)]
            _splat(load, blobs.subset(sel), ix[sel], iy[sel], h)
    return load


def _splat(load: np.ndarray, blobs: _Blobs, ix, iy, h: int) -> None:
    """Add the truncated profiles of ``blobs`` to ``load`` (in place).

    Each blob is evaluated on the (2h+1)^2 pixels around its nearest pixel
    ``(ix, iy)``.  Contributions are accumulated with ``np.bincount`` into a
    padded band of rows that just contains the chunk, then the in-image part
    is added to ``load``; the padding avoids any index clipping.
    """
    rows, cols = load.shape
    offsets = np.arange(-h, h + 1)
    dx = (ix[:, None] + offsets) - blobs.x[:, None]  # (n, w): column offsets
    dy = (iy[:, None] + offsets) - blobs.y[:, None]  # (n, w): row offsets
    pxx, pxy, pyy = blobs.precision()
    amp = blobs.scaled_amplitude()
    with np.errstate(divide="ignore"):  # amplitude 0 -> log -inf -> weight 0
        log_amp = np.log(amp)
    # log of a * exp(-q/2), q = pxx dx^2 + 2 pxy dx dy + pyy dy^2, split into
    # 1-D parts so that only three full (n, w, w) operations are needed.
    arg_x = log_amp[:, None] - 0.5 * pxx[:, None] * dx**2
    arg_y = -0.5 * pyy[:, None] * dy**2
    cross = -pxy[:, None] * dx
    arg = cross[:, None, :] * dy[:, :, None]  # [blob, row, col]
    arg += arg_x[:, None, :]
    arg += arg_y[:, :, None]
    weights = np.exp(arg, out=arg)
    # Truncate at q = CUTOFF^2 by subtracting the profile value there, which
    # keeps the profile continuous (it reaches zero instead of jumping).
    weights -= (amp * _CUTOFF_LEVEL)[:, None, None]
    np.maximum(weights, 0.0, out=weights)

    # Band canvas: rows r0 .. r0 + band_rows - 1, columns -2h .. cols-1+2h.
    width = cols + 4 * h
    r0 = int(iy.min()) - h
    band_rows = int(iy.max()) + h - r0 + 1
    base = (iy - h - r0) * width + (ix + h)  # top-left corner of each patch
    local = (offsets + h)[:, None] * width + (offsets + h)[None, :]
    flat = base[:, None, None] + local
    band = np.bincount(flat.ravel(), weights=weights.ravel(), minlength=band_rows * width)
    band = band.reshape(band_rows, width)
    top, bottom = max(r0, 0), min(r0 + band_rows, rows)
    if top < bottom:
        load[top:bottom] += band[top - r0 : bottom - r0, 2 * h : 2 * h + cols]


def model_intensity(
    pattern: SpecklePattern,
    points,
    field: DisplacementField | None = None,
    *,
    background: float = 40.0,
    contrast: float = 180.0,
) -> np.ndarray:
    """Noise-free model intensity at arbitrary points, by brute force.

    Evaluates exactly the continuous model that :func:`render` samples
    (before gain, offset, noise and quantisation), summing every blob for
    every point.  Cost is O(points x blobs): meant for validation on small
    inputs, not for making images.

    Parameters
    ----------
    pattern : SpecklePattern
    points : array_like, shape (m, 2)
        Positions ``(x, y)`` in the *current* image (px).
    field : DisplacementField, optional
        Deformation; ``None`` gives the reference image.
    background, contrast : float
        As in :func:`render` (grey levels).

    Returns
    -------
    ndarray, shape (m,)
        Intensity (grey levels, float64).
    """
    points = _as_points(points).reshape(-1, 2)
    blobs = _deform(pattern, field)
    pxx, pxy, pyy = blobs.precision()
    amp = blobs.scaled_amplitude()
    load = np.empty(len(points))
    block = max(1, 2**20 // max(1, len(amp)))
    for lo in range(0, len(points), block):
        p = points[lo : lo + block]
        dx = p[:, 0:1] - blobs.x
        dy = p[:, 1:2] - blobs.y
        q = pxx * dx**2 + 2.0 * pxy * dx * dy + pyy * dy**2
        profile = np.where(q < _CUTOFF**2, amp * (np.exp(-0.5 * q) - _CUTOFF_LEVEL), 0.0)
        load[lo : lo + block] = profile.sum(axis=1)
    return background + contrast * -np.expm1(-load)


def render(
    pattern: SpecklePattern,
    shape: Sequence[int] | None = None,
    field: DisplacementField | None = None,
    *,
    background: float = 40.0,
    contrast: float = 180.0,
    gain: float = 1.0,
    offset: float = 0.0,
    noise: float = 0.0,
    bits: int | None = 8,
    seed: SeedLike = None,
    dtype=None,
) -> np.ndarray:
    """Render a (possibly deformed) speckle image.

    Model, per pixel centre ``x`` (px):

    1. Blob ``k`` is moved to ``c_k + u(c_k)`` and has covariance
       ``S_k = r_k^2 F_k F_k^T + I/12`` (px^2), ``F_k = I + grad u(c_k)``;
       the ``I/12`` approximates integration over the pixel area.  Its
       profile ``a_k exp(-q/2)``, ``q = d^T S_k^{-1} d``, is truncated at
       ``q = 16`` (4 sigma): ``a_k (exp(-q/2) - e^-8) / (1 - e^-8)`` inside,
       0 outside, which deviates from the plain Gaussian by < 3.4e-4 a_k.
    2. ``I = background + contrast * (1 - exp(-sum_k blob_k))``: a soft
       saturation, so overlapping blobs always stay between ``background``
       and ``background + contrast`` (negative ``contrast`` gives dark
       speckles).
    3. ``I = I * gain + offset``, then Gaussian noise of standard deviation
       ``noise`` is added.
    4. Quantisation: rounded to integers and clipped to ``[0, 2**bits - 1]``.

    A pure :class:`Translation` ``t`` gives exactly the reference model
    evaluated at ``x - t`` (any sub-pixel ``t``).

    Parameters
    ----------
    pattern : SpecklePattern
        Blobs in reference coordinates.
    shape : (int, int), optional
        Image ``(rows, cols)`` (px); defaults to ``pattern.shape``.
    field : DisplacementField, optional
        Displacement field; ``None`` renders the reference image.
    background : float, default 40
        Grey level (GL) with no speckle.
    contrast : float, default 180
        Grey-level range (GL) of the soft-saturated speckles; negative for
        dark speckles on a bright background.
    gain : float, default 1
        Multiplicative gain (dimensionless), e.g. to model lighting changes.
    offset : float, default 0
        Additive offset (GL) applied after the gain.
    noise : float, default 0
        Standard deviation (GL) of additive Gaussian noise.
    bits : int or None, default 8
        Bit depth (1..16).  The result is ``uint8`` for ``bits <= 8`` and
        ``uint16`` otherwise.  ``None`` returns float64 without rounding or
        clipping.
    seed : int, SeedSequence, Generator or None
        Seed of the noise generator (``None``: fresh entropy, not
        reproducible).  Unused when ``noise == 0``.
    dtype : numpy dtype, optional
        Override the output dtype (e.g. ``float32`` with ``bits=None``, or
        ``float64`` to get quantised values as floats).

    Returns
    -------
    ndarray, shape (rows, cols)
        The image (GL).

    Notes
    -----
    Blobs are processed in chunks of ~2.6e5 (blob, pixel) samples, each blob
    touching only a +-4 sigma patch, so memory stays bounded for any image
    size (about three float64 images for the output, plus small buffers).
    """
    shape = _check_shape(pattern.shape if shape is None else shape)
    if bits is not None and not (isinstance(bits, (int, np.integer)) and 1 <= bits <= 16):
        raise ValueError("bits must be None or an integer in 1..16")
    if noise < 0:
        raise ValueError("noise must be non-negative")

    image = _blob_load(pattern, shape, field)
    # 1 - exp(-s) via expm1, in place: accurate for faint blobs, no temporaries.
    np.negative(image, out=image)
    np.expm1(image, out=image)
    image *= -contrast * gain
    image += background * gain + offset
    if noise > 0:
        _add_noise(image, noise, seed)
    return _quantise(image, bits, dtype)


def _add_noise(image: np.ndarray, sigma: float, seed: SeedLike) -> None:
    """Add N(0, sigma^2) noise in place, in row blocks to bound memory."""
    rng = np.random.default_rng(seed)
    rows, cols = image.shape
    block = max(1, (1 << 20) // cols)
    for top in range(0, rows, block):
        part = image[top : top + block]
        part += sigma * rng.standard_normal(part.shape)


def _quantise(image: np.ndarray, bits: int | None, dtype) -> np.ndarray:
    if bits is not None:
        np.rint(image, out=image)
        np.clip(image, 0, 2**bits - 1, out=image)
        image = image.astype(np.uint8 if bits <= 8 else np.uint16)
    if dtype is not None:
        image = image.astype(dtype, copy=False)
    return image


# --------------------------------------------------------------------------
# Convenience
# --------------------------------------------------------------------------


def _seed_tree(seed) -> Callable[..., np.random.SeedSequence]:
    """Return ``child(*key)``: independent, stateless sub-seeds of ``seed``."""
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)

    def child(*key: int) -> np.random.SeedSequence:
        return np.random.SeedSequence(root.entropy, spawn_key=tuple(root.spawn_key) + key)

    return child


# Seed keys: (0,) for the pattern, (1, k) for the noise of frame k.
_PATTERN_KEY = (0,)
_NOISE_KEY = 1


def sequence(
    shape: Sequence[int],
    fields: Iterable[DisplacementField | None],
    *,
    pattern: SpecklePattern | None = None,
    radius: float = 2.5,
    density: float = 0.6,
    margin: float | None = None,
    noise: float = 1.0,
    gain: float = 1.0,
    offset: float = 0.0,
    background: float = 40.0,
    contrast: float = 180.0,
    bits: int | None = 8,
    seed: int | np.random.SeedSequence | None = 0,
) -> Iterator[np.ndarray]:
    """Lazily render one frame per field, all from the same speckle pattern.

    Parameters
    ----------
    shape : (int, int)
        Image ``(rows, cols)`` (px).
    fields : iterable of DisplacementField or None
        Frame ``k`` is rendered with ``fields[k]``; ``None`` is the
        undeformed reference.  May be an endless generator.
    pattern : SpecklePattern, optional
        Pattern to use; by default one is drawn with ``radius`` (px),
        ``density``, ``margin`` (px) and a seed derived from ``seed``.
    noise, gain, offset, background, contrast, bits
        As in :func:`render` (GL, dimensionless, GL, GL, GL, bits), applied
        to every frame.
    seed : int, SeedSequence or None, default 0
        Root seed.  The pattern and the noise of every frame use independent
        streams derived from it, so frame ``k`` is reproducible on its own.

    Yields
    ------
    ndarray, shape (rows, cols)
        The frames, as returned by :func:`render`.
    """
    shape = _check_shape(shape)
    child = _seed_tree(seed)
    if pattern is None:
        pattern = speckle_pattern(
            shape, radius=radius, density=density, seed=child(*_PATTERN_KEY), margin=margin
        )
    for k, field in enumerate(fields):
        yield render(
            pattern,
            shape,
            field,
            background=background,
            contrast=contrast,
            gain=gain,
            offset=offset,
            noise=noise,
            bits=bits,
            seed=child(_NOISE_KEY, k),
        )


def pair(
    shape: Sequence[int] = (512, 512),
    field: DisplacementField | None = None,
    *,
    radius: float = 2.5,
    density: float = 0.6,
    noise: float = 1.0,
    gain: float = 1.0,
    offset: float = 0.0,
    bits: int | None = 8,
    seed: int | np.random.SeedSequence | None = 0,
    pattern: SpecklePattern | None = None,
    margin: float | None = None,
    background: float = 40.0,
    contrast: float = 180.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Reference and deformed image rendered from the same pattern.

    The two images get independent noise realisations derived from
    ``seed``; with ``gain=1, offset=0`` they equal the two frames of
    ``sequence(shape, [None, field], ...)`` with the same arguments.
    ``gain`` and ``offset`` apply to the current image only (the reference
    uses gain 1, offset 0), to model a lighting change between the two.

    Parameters
    ----------
    shape : (int, int), default (512, 512)
        Image ``(rows, cols)`` (px).
    field : DisplacementField, optional
        Displacement of the current image; ``None`` means no motion.
    radius : float, default 2.5
        Nominal blob radius (px).
    density : float, default 0.6
        Expected covered area fraction.
    noise : float, default 1.0
        Noise standard deviation (GL) in both images.
    gain, offset : float
        Gain (dimensionless) and offset (GL) of the current image.
    bits : int or None, default 8
        Bit depth, see :func:`render`.
    seed : int, SeedSequence or None, default 0
        Root seed.
    pattern, margin, background, contrast
        As in :func:`sequence`.

    Returns
    -------
    ref, cur : ndarray, shape (rows, cols)
        Reference and current image (GL).
    """
    shape = _check_shape(shape)
    child = _seed_tree(seed)
    if pattern is None:
        pattern = speckle_pattern(
            shape, radius=radius, density=density, seed=child(*_PATTERN_KEY), margin=margin
        )
    common = {"background": background, "contrast": contrast, "noise": noise, "bits": bits}
    ref = render(pattern, shape, None, seed=child(_NOISE_KEY, 0), **common)
    cur = render(
        pattern, shape, field, gain=gain, offset=offset, seed=child(_NOISE_KEY, 1), **common
    )
    return ref, cur


# --------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------


def _check_shape(shape) -> tuple[int, int]:
    """Validate an image shape ``(rows, cols)`` and return it as ints."""
    if len(shape) != 2:
        raise ValueError(f"shape must be (rows, cols), got {shape!r}")
    rows, cols = (int(n) for n in shape)
    if rows != shape[0] or cols != shape[1] or rows <= 0 or cols <= 0:
        raise ValueError(f"shape must hold two positive integers, got {shape!r}")
    return rows, cols


def _as_points(X) -> np.ndarray:
    """Positions as a float64 array of shape (..., 2)."""
    points = np.asarray(X, dtype=np.float64)
    if points.ndim == 0 or points.shape[-1] != 2:
        raise ValueError(f"points must have shape (..., 2), got {points.shape}")
    return points


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


# --------------------------------------------------------------------------- calibration targets


def chessboard_view(camera_matrix, dist_coeffs, rvec, tvec, shape, board=(9, 6), square: float = 5.0, *,
                    dark: float = 30.0, bright: float = 220.0, background: float = 128.0,
                    border: float | None = None) -> np.ndarray:
    """A chessboard seen through a camera with lens distortion, with exact geometry.

    Every pixel centre is undistorted exactly (``cv2.undistortPoints``, iterated to 1e-12) and
    cast onto the board plane; each square edge is a linear ramp over the pixel's footprint on
    the board (anti-aliasing), so corner positions carry no rendering bias.

    Parameters
    ----------
    camera_matrix : (3, 3) array_like
        Intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
    dist_coeffs : array_like
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3]).
    rvec, tvec : (3,) array_like
        Board pose (Rodrigues rotation, translation in mm): board point (X, Y, 0) mm -> camera.
    shape : (rows, cols)
        Image shape, pixels.
    board : (columns, rows)
        Inner corners; inner corner (i, j) is at (i * square, j * square) mm on the board.
    square : float
        Square side, mm.
    border : float, optional
        Grey level of a white frame one square wide around the board (as printed targets have);
        None for no frame.

    Returns
    -------
    (rows, cols) uint8
    """
    import cv2

    h, w = (int(v) for v in shape)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.column_stack([xs.ravel(), ys.ravel()]).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    normalised = cv2.undistortPoints(pix, np.asarray(camera_matrix, np.float64), np.asarray(dist_coeffs, np.float64),
                                     None, None, criteria=crit).reshape(-1, 2)
    rotation, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    to_ray = np.column_stack([rotation[:, 0], rotation[:, 1], np.ravel(np.asarray(tvec, np.float64))])
    b = np.column_stack([normalised, np.ones(len(normalised))]) @ np.linalg.inv(to_ray).T
    # Board coordinates in squares, with the first inner corner at (1, 1): edges at integers.
    X = (b[:, 0] / b[:, 2]).reshape(h, w) / square + 1.0
    Y = (b[:, 1] / b[:, 2]).reshape(h, w) / square + 1.0

    def square_wave(t):
        """+-1 with period 2 squares, edges at integer t, linear over one pixel's footprint."""
        gy, gx = np.gradient(t)
        footprint = np.hypot(gx, gy) + 1e-12  # squares per pixel
        d = np.mod(t + 0.5, 2.0) - 1.0  # edges at |d| = 0.5
        return np.sign(0.5 - np.abs(d)) * np.clip(np.abs(np.abs(d) - 0.5) / footprint, 0.0, 1.0)

    inside = (X > 0) & (X < board[0] + 1) & (Y > 0) & (Y < board[1] + 1)
    value = 0.5 + 0.5 * square_wave(X) * square_wave(Y)
    outside = np.full((h, w), float(background))
    if border is not None:
        frame = (X > -1) & (X < board[0] + 2) & (Y > -1) & (Y < board[1] + 2)
        outside = np.where(frame, float(border), outside)
    img = np.where(inside, dark + (bright - dark) * value, outside)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
