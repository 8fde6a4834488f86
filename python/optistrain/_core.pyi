"""
optistrain C++ core (private: use the optistrain package)
"""
from __future__ import annotations
import numpy
import numpy.typing
import typing
__all__: list[str] = ['BSplineImage', 'MatchSettings', 'PropagationSettings', 'RefineOutcome', 'RefineSettings', 'RefineShape', 'Status', 'StrainMeasure', 'Subpixel', 'csm_at_points', 'csm_surface', 'fill_lost', 'gaussian_smooth', 'grid_grey_levels', 'interpolate_displacement', 'match_grid', 'match_points', 'match_propagate', 'refine_points', 'replace_anomalous_rms', 'replace_normalized_median', 'strain_gradient', 'strain_measures']
class Status:
    """
    Per-point status codes (optistrain/status.hpp).
    
    Members:
    
      ok
    
      low_texture
    
      search_edge
    
      fit_failed
    
      replaced
    
      outside
    
      low_score
    
      refine_failed
    """
    __members__: typing.ClassVar[dict[str, Status]]
    fit_failed: typing.ClassVar[Status]
    low_score: typing.ClassVar[Status]
    low_texture: typing.ClassVar[Status]
    ok: typing.ClassVar[Status]
    outside: typing.ClassVar[Status]
    refine_failed: typing.ClassVar[Status]
    replaced: typing.ClassVar[Status]
    search_edge: typing.ClassVar[Status]
    @typing.overload
    def __eq__(self, other: Status) -> bool:
        ...
    @typing.overload
    def __eq__(self, other: typing.Any) -> bool:
        ...
    def __getstate__(self) -> int:
        ...
    def __hash__(self) -> int:
        ...
    def __index__(self) -> int:
        ...
    def __init__(self, value: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __int__(self) -> int:
        ...
    @typing.overload
    def __ne__(self, other: Status) -> bool:
        ...
    @typing.overload
    def __ne__(self, other: typing.Any) -> bool:
        ...
    def __repr__(self) -> str:
        ...
    def __setstate__(self, state: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __str__(self) -> str:
        ...
    @property
    def name(self) -> str:
        ...
    @property
    def value(self) -> int:
        ...
class Subpixel:
    """
    Members:
    
      none
    
      gaussian_lm
    
      gaussian_3point
    """
    __members__: typing.ClassVar[dict[str, Subpixel]]
    gaussian_3point: typing.ClassVar[Subpixel]
    gaussian_lm: typing.ClassVar[Subpixel]
    none: typing.ClassVar[Subpixel]
    @typing.overload
    def __eq__(self, other: Subpixel) -> bool:
        ...
    @typing.overload
    def __eq__(self, other: typing.Any) -> bool:
        ...
    def __getstate__(self) -> int:
        ...
    def __hash__(self) -> int:
        ...
    def __index__(self) -> int:
        ...
    def __init__(self, value: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __int__(self) -> int:
        ...
    @typing.overload
    def __ne__(self, other: Subpixel) -> bool:
        ...
    @typing.overload
    def __ne__(self, other: typing.Any) -> bool:
        ...
    def __repr__(self) -> str:
        ...
    def __setstate__(self, state: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __str__(self) -> str:
        ...
    @property
    def name(self) -> str:
        ...
    @property
    def value(self) -> int:
        ...
class MatchSettings:
    subpixel: Subpixel
    def __init__(self) -> None:
        ...
    @property
    def block(self) -> int:
        ...
    @block.setter
    def block(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def fit_window(self) -> int:
        ...
    @fit_window.setter
    def fit_window(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def gain(self) -> float:
        ...
    @gain.setter
    def gain(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def k(self) -> float:
        ...
    @k.setter
    def k(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_score(self) -> float:
        ...
    @min_score.setter
    def min_score(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_std(self) -> float:
        ...
    @min_std.setter
    def min_std(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def offset(self) -> float:
        ...
    @offset.setter
    def offset(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def search(self) -> int:
        ...
    @search.setter
    def search(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def shift_iterations(self) -> int:
        ...
    @shift_iterations.setter
    def shift_iterations(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def shift_tolerance(self) -> float:
        ...
    @shift_tolerance.setter
    def shift_tolerance(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def threads(self) -> int:
        ...
    @threads.setter
    def threads(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
class PropagationSettings:
    def __init__(self) -> None:
        ...
    @property
    def collapse(self) -> float:
        ...
    @collapse.setter
    def collapse(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def local_search(self) -> int:
        ...
    @local_search.setter
    def local_search(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def seeds(self) -> int:
        ...
    @seeds.setter
    def seeds(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
class StrainMeasure:
    """
    Strain measure whose principal values are computed.
    
    Members:
    
      small
    
      green
    
      log
    """
    __members__: typing.ClassVar[dict[str, StrainMeasure]]
    green: typing.ClassVar[StrainMeasure]
    log: typing.ClassVar[StrainMeasure]
    small: typing.ClassVar[StrainMeasure]
    @typing.overload
    def __eq__(self, other: StrainMeasure) -> bool:
        ...
    @typing.overload
    def __eq__(self, other: typing.Any) -> bool:
        ...
    def __getstate__(self) -> int:
        ...
    def __hash__(self) -> int:
        ...
    def __index__(self) -> int:
        ...
    def __init__(self, value: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __int__(self) -> int:
        ...
    @typing.overload
    def __ne__(self, other: StrainMeasure) -> bool:
        ...
    @typing.overload
    def __ne__(self, other: typing.Any) -> bool:
        ...
    def __repr__(self) -> str:
        ...
    def __setstate__(self, state: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __str__(self) -> str:
        ...
    @property
    def name(self) -> str:
        ...
    @property
    def value(self) -> int:
        ...
class RefineShape:
    """
    Members:
    
      affine
    
      quadratic
    """
    __members__: typing.ClassVar[dict[str, RefineShape]]
    affine: typing.ClassVar[RefineShape]
    quadratic: typing.ClassVar[RefineShape]
    @typing.overload
    def __eq__(self, other: RefineShape) -> bool:
        ...
    @typing.overload
    def __eq__(self, other: typing.Any) -> bool:
        ...
    def __getstate__(self) -> int:
        ...
    def __hash__(self) -> int:
        ...
    def __index__(self) -> int:
        ...
    def __init__(self, value: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __int__(self) -> int:
        ...
    @typing.overload
    def __ne__(self, other: RefineShape) -> bool:
        ...
    @typing.overload
    def __ne__(self, other: typing.Any) -> bool:
        ...
    def __repr__(self) -> str:
        ...
    def __setstate__(self, state: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __str__(self) -> str:
        ...
    @property
    def name(self) -> str:
        ...
    @property
    def value(self) -> int:
        ...
class RefineOutcome:
    """
    Members:
    
      converged
    
      low_texture
    
      outside
    
      diverged
    
      skipped
    """
    __members__: typing.ClassVar[dict[str, RefineOutcome]]
    converged: typing.ClassVar[RefineOutcome]
    diverged: typing.ClassVar[RefineOutcome]
    low_texture: typing.ClassVar[RefineOutcome]
    outside: typing.ClassVar[RefineOutcome]
    skipped: typing.ClassVar[RefineOutcome]
    @typing.overload
    def __eq__(self, other: RefineOutcome) -> bool:
        ...
    @typing.overload
    def __eq__(self, other: typing.Any) -> bool:
        ...
    def __getstate__(self) -> int:
        ...
    def __hash__(self) -> int:
        ...
    def __index__(self) -> int:
        ...
    def __init__(self, value: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __int__(self) -> int:
        ...
    @typing.overload
    def __ne__(self, other: RefineOutcome) -> bool:
        ...
    @typing.overload
    def __ne__(self, other: typing.Any) -> bool:
        ...
    def __repr__(self) -> str:
        ...
    def __setstate__(self, state: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    def __str__(self) -> str:
        ...
    @property
    def name(self) -> str:
        ...
    @property
    def value(self) -> int:
        ...
class RefineSettings:
    shape: RefineShape
    def __init__(self) -> None:
        ...
    @property
    def block(self) -> int:
        ...
    @block.setter
    def block(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def max_gradient(self) -> float:
        ...
    @max_gradient.setter
    def max_gradient(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def max_iterations(self) -> int:
        ...
    @max_iterations.setter
    def max_iterations(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def max_shift(self) -> float:
        ...
    @max_shift.setter
    def max_shift(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_std(self) -> float:
        ...
    @min_std.setter
    def min_std(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def min_zncc(self) -> float:
        ...
    @min_zncc.setter
    def min_zncc(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
    @property
    def threads(self) -> int:
        ...
    @threads.setter
    def threads(self, arg0: typing.SupportsInt | typing.SupportsIndex) -> None:
        ...
    @property
    def tolerance(self) -> float:
        ...
    @tolerance.setter
    def tolerance(self, arg0: typing.SupportsFloat | typing.SupportsIndex) -> None:
        ...
class BSplineImage:
    """
    Cubic B-spline coefficients of an image (float32), computed once.
    """
    @staticmethod
    def from_coefficients(coefficients: numpy.typing.NDArray[numpy.float32], scale: typing.SupportsFloat | typing.SupportsIndex, origin: tuple[typing.SupportsInt | typing.SupportsIndex, typing.SupportsInt | typing.SupportsIndex] = (0, 0)) -> BSplineImage:
        """
        The (h, w) float32 `coefficients` of the rectangle of a whole image whose top-left node is `origin` (x, y), as `coefficients` and `scale` give them (e.g. a crop of another BSplineImage's, with its origin added): values inside are the whole image's, bit for bit.
        """
    def __init__(self, image: numpy.typing.NDArray[numpy.float32], threads: typing.SupportsInt | typing.SupportsIndex = 0) -> None:
        ...
    def inside(self, x: typing.SupportsFloat | typing.SupportsIndex, y: typing.SupportsFloat | typing.SupportsIndex) -> bool:
        ...
    def value_gradient(self, x: typing.SupportsFloat | typing.SupportsIndex, y: typing.SupportsFloat | typing.SupportsIndex) -> tuple[float, float, float]:
        """
        Interpolated value and gradient (d/dx, d/dy) at (x, y).
        """
    @property
    def coefficients(self) -> numpy.ndarray:
        """
        Read-only (height, width) float32 view of the coefficients.
        """
    @property
    def height(self) -> int:
        ...
    @property
    def origin(self) -> tuple[int, int]:
        """
        Image position (x, y) of the top-left coefficient (0, 0 for a whole image).
        """
    @property
    def scale(self) -> float:
        """
        The power of two the coefficients carry (see from_coefficients).
        """
    @property
    def width(self) -> int:
        ...
def csm_at_points(ref: numpy.typing.NDArray[numpy.float32], cur: numpy.typing.NDArray[numpy.float32], centres: numpy.typing.NDArray[numpy.float64], displacements: numpy.typing.NDArray[numpy.int32], active: typing.Any, settings: MatchSettings) -> tuple:
    """
    The CSM of each block at one integer displacement (n, 2) int32, no search; returns (score (n,), status (n,)): ok, low_score (score <= settings.min_score), outside or low_texture.
    """
def csm_surface(ref: numpy.typing.NDArray[numpy.float32], cur: numpy.typing.NDArray[numpy.float32], x0: typing.SupportsInt | typing.SupportsIndex, y0: typing.SupportsInt | typing.SupportsIndex, block: typing.SupportsInt | typing.SupportsIndex, dx_min: typing.SupportsInt | typing.SupportsIndex, dx_max: typing.SupportsInt | typing.SupportsIndex, dy_min: typing.SupportsInt | typing.SupportsIndex, dy_max: typing.SupportsInt | typing.SupportsIndex, k: typing.SupportsFloat | typing.SupportsIndex, min_std: typing.SupportsFloat | typing.SupportsIndex) -> tuple:
    """
    CSM of the block with top-left (x0, y0) for each candidate; returns (values [dy, dx], window, status).
    """
def fill_lost(u: numpy.typing.NDArray[numpy.float64], valid: numpy.typing.NDArray[numpy.uint8], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, threads: typing.SupportsInt | typing.SupportsIndex = 0, max_radius: typing.SupportsInt | typing.SupportsIndex = 0) -> None:
    """
    In place: every invalid point gets a plane fit of its valid neighbours (growing windows).
    """
def gaussian_smooth(u: numpy.typing.NDArray[numpy.float64], status: numpy.typing.NDArray[numpy.uint8], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, sigma: typing.SupportsFloat | typing.SupportsIndex, threads: typing.SupportsInt | typing.SupportsIndex = 0) -> None:
    """
    In place Gaussian smoothing of the valid points (sigma in grid units).
    """
def grid_grey_levels(ref: numpy.typing.NDArray[numpy.float32], cur: numpy.typing.NDArray[numpy.float32], x0: typing.SupportsInt | typing.SupportsIndex, y0: typing.SupportsInt | typing.SupportsIndex, step: typing.SupportsInt | typing.SupportsIndex, rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, settings: MatchSettings) -> tuple[float, float, float]:
    """
    (c0, c1, scale): the grey-level origins and scale match_grid takes its sums relative to for a block grid.
    """
def interpolate_displacement(points: numpy.typing.NDArray[numpy.float64], u: numpy.typing.NDArray[numpy.float64], valid: numpy.typing.NDArray[numpy.uint8], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, window: typing.SupportsInt | typing.SupportsIndex, query: numpy.typing.NDArray[numpy.float64], order: typing.SupportsInt | typing.SupportsIndex = 1, threads: typing.SupportsInt | typing.SupportsIndex = 0) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.uint8]]:
    """
    Displacement (m, 2) at query points by a local plane (order 1) or quadratic (order 2) fit, and its (m,) validity.
    """
def match_grid(ref: numpy.typing.NDArray[numpy.float32], cur: numpy.typing.NDArray[numpy.float32], x0: typing.SupportsInt | typing.SupportsIndex, y0: typing.SupportsInt | typing.SupportsIndex, step: typing.SupportsInt | typing.SupportsIndex, rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, active: typing.Any, settings: MatchSettings, grey_levels: tuple[typing.SupportsFloat | typing.SupportsIndex, typing.SupportsFloat | typing.SupportsIndex, typing.SupportsFloat | typing.SupportsIndex] | None = None) -> tuple:
    """
    Full search on a rows x cols block grid (top-left of block (i, j) at x0 + j step, y0 + i step), sharing correlations between overlapping blocks; returns (u, score, status). grey_levels: (c0, c1, scale) the correlation sums are taken relative to (default grid_grey_levels of this grid; give a whole grid's to a sub-grid of it to get the whole grid's results bit for bit).
    """
def match_points(ref: numpy.typing.NDArray[numpy.float32], cur: numpy.typing.NDArray[numpy.float32], centres: numpy.typing.NDArray[numpy.float64], search_centres: typing.Any, active: typing.Any, settings: MatchSettings, starts: typing.Any = None) -> tuple:
    """
    Match blocks at (n, 2) centres; returns (u (n, 2), score (n,), status (n,)). starts: (n, 2) float64 sub-pixel starts (NaN rows: the search) matched without the integer search where the start holds (PointMatcher::match_started); with them the result is (u, score, status, started (n,) uint8).
    """
def match_propagate(ref: numpy.typing.NDArray[numpy.float32], cur: numpy.typing.NDArray[numpy.float32], centres: numpy.typing.NDArray[numpy.float64], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, active: typing.Any, settings: MatchSettings, propagation: PropagationSettings) -> tuple:
    """
    Seeded propagation over a rows x cols grid; returns (u, score, status, full_searches).
    """
def refine_points(ref: numpy.typing.NDArray[numpy.float32], cur: BSplineImage, centres: numpy.typing.NDArray[numpy.float64], seeds: numpy.typing.NDArray[numpy.float64], active: typing.Any, settings: RefineSettings) -> tuple:
    """
    IC-GN refinement of (n, 2) centres from (n, 12) seed shape parameters (u, v, ux, uy, vx, vy, uxx, uxy, uyy, vxx, vxy, vyy); returns (params (n, 12), iterations (n,), zncc (n,), outcome (n,)).
    """
def replace_anomalous_rms(u: numpy.typing.NDArray[numpy.float64], status: numpy.typing.NDArray[numpy.uint8], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, factor: typing.SupportsFloat | typing.SupportsIndex, floor: typing.SupportsFloat | typing.SupportsIndex, min_neighbours: typing.SupportsInt | typing.SupportsIndex) -> int:
    """
    In place; returns the number of vectors replaced.
    """
def replace_normalized_median(u: numpy.typing.NDArray[numpy.float64], status: numpy.typing.NDArray[numpy.uint8], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, threshold: typing.SupportsFloat | typing.SupportsIndex, eps: typing.SupportsFloat | typing.SupportsIndex, min_neighbours: typing.SupportsInt | typing.SupportsIndex) -> int:
    """
    In place; returns the number replaced.
    """
def strain_gradient(points: numpy.typing.NDArray[numpy.float64], u: numpy.typing.NDArray[numpy.float64], valid: numpy.typing.NDArray[numpy.uint8], rows: typing.SupportsInt | typing.SupportsIndex, cols: typing.SupportsInt | typing.SupportsIndex, window: typing.SupportsInt | typing.SupportsIndex, differences: bool, threads: typing.SupportsInt | typing.SupportsIndex = 0) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.uint8]]:
    """
    Displacement gradient (n, 2, 2) [[dux/dx, dux/dy], [duy/dx, duy/dy]] and its (n,) validity.
    """
def strain_measures(grad: numpy.typing.NDArray[numpy.float64], valid: numpy.typing.NDArray[numpy.uint8], of: StrainMeasure, threads: typing.SupportsInt | typing.SupportsIndex = 0) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.uint8]]:
    """
    tensors (n, 3, 3): [small, green, log] x [exx, eyy, exy]; principal (n, 4): e1, e2, angle, von Mises of measure `of`; validity (n,).
    """
