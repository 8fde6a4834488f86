"""Recovery of the points IC-GN refused in a frame (``refine_retry``), with :func:`~optistrain.match`'s code.

After a frame's first pass and its re-search, a point that is still refused -- ``refine_failed``
(IC-GN diverged from the CSM estimate), ``low_score`` or ``search_edge`` -- is tried again by
:func:`~optistrain.analysis.recovery.retry_from_neighbours`: IC-GN from the median of its valid
8-neighbours' displacement and gradient since the base, in rounds from the rim of a refused patch
inwards. Each try goes through the tracker's per-point seam (``Tracker.measure``) with
``PointRequest.only_start``, so it is measured where the first pass is (a cluster's tiles) and each
point's result depends on its own seed only: tiles give the local result bit for bit, and the
thread count changes nothing.

The try has :data:`RETRY_ITERATIONS` times the IC-GN iteration cap: on the muDIC tension frames,
of the 150 textured points the CSM mode keeps and IC-GN lost, 100 were first lost as
``refine_failed``, 66 of them stopped at the cap of 50 iterations with a ZNCC of 0.95-0.98
(quartiles). Those are mostly subsets straddling the specimen's edge with their centre on the
smooth background (a textured share of 0.24 against 0.96 for the converged points): the strip of
speckle leaves the affine warp nearly undetermined there, and IC-GN drifts steadily along it, often
to a result 0.5 px or more from the CSM's, so no cap recovers many of them soundly
(``bench/icgn_convergence.py``: a cap of 1000 in every pass keeps 35.5 % of the textured points,
not 35.1 %, the gained ones 1.6 px (median) from the CSM mode's). On DIC Challenge Sample 2 (dark,
noisy) the points recovered so are within 0.18 px of the truth (median; the others: 0.135 px). A pair does not get the
larger cap (Sintel alley_1: 5 more points at +0.015 px mean endpoint error). Nor does a sequence
get the pair's half-size try: on Sample 2's noisy frames, without the prefilter a pair chooses for
them, 16 px subsets recovered points at 0.19 px median and 0.43 px 90th-percentile error and
raised the worst frame's RMS error from 0.192 to 0.203 px, for 0.2 % more coverage on muDIC.

A try is accepted only as a point started from its prediction is
(:mod:`~optistrain.analysis.tracking.point_matching`): IC-GN converged with ZNCC >= ``min_zncc``,
and the CSM at the nearest integer displacement is a valid peak value (>= ``min_score``). The CSM
test keeps a featureless block (the background beside a specimen) from taking its neighbours'
motion. A recovered point is ``ok``, refined (its IC-GN gradient enters the total gradient), and
its score is that CSM value.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...data.status import Status
from ...native import struct_copy
from ..recovery import retry_from_neighbours
from .point_matching import PointRequest, PointResult

__all__ = ["RETRY_ITERATIONS", "retry_refused", "seam_attempt"]

# The retry's IC-GN iteration cap, in multiples of ``max_iterations`` (module docstring). Measured
# on muDIC (bench/track_defaults.py's run): 2x 0.350, 4x 0.351, 8x 0.352 textured valid; 1x 0.343.
RETRY_ITERATIONS = 4


def seam_attempt(measure: Callable, base_image, image, request: PointRequest, settings, refine):
    """An :data:`~optistrain.analysis.recovery.Attempt` through the per-point seam: the `todo`
    points of `request` tried from their seeds (``only_start``) with these match and IC-GN settings
    (their block: the subset side tried); accepted where the result is ``ok``; extra results
    ``score`` and ``refined``."""
    def attempt(todo: np.ndarray, seeds: np.ndarray):
        n = len(todo)
        idx = np.flatnonzero(todo)
        sub = PointRequest(np.ascontiguousarray(request.centres[idx]), None, None,
                           np.ascontiguousarray(seeds[idx, 2:6]).reshape(-1, 2, 2), frame_mask=request.frame_mask,
                           block=settings.block, normalize=request.normalize, roi=request.roi,
                           start=np.ascontiguousarray(seeds[idx, :2]), only_start=True)
        got = measure(base_image, image, sub, settings, refine)
        accepted = np.zeros(n, bool)
        accepted[idx] = got.status == int(Status.ok)
        params = np.zeros((n, 6))
        params[idx, :2], params[idx, 2:6] = got.d, got.gradient.reshape(-1, 4)
        zncc, score = np.zeros(n), np.zeros(n)
        zncc[idx], score[idx] = got.zncc, got.score
        return accepted, params, zncc, {"score": score, "refined": accepted.copy()}
    return attempt


def retry_refused(measure: Callable, base_image, image, request: PointRequest, result: PointResult, settings, refine,
                  grid_shape) -> int:
    """Recover the refused points of one frame's `result` in place (module docstring).

    Parameters
    ----------
    measure : callable
        The per-point seam, ``measure(base_image, image, request, settings, refine) -> PointResult``.
    request, result : PointRequest, PointResult
        The frame's request and its result after the re-search (IC-GN: `result.gradient` set).
    settings, refine : core.MatchSettings, core.RefineSettings
        The frame's structs (texture threshold set); not modified.
    grid_shape : (rows, cols)

    Returns
    -------
    int
        Points recovered.
    """
    patient = struct_copy(refine, max_iterations=RETRY_ITERATIONS * refine.max_iterations)
    attempt = seam_attempt(measure, base_image, image, request, settings, patient)
    return retry_from_neighbours(result.d, result.status, result.gradient, grid_shape, attempt,
                                 {"score": result.score, "refined": result.refined})
