"""Matching and tracking on a Dask cluster (``distributed``), with the results of a local run bit
for bit.

What runs where
---------------
``track(frames, client=...)``
    The client predicts every point's search centre, splits the frame's points into tiles
    (contiguous blocks of points) and submits one task per tile; each worker matches its tile's
    points (CSM search, Gaussian fit, IC-GN) with
    :func:`~optistrain.analysis.tracking.point_matching.measure_points`, the very function a
    local run calls, on the whole frame. Everything that couples points stays on the client:
    outlier replacement, smoothing, filling lost points, the base-image decisions and the results
    file. Frames given as a path (folder, glob, TIFF stack) are read by the workers from storage
    all machines see (a task carries the path and the frame index, never the pixels), cached per
    worker (:mod:`.frame_cache`), and the next frame is read while the current one is matched;
    frames given in memory (arrays, iterators, videos) are read on the client and scattered once
    each. The brightness map and the base images' texture threshold need the pixels, so the
    workers compute them.
``match(ref, cur, client=...)``
    The CSM full search in tiles of the point grid; each task gets crops of the images covering
    its blocks and search windows (:mod:`.pair`). IC-GN likewise (:mod:`.pair_refine`): the client
    prepares the current image's B-spline coefficients once and each task gets crops of them and
    of the reference image, sampled at whole-image positions (points whose iterations leave their
    crop are refined again on the client). The rest of ``match`` runs on the client: prefilter,
    undistortion, brightness map, outliers and smoothing.
``run_many(configs, client)`` (:mod:`optistrain.app.run_many`)
    One task per run configuration.

Why the results are identical
-----------------------------
Every point is measured independently of the others by the same core code on the same pixels,
with the same plain settings (core structs are sent as their fields, :func:`~optistrain.native.struct_fields`,
and rebuilt on the worker with one OpenMP thread: results do not depend on the thread count).
The shared-cell full search (``core.match_grid``) subtracts one grey level from the images for
float precision; a tile is given the whole grid's (``grey_levels``), so a sub-grid gives the same
sums as the whole grid. A worker that dies is replaced and its tasks are run again (Dask), which
changes nothing, since a task depends only on its inputs.

``strategy="propagate"`` (waves of matches across the grid) cannot be split into independent
tiles; ``match`` refuses it with a client.
"""
