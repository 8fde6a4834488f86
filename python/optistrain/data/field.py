"""The result of two-image matching: a displacement field on a grid of points."""

from __future__ import annotations

from dataclasses import dataclass, field as dataclass_field

import numpy as np

from .status import Status, is_valid


@dataclass
class Field:
    """Displacement field measured between a reference and a current image.

    Attributes
    ----------
    points : (n, 2) float64
        Block centres (x, y) in the reference image, pixels (x = column, y = row, origin at the
        centre of the top-left pixel).
    u : (n, 2) float64
        Displacement (ux, uy) = current - reference position, pixels. Never NaN: where a point
        is not valid it holds the best available estimate (or the search centre) and `status`
        says why.
    score : (n,) float64
        CSM at the integer peak (1 = identical blocks). With ``strategy="propagate"`` in the CSM mode
        (image-shift refinement, no IC-GN), points matched from their neighbours' predicted
        displacement have no integer search: theirs is the CSM at their last resampled sub-pixel position.
    status : (n,) uint8
        :class:`optistrain.Status` codes.
    grid_shape : (rows, cols)
        ``points``, ``u``, ``score`` and ``status`` reshape to this grid, row-major.
    settings : dict
        The settings the field was measured with.
    units : str
        Unit of `points` and `u` ("px").
    gradient : (n, 2, 2) float64 or None
        Displacement gradient ``[[dux/dx, dux/dy], [duy/dx, duy/dy]]`` (dimensionless, with respect
        to reference coordinates) from the IC-GN shape function at each point; ``None`` without
        refinement. Zero where the point was not refined (see `status`).
    iterations : (n,) int32 or None
        IC-GN iterations per point (0 where not refined); ``None`` without refinement.
    zncc : (n,) float64 or None
        Zero-normalised cross-correlation of the refined subset (0 where not refined); ``None``
        without refinement.
    """

    points: np.ndarray
    u: np.ndarray
    score: np.ndarray
    status: np.ndarray
    grid_shape: tuple[int, int]
    settings: dict = dataclass_field(default_factory=dict)
    units: str = "px"
    gradient: np.ndarray | None = None
    iterations: np.ndarray | None = None
    zncc: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: status ``ok`` or ``replaced``."""
        return is_valid(self.status)

    def grid(self, values: np.ndarray) -> np.ndarray:
        """Reshape per-point `values` (n, ...) to the grid (rows, cols, ...)."""
        values = np.asarray(values)
        return values.reshape(self.grid_shape + values.shape[1:])

    def counts(self) -> dict[str, int]:
        """Number of points per status name."""
        return {s.name: int(np.count_nonzero(self.status == s)) for s in Status}

    def __repr__(self) -> str:
        valid = int(np.count_nonzero(self.valid))
        return (f"Field({self.grid_shape[0]}x{self.grid_shape[1]} points, {valid}/{len(self.status)} valid, "
                f"units={self.units!r})")
