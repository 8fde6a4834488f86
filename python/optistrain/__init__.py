"""optistrain: displacement and strain fields from images of strength tests by block matching.

Conventions (``docs/method.md``): image coordinates (x, y) = (column, row) with the origin at the
centre of the top-left pixel; displacement u = current - reference position; pixel units.
"""

from . import filters, grid, synthetic
from .field import Field
from .matching import match, similarity_map
from .status import Status

__version__ = "0.1.0"
__all__ = ["Field", "Status", "filters", "grid", "match", "similarity_map", "synthetic", "__version__"]
