"""Strain fields from a measured displacement field (method.md §8, the paper's §3.5, eq. 12-17).

The displacement gradient ``G = du/dX`` is computed per point in the C++ core, by a local
least-squares plane fit over a strain window (default) or by the paper's differences between
neighbouring blocks; ``F = I + G``. Strain is dimensionless here (multiply by 1e6 for µε in
reports). Coordinates follow the project's conventions: (x, y) = (column, row), y downwards,
Lagrangian (functions of the reference position), angles in radians from +x towards +y (clockwise
on screen) unless a name says degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..native import core
from .strain_support import supported

METHODS = ("fit", "differences", "shape")
MEASURES = {"small": core.StrainMeasure.small, "green": core.StrainMeasure.green, "log": core.StrainMeasure.log}

__all__ = ["StrainField", "StrainTensor", "strain", "as_frames"]


@dataclass(frozen=True)
class Frames:
    """A result object reduced to plain arrays: ``u`` (T, n, 2), ``valid`` (T, n) uint8."""

    points: np.ndarray
    u: np.ndarray
    valid: np.ndarray
    grid_shape: tuple[int, int]
    units: str
    sequence: bool  # False: the input had a single frame (fields (n,))


def as_frames(result) -> Frames:
    """Check and normalise a result of :func:`optistrain.match` or ``track`` (or any object with
    ``points`` (n, 2), ``u`` (n, 2) or (T, n, 2), ``valid`` (n,) or (T, n), ``grid_shape`` and
    optionally ``units``)."""
    for name in ("points", "u", "valid", "grid_shape"):
        if not hasattr(result, name):
            raise TypeError(f"result must have a {name!r} attribute (a Field or a tracking result), "
                            f"got {type(result).__name__}")
    points = np.ascontiguousarray(result.points, dtype=np.float64)
    u = np.asarray(result.u, dtype=np.float64)
    valid = np.asarray(result.valid)
    rows, cols = (int(v) for v in result.grid_shape)
    n = rows * cols
    if points.shape != (n, 2):
        raise ValueError(f"points must be ({n}, 2) for grid_shape {(rows, cols)}, got {points.shape}")
    sequence = u.ndim == 3
    if u.shape[-2:] != (n, 2) or u.ndim not in (2, 3):
        raise ValueError(f"u must be ({n}, 2) or (T, {n}, 2), got {u.shape}")
    if valid.shape != u.shape[:-1]:
        raise ValueError(f"valid must have shape {u.shape[:-1]} to match u {u.shape}, got {valid.shape}")
    if not np.isfinite(points).all():
        raise ValueError("points contain NaN or infinity")
    valid = valid.astype(bool)
    finite = np.isfinite(u).all(axis=-1)
    valid = valid & finite  # a non-finite displacement is never used
    u = np.where(finite[..., None], u, 0.0)
    if not sequence:
        u, valid = u[None], valid[None]
    return Frames(points, np.ascontiguousarray(u), np.ascontiguousarray(valid, dtype=np.uint8), (rows, cols),
                  str(getattr(result, "units", "px")), sequence)


@dataclass(frozen=True)
class StrainTensor:
    """Components of one 2-D strain tensor measure, dimensionless.

    ``exx``, ``eyy``: normal strains along x and y; ``exy``: the *tensor* shear strain (half the
    engineering shear ``gamma_xy``). Each (n,) or (T, n); zero where the strain is not valid.
    """

    exx: np.ndarray
    eyy: np.ndarray
    exy: np.ndarray

    @property
    def gamma(self) -> np.ndarray:
        """Engineering shear strain ``2 exy``."""
        return 2.0 * self.exy


@dataclass(frozen=True)
class StrainField:
    """Strain on the points of a displacement field, per frame for a sequence.

    Shapes: per-point arrays are (n,) for a two-image field and (T, n) for a sequence (n points in
    ``grid_shape`` row-major order). Strain values are dimensionless (x 1e6 for µε) and exactly zero
    where ``valid`` is False: use ``valid`` (or :meth:`masked`) before averaging.

    Attributes
    ----------
    points : (n, 2) float64
        Reference positions (x, y), in ``units``.
    grad : (..., n, 2, 2) float64
        Displacement gradient ``[[dux/dx, dux/dy], [duy/dx, duy/dy]]``, dimensionless; ``F = I + grad``.
    valid : (..., n) bool
        Strain defined: the point and enough of its neighbours are valid, and det F > 0.
    small, green, log : StrainTensor
        Small (engineering) strain ``(G + G^T)/2``, Green-Lagrange ``(F^T F - I)/2`` and logarithmic
        (Lagrangian Hencky) strain ``ln(sqrt(F^T F))``.
    measure : str
        The measure ``exx``, ``eyy``, ``exy`` and the principal values refer to.
    e1, e2 : (..., n) float64
        Principal strains of ``measure``, e1 >= e2.
    angle : (..., n) float64
        Direction of e1, radians from +x towards +y, in (-pi/2, pi/2].
    von_mises : (..., n) float64
        Equivalent strain ``(2/sqrt(3)) sqrt(e1^2 + e1 e2 + e2^2)`` (von Mises, incompressible
        out-of-plane strain e3 = -(e1 + e2); equals e1 in incompressible uniaxial tension).
    grid_shape : (rows, cols)
    window : int
        Strain window (grid points per side) of the plane fit; 3 for ``method="differences"``.
    method : str
        ``"fit"`` or ``"differences"``.
    units : str
        Unit of ``points`` (strain itself is dimensionless).
    """

    points: np.ndarray
    grad: np.ndarray
    valid: np.ndarray
    small: StrainTensor
    green: StrainTensor
    log: StrainTensor
    measure: str
    e1: np.ndarray
    e2: np.ndarray
    angle: np.ndarray
    von_mises: np.ndarray
    grid_shape: tuple[int, int]
    window: int
    method: str
    units: str = "px"

    @property
    def tensor(self) -> StrainTensor:
        return getattr(self, self.measure)

    @property
    def exx(self) -> np.ndarray:
        """Normal strain along x of ``measure`` (default small strain), dimensionless."""
        return self.tensor.exx

    @property
    def eyy(self) -> np.ndarray:
        """Normal strain along y of ``measure``, dimensionless."""
        return self.tensor.eyy

    @property
    def exy(self) -> np.ndarray:
        """Tensor shear strain of ``measure`` (half the engineering shear), dimensionless."""
        return self.tensor.exy

    @property
    def deformation_gradient(self) -> np.ndarray:
        """``F = I + grad``, (..., n, 2, 2); identity where not valid."""
        return np.eye(2) + self.grad

    def longitudinal(self, angle: float) -> np.ndarray:
        """Longitudinal strain of a material fibre of direction `angle` (method.md eq. 16).

        ``E = (|A'B'| - |AB|) / |AB| = |F n| - 1`` with ``n = (cos angle, sin angle)``, angle in
        radians from +x towards +y; exact for finite deformation, dimensionless, 0 where not valid.
        """
        n = np.array([np.cos(angle), np.sin(angle)])
        e = np.linalg.norm(self.deformation_gradient @ n, axis=-1) - 1.0
        return np.where(self.valid, e, 0.0)

    def angular(self, angle: float = 0.0) -> np.ndarray:
        """Angular strain between two fibres initially orthogonal (method.md eq. 17), degrees.

        ``H = alpha' - 90`` with ``alpha' = arccos(u'.v' / (|u'| |v'|))`` for ``u = (cos a, sin a)``
        and ``v`` turned +90° from it (towards +y), a = `angle` in radians. Positive when the
        angle between them opens; 0 where not valid.
        """
        F = self.deformation_gradient
        u = F @ np.array([np.cos(angle), np.sin(angle)])
        v = F @ np.array([-np.sin(angle), np.cos(angle)])
        cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        h = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) - 90.0
        return np.where(self.valid, h, 0.0)

    def masked(self, values: np.ndarray) -> np.ma.MaskedArray:
        """`values` of the same shape as ``valid`` as a masked array (invalid points masked)."""
        return np.ma.masked_array(values, mask=~self.valid)

    def mean(self, values: np.ndarray) -> np.ndarray | float:
        """Mean of per-point `values` over the valid points (per frame for a sequence).

        Raises ValueError if a frame has no valid point (no NaN is ever returned).
        """
        values = np.asarray(values)
        count = self.valid.sum(axis=-1)
        if np.any(count == 0):
            raise ValueError("no valid strain point (in at least one frame): the mean is undefined")
        out = np.where(self.valid, values, 0.0).sum(axis=-1) / count
        return float(out) if np.ndim(out) == 0 else out

    def grid(self, values: np.ndarray) -> np.ndarray:
        """Reshape per-point `values` (..., n) to (..., rows, cols)."""
        values = np.asarray(values)
        return values.reshape(values.shape[:-1] + tuple(self.grid_shape))

    def to_dict(self) -> dict:
        """Plain arrays and scalars (for a results file): every component keyed by name."""
        out = {"points": self.points, "grad": self.grad, "valid": self.valid, "e1": self.e1, "e2": self.e2,
               "angle": self.angle, "von_mises": self.von_mises}
        for name in MEASURES:
            t = getattr(self, name)
            out.update({f"{name}_exx": t.exx, f"{name}_eyy": t.eyy, f"{name}_exy": t.exy})
        out.update(grid_shape=np.asarray(self.grid_shape), window=self.window, method=self.method,
                   measure=self.measure, units=self.units)
        return out

    def __repr__(self) -> str:
        frames = f"{self.valid.shape[0]} frames, " if self.valid.ndim == 2 else ""
        return (f"StrainField({self.grid_shape[0]}x{self.grid_shape[1]} points, {frames}"
                f"{int(self.valid.sum())}/{self.valid.size} valid, method={self.method!r}, window={self.window}, "
                f"measure={self.measure!r})")


def _window(window) -> int:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        raise TypeError(f"window must be an odd integer >= 3 (grid points per side), got {window!r}")
    if window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer >= 3 (grid points per side), got {window}")
    return int(window)


def _shape_gradient(result, f: Frames) -> np.ndarray:
    """The (T, n, 2, 2) shape-function gradient of a refined result, checked against its frames."""
    g = getattr(result, "gradient", None)
    if g is None:
        raise ValueError('method="shape" needs a result with a shape-function gradient: '
                         'match(..., refine="icgn")')
    g = np.asarray(g, dtype=np.float64)
    n = f.points.shape[0]
    if g.shape[-3:] != (n, 2, 2):
        raise ValueError(f"result.gradient must be ({n}, 2, 2) per frame, got {g.shape}")
    g = g.reshape((-1, n, 2, 2))
    if g.shape[0] != f.valid.shape[0]:
        raise ValueError(f"result.gradient has {g.shape[0]} frames, u has {f.valid.shape[0]}")
    return np.ascontiguousarray(np.where(np.isfinite(g), g, 0.0))


def _statuses(result, f: Frames) -> np.ndarray | None:
    """The (T, n) statuses of a result when it has them (which points were measurable), else None."""
    status = getattr(result, "status", None)
    if status is None:
        return None
    status = np.asarray(status)
    want = f.valid.shape if f.sequence else f.valid.shape[1:]
    if status.shape != want:
        raise ValueError(f"result.status must have the shape of result.valid, {want}, got {status.shape}")
    return status.reshape(f.valid.shape)


def _support(support) -> float:
    if isinstance(support, bool) or not isinstance(support, (int, float, np.integer, np.floating)) or \
            not 0.0 <= float(support) <= 1.0:
        raise ValueError(f"support must be a number from 0 to 1 (fraction of the window's points), got {support!r}")
    return float(support)


def strain(result, window: int = 5, *, method: str = "fit", measure: str = "small",
           support: float = 0.5, threads: int | None = None) -> StrainField:
    """Strain field of a displacement field (method.md §8).

    Parameters
    ----------
    result : Field or tracking result
        Any object with ``points`` (n, 2), ``u`` (n, 2) or (T, n, 2), ``valid`` (n,) or (T, n) and
        ``grid_shape`` (rows, cols); optional ``units`` (default "px"). Points and displacements must
        share one unit (pixels, or millimetres after a calibration); strain is dimensionless either way.
    window : int
        Strain window: side, in grid points, of the neighbourhood the displacement plane is fitted
        to (odd, >= 3; clipped at the grid border). Larger windows reduce noise and resolve less.
        Ignored by ``method="differences"``.
    method : {"fit", "differences"}
        ``"fit"``: local least-squares plane ``u = a + G (X - X_i)`` over the valid points of the
        window (common DIC practice). ``"differences"``: the paper's differences between neighbouring
        blocks (central along each grid direction, one-sided next to an invalid point or border).
        Both ignore invalid points and are exact for homogeneous (affine) fields. ``"shape"``: the
        pointwise gradient of each subset's shape function (``result.gradient``, from
        ``match(..., refine="icgn")``): no neighbourhood, no smoothing across points; ``window`` is
        ignored.
    measure : {"small", "green", "log"}
        The measure exposed as ``exx``, ``eyy``, ``exy`` and used for ``e1``, ``e2``, ``angle`` and
        ``von_mises``. All three tensors are always available (``.small``, ``.green``, ``.log``).
    support : float
        Neighbour support a point's strain window needs (``"fit"`` and ``"differences"``; see
        :mod:`optistrain.analysis.strain_support`): at least this fraction (0 to 1) of the window's
        measurable points (those neither ``low_texture`` nor ``outside``, read from
        ``result.status`` when it has one) valid, spread over half the window's rows and columns.
        It keeps a valid point among lost ones from reading a strain from two or three neighbours.
        0: only the fit's own rule (3 non-collinear points; the paper's method).
    threads : int, optional
        OpenMP threads (default: all); results do not depend on it.

    Returns
    -------
    StrainField
        Per point (and per frame). Points whose strain is undefined (invalid themselves, fewer than
        3 non-collinear valid points in the window, too little neighbour support, or det F <= 0)
        have ``valid`` False and zero strain; if no point is valid the result is all-invalid rather
        than an error.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if measure not in MEASURES:
        raise ValueError(f"measure must be one of {tuple(MEASURES)}, got {measure!r}")
    window = 3 if method == "differences" else (1 if method == "shape" else _window(window))
    nthreads = 0 if threads is None else int(threads)
    if nthreads < 0:
        raise ValueError(f"threads must be >= 1, got {threads!r}")
    support = _support(support)
    f = as_frames(result)
    shape_gradient = _shape_gradient(result, f) if method == "shape" else None
    status = _statuses(result, f) if method != "shape" and support > 0 else None
    rows, cols = f.grid_shape
    T, n = f.valid.shape
    grad = np.empty((T, n, 2, 2))
    tensors = np.empty((T, n, 3, 3))
    principal = np.empty((T, n, 4))
    valid = np.empty((T, n), dtype=bool)
    for t in range(T):
        if shape_gradient is not None:
            g, ok = shape_gradient[t], f.valid[t]
        else:
            g, ok = core.strain_gradient(f.points, f.u[t], f.valid[t], rows, cols, window, method == "differences",
                                         nthreads)
            held = supported(f.valid[t], (rows, cols), window, support, None if status is None else status[t])
            ok = (ok.astype(bool) & held).astype(np.uint8)
        tens, prin, ok = core.strain_measures(g, ok, MEASURES[measure], nthreads)
        grad[t], tensors[t], principal[t], valid[t] = g, tens, prin, ok.astype(bool)
    grad[~valid] = 0.0
    if not f.sequence:
        grad, tensors, principal, valid = grad[0], tensors[0], principal[0], valid[0]
    parts = [StrainTensor(*(np.ascontiguousarray(tensors[..., m, c]) for c in range(3))) for m in range(3)]
    return StrainField(points=f.points, grad=grad, valid=valid, small=parts[0], green=parts[1], log=parts[2],
                       measure=measure, e1=principal[..., 0].copy(), e2=principal[..., 1].copy(),
                       angle=principal[..., 2].copy(), von_mises=principal[..., 3].copy(), grid_shape=(rows, cols),
                       window=window, method=method, units=f.units)
