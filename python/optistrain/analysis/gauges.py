"""Virtual gauges on a measured displacement field (method.md §8, eq. 16): a virtual
extensometer (two points, or two short lines, on the specimen) and a virtual strain gauge (a
rectangle whose mean strain along its direction is read, like a foil gauge), per frame, with
CSV export of any number of gauges.

Gauge geometry is given in the reference configuration, in the unit of the result's points
(pixels, or millimetres after a calibration). Displacements at the gauge points come from the C++
core's local plane fit over the valid grid points around each (interpolation only: a point
outside the measured region raises). Readings are relative elongations, dimensionless
(x 1e6 for µε, which the CSV export uses).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field as dataclass_field

import numpy as np

from ..native import core
from .strain import as_frames

__all__ = ["Gauges", "extensometer", "strain_gauge"]


def _point(name: str, value) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise ValueError(f"{name} must be a finite (x, y) pair, got {value!r}")
    return p


def _length(name: str, value, positive: bool) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise ValueError(f"{name} must be a finite number {'> 0' if positive else '>= 0'}, got {value!r}")
    return v


def _samples(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


FITS = {"plane": 1, "quadratic": 2}


def _fibres(result, starts: np.ndarray, ends: np.ndarray, window: int, what: str,
            return_valid: bool, fit: str = "plane"):
    """Mean relative elongation (eq. 16) of fibres starts[k] -> ends[k], each end an average of
    several sample points: starts/ends (fibres, samples, 2). Returns per frame."""
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer >= 3 (grid points per side), got {window!r}")
    if fit not in FITS:
        raise ValueError(f"fit must be one of {tuple(FITS)}, got {fit!r}")
    f = as_frames(result)
    rows, cols = f.grid_shape
    query = np.ascontiguousarray(np.concatenate([starts.reshape(-1, 2), ends.reshape(-1, 2)]))
    T = f.valid.shape[0]
    values = np.zeros(T)
    ok = np.zeros(T, dtype=bool)
    for t in range(T):
        u, good = core.interpolate_displacement(f.points, f.u[t], f.valid[t], rows, cols, int(window), query,
                                                 FITS[fit])
        if not good.all():
            continue
        # Current positions of the fibre ends: the mean of their samples (a short line's centre).
        cur = (query + u).reshape((2,) + starts.shape)
        a, b = cur[0].mean(axis=1), cur[1].mean(axis=1)
        length0 = np.linalg.norm(ends.mean(axis=1) - starts.mean(axis=1), axis=-1)
        values[t] = float(np.mean(np.linalg.norm(b - a, axis=-1) / length0 - 1.0))
        ok[t] = True
    if not ok.any():
        raise ValueError(f"{what} is outside the measured region (some of its points have no valid displacement "
                         f"around them to interpolate from, in every frame)")
    if not ok.all() and not return_valid:
        bad = np.flatnonzero(~ok).tolist()
        raise ValueError(f"{what} has no valid displacement in frame(s) {bad[:10]}; pass return_valid=True to get "
                         f"readings with a validity mask instead")
    out = values if f.sequence else float(values[0])
    if return_valid:
        return out, (ok if f.sequence else bool(ok[0]))
    return out


def _ends(a: np.ndarray, b: np.ndarray, line: float, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample points (1, samples, 2) of the two end lines, perpendicular to AB and centred on A, B."""
    d = b - a
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    offs = np.linspace(-0.5 * line, 0.5 * line, samples) if line > 0 and samples > 1 else np.zeros(1)
    return (a + offs[:, None] * normal)[None], (b + offs[:, None] * normal)[None]


def extensometer(result, a, b, *, line: float = 0.0, samples: int = 5, window: int = 5, fit: str = "plane",
                 return_valid: bool = False):
    """Virtual extensometer: relative elongation of the gauge AB (method.md eq. 16).

    ``E = (|A'B'| - |AB|) / |AB|`` with ``A' = A + u(A)``, ``B' = B + u(B)``.

    Parameters
    ----------
    result : Field or tracking result
        As for :func:`optistrain.strain`: ``points``, ``u`` (n, 2) or (T, n, 2), ``valid``,
        ``grid_shape``.
    a, b : (x, y)
        Gauge end points in the reference configuration, in the unit of ``result.points``.
    line : float
        If > 0, each end is a short line of this length perpendicular to AB, centred on the end
        point; its displacement is the mean over ``samples`` points along it (knife edges).
    samples : int
        Points along each end line.
    window : int
        Side, in grid points, of the neighbourhood whose valid displacements are fitted to
        interpolate u at each gauge point (odd, >= 3; >= 5 for ``fit="quadratic"``).
    fit : {"plane", "quadratic"}
        Surface fitted over the window. A plane averages noise best but is exact only where the
        strain is uniform: where it varies it biases u at each gauge end by about u'' h^2 / 3
        (h = grid step), which a short gauge in a strain gradient (a neck, a hole) reads as
        hundreds of µε. A quadratic is exact there too, at about twice the noise: the better choice
        with IC-GN displacements or wherever the strain is not uniform.
    return_valid : bool
        Also return the per-frame validity instead of raising when some frames have no valid data
        at the gauge (those readings are 0).

    Returns
    -------
    float or (T,) ndarray
        Relative elongation (dimensionless): a float for a two-image field, one value per frame for
        a sequence. With ``return_valid``, a pair (readings, valid).

    Raises
    ------
    ValueError
        If A = B, or the gauge is outside the measured region (no valid points to interpolate from).
    """
    a, b = _point("a", a), _point("b", b)
    if not np.linalg.norm(b - a) > 0:
        raise ValueError("extensometer end points a and b must differ")
    starts, ends = _ends(a, b, _length("line", line, False), _samples("samples", samples))
    return _fibres(result, starts, ends, window, f"extensometer {tuple(a)}-{tuple(b)}", return_valid, fit)


def strain_gauge(result, center, length: float, width: float, angle: float = 0.0, *, fibres: int = 5,
                 window: int = 5, fit: str = "plane", return_valid: bool = False):
    """Virtual strain gauge: mean strain of a rectangle along its direction (like a foil gauge).

    The rectangle, centred on `center` with side `length` along direction `angle` and `width`
    across it, is covered by `fibres` parallel fibres spanning its length, evenly spread across its
    width (edges included; one central fibre if width is 0); the reading is the mean of their
    relative elongations (eq. 16), i.e. the mean longitudinal strain over the gauge area.

    Parameters
    ----------
    result : Field or tracking result
        As for :func:`extensometer`.
    center : (x, y)
        Centre of the gauge, reference configuration, unit of ``result.points``.
    length, width : float
        Gauge length (along `angle`, > 0) and width (>= 0), same unit.
    angle : float
        Gauge direction, **radians** from +x towards +y (clockwise on screen, as ``StrainField.angle``).
    fibres : int
        Number of fibres across the width.
    window, fit, return_valid
        As for :func:`extensometer`.

    Returns
    -------
    float or (T,) ndarray
        Mean strain along the gauge direction (dimensionless), per frame for a sequence.
    """
    c = _point("center", center)
    length = _length("length", length, True)
    width = _length("width", width, False)
    angle = float(angle)
    if not math.isfinite(angle):
        raise ValueError(f"angle must be finite (radians), got {angle!r}")
    nf = _samples("fibres", fibres) if width > 0 else 1
    d = np.array([math.cos(angle), math.sin(angle)])
    p = np.array([-d[1], d[0]])
    offs = np.linspace(-0.5 * width, 0.5 * width, nf) if nf > 1 else np.zeros(1)
    mids = c + offs[:, None] * p
    starts = (mids - 0.5 * length * d)[:, None, :]
    ends = (mids + 0.5 * length * d)[:, None, :]
    return _fibres(result, starts, ends, window, f"strain gauge at {tuple(c)}", return_valid, fit)


@dataclass
class Gauges:
    """Any number of named virtual gauges, evaluated together and exported to CSV.

    Examples
    --------
    >>> g = Gauges().add_extensometer("E1", (100, 250), (300, 250)).add_strain_gauge("SG1", (200, 250), 60, 20)
    >>> readings = g.evaluate(result)          # {"E1": (T,) array, "SG1": (T,) array}
    >>> g.to_csv("gauges.csv", result)        # frame, then one column per gauge in µε
    """

    _gauges: dict = dataclass_field(default_factory=dict)

    def _add(self, name: str, kind: str, kwargs: dict) -> "Gauges":
        if not isinstance(name, str) or not name or name in self._gauges or "," in name:
            raise ValueError(f"gauge name must be a new non-empty string without commas, got {name!r}")
        self._gauges[name] = (kind, kwargs)
        return self

    def add_extensometer(self, name: str, a, b, **options) -> "Gauges":
        """Add a virtual extensometer (arguments of :func:`extensometer`)."""
        return self._add(name, "extensometer", dict(a=tuple(_point("a", a)), b=tuple(_point("b", b)), **options))

    def add_strain_gauge(self, name: str, center, length: float, width: float, angle: float = 0.0,
                         **options) -> "Gauges":
        """Add a virtual strain gauge (arguments of :func:`strain_gauge`; angle in radians)."""
        return self._add(name, "strain_gauge", dict(center=tuple(_point("center", center)), length=float(length),
                                                    width=float(width), angle=float(angle), **options))

    @property
    def names(self) -> list[str]:
        return list(self._gauges)

    def evaluate(self, result) -> dict[str, np.ndarray]:
        """Readings of every gauge: name -> (T,) relative elongation (dimensionless), T = 1 for a
        two-image field."""
        funcs = {"extensometer": extensometer, "strain_gauge": strain_gauge}
        return {name: np.atleast_1d(funcs[kind](result, **kw)) for name, (kind, kw) in self._gauges.items()}

    def to_csv(self, path, result, time=None, *, microstrain: bool = True) -> dict[str, np.ndarray]:
        """Write the readings as CSV: a comment line per gauge definition (in the result's unit), a
        header with units, one row per frame. Returns the readings (dimensionless).

        Parameters
        ----------
        time : (T,) array_like, optional
            Time of each frame, seconds; written as a column ``time (s)``.
        microstrain : bool
            Write readings in µε (default) or dimensionless.
        """
        readings = self.evaluate(result)
        units = str(getattr(result, "units", "px"))
        T = len(next(iter(readings.values()))) if readings else 0
        if time is not None:
            time = np.asarray(time, dtype=np.float64)
            if time.shape != (T,):
                raise ValueError(f"time must have shape ({T},), got {time.shape}")
        scale, unit = (1e6, "µε") if microstrain else (1.0, "1")
        with open(path, "w", newline="", encoding="utf-8") as fh:
            for name, (kind, kw) in self._gauges.items():
                fh.write(f"# {name}: {kind} {kw} (coordinates in {units})\n")
            w = csv.writer(fh)
            w.writerow(["frame"] + (["time (s)"] if time is not None else []) + [f"{n} ({unit})" for n in readings])
            for t in range(T):
                w.writerow([t] + ([repr(float(time[t]))] if time is not None else [])
                           + [repr(float(r[t] * scale)) for r in readings.values()])
        return readings
