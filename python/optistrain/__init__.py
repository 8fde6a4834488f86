"""optistrain: displacement and strain fields from images of strength tests by block matching.

Conventions (``docs/method.md``): image coordinates (x, y) = (column, row) with the origin at the
centre of the top-left pixel; displacement u = current - reference position; pixel units.
"""

from importlib.metadata import version as _distribution_version

from . import filters, grid, synthetic
from .field import Field
from .matching import match, similarity_map
from .status import Status
from .strain import StrainField, strain
from .gauges import Gauges, extensometer, strain_gauge
from .calibration import Calibration, calibrate
from .frames import FrameError, read_frames
from .results import load
from .track import Track, track

__version__ = _distribution_version("optistrain")  # defined once: pyproject.toml
__all__ = [
    "Calibration", "Field", "FrameError", "Gauges", "Status", "StrainField", "Track", "__version__",
    "calibrate", "extensometer", "filters", "grid", "load", "match", "read_frames", "similarity_map", "strain",
    "strain_gauge", "synthetic", "track",
]
