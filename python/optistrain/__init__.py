"""optistrain: displacement and strain fields from images of strength tests by block matching.

Conventions (``docs/method.md``): image coordinates (x, y) = (column, row) with the origin at the
centre of the top-left pixel; displacement u = current - reference position; pixel units.

The package is layered; a module imports only from its own layer or those below
(``docs/architecture.md``):

====  ===========  =========================================================================
 0    settings     the settings model (pure Python); ``native``, the only importer of ``_core``
 1    data         result containers: status codes, :class:`Field`, :class:`Track`
 2    io           image files and grey levels, frame sources, the results file, export
 3    analysis     matching, refinement, tracking, strain, gauges, calibration; tiles on a Dask cluster
 4    app          run configurations, the command line, many runs on a cluster, reports, plots, the demo
====  ===========  =========================================================================

``optistrain.synthetic`` (the test-image generator) is imported only when used.
"""

from .version import __version__
from .settings import Settings, SettingsError
from .data.status import Status
from .data.field import Field
from .data.track_result import Track
from .io.frames import FrameError, read_frames
from .io.results_file import load
from .analysis import filters, grid
from .analysis.calibration import Calibration, calibrate
from .analysis.gauges import Gauges, extensometer, strain_gauge
from .analysis.matching import match, similarity_map
from .analysis.strain import StrainField, strain
from .analysis.tracking.sequence import track
from .app.run_many import run_many

__all__ = [
    "Calibration", "Field", "FrameError", "Gauges", "Settings", "SettingsError", "Status", "StrainField", "Track",
    "__version__", "calibrate", "extensometer", "filters", "grid", "load", "match", "read_frames", "run_many",
    "similarity_map", "strain", "strain_gauge", "synthetic", "track",
]


def __getattr__(name: str):
    # The generator (1,000 lines, OpenCV) is for tests, benchmarks and the demo: load it on first use.
    if name == "synthetic":
        import importlib

        return importlib.import_module(".synthetic", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
