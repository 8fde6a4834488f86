"""Per-point status codes.

The codes are defined once, in the C++ core (``cpp/include/optistrain/status.hpp``); this module
turns them into an :class:`enum.IntEnum` so that numpy comparisons such as
``field.status == Status.ok`` work.

=====  =============  ==================================================================
code   name           meaning
=====  =============  ==================================================================
0      ok             matched; sub-pixel fit converged inside its window
1      low_texture    reference block (near-)constant: CSM undefined
2      search_edge    best integer match on the edge of the search window (true peak may be outside)
3      fit_failed     Gaussian fit diverged or left its window; the 3-point estimate was kept
4      replaced       anomalous vector replaced by its neighbours' value
5      outside        block leaves the image, or its centre is outside the region of interest
6      low_score      peak CSM below ``min_score``: no reliable match
7      refine_failed  IC-GN refinement diverged, left the image or lost texture; CSM estimate kept
=====  =============  ==================================================================

Only ``ok`` and ``replaced`` points are *valid*.
"""

from __future__ import annotations

import enum

import numpy as np

from ..native import core

Status = enum.IntEnum("Status", {name: int(v) for name, v in core.Status.__members__.items()})
Status.__doc__ = __doc__

VALID_CODES = (int(Status.ok), int(Status.replaced))


def is_valid(status: np.ndarray) -> np.ndarray:
    """Boolean mask of the points whose status is ``ok`` or ``replaced``."""
    return np.isin(status, VALID_CODES)
