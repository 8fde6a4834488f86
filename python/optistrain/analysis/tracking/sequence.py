"""Lagrangian tracking through long sequences with base-image updates (method.md §6, the paper's
§3.3, eq. 7-9).

Each point of a block grid laid on frame 0 is followed through the sequence. Frame t is matched
against a *base* image (an earlier frame), with every point's search window centred on its
predicted position, so a small search range suffices for any total motion. When the base is
updated, blocks are re-extracted from the new base at the points' current positions, so the
accumulated error grows with the number of updates, not of frames.

Sub-pixel base positions ("carry the fraction")
-----------------------------------------------
The core matches blocks whose top-left pixel is an integer. On a base update each point's block is
taken at the integer block-lattice position C nearest to its current sub-pixel position P in the
new base, and the offset f = P - C (|f_x|, |f_y| <= 0.5 px) is remembered. The displacement d
measured for the block at C is moved to P to first order, d(P) = d(C) + grad(d) f, with grad(d)
(the displacement gradient *since the base*, with respect to base-image positions) estimated by
finite differences of d on the grid. No image is interpolated, so no interpolation bias enters.
Without the gradient term the error would be |grad(d)| |f| <= 0.5 px x (strain since the base);
with it what remains is second order plus the finite-difference noise (measured in
``bench/results/track.md``).
"""

from __future__ import annotations

import os

import time
from array import array
from collections.abc import Callable

import numpy as np

from ...data.field import Field
from ...data.track_result import Track
from ...io import results_file as results
from ...io.frames import FrameError, frame_digest, read_frames
from ...io.hdf5 import ResultsFileError, ResultsWriteError
from ...io.read_ahead import ReadAhead
from ...native import match_struct
from ...settings import SEARCH_TRACK, Settings, with_overrides
from ...settings.docs import options_section
from ...version import __version__
from ..grid import block_grid, inside_roi
from ..distributed.cluster_tracking import ClusterFrames
from ..distributed.tiles import check_tiles
from ..images import as_roi, prepare_frame
from ..masks import filled, mask_of, prepare_mask
from ..matching import resolved_geometry, settings_record
from ..refinement import refine_struct_for
from .base_update import policy_for
from .frame_buffers import FrameBuffers
from .tracker import Tracker, uses_csm_start

__all__ = ["TRACK_SECTIONS", "track", "track_settings"]

# Read the next frame in a background thread while this one is matched: True, False (in turn), or
# None: only where the matching leaves a core free (threads < cores). On this 2-core machine with
# both cores matching, the thread slowed a 24 Mpx frame by 25-35 % (`bench/bench_track.py
# --sections pipeline`, which compares them; the results are the same bit for bit).
READ_AHEAD: bool | None = None


def reads_ahead(threads: int | None) -> bool:
    """Whether a local run reads the next frame in a background thread (see READ_AHEAD)."""
    if READ_AHEAD is not None:
        return READ_AHEAD
    cores = os.cpu_count() or 1
    return (threads if threads is not None else cores) < cores

# The options track() takes: matching, refinement and tracking, and the thread count.
TRACK_SECTIONS = ("match", "refine", "track")
TRACK_EXTRA = ("threads",)


def track_settings(settings: Settings | None, overrides: dict, where: str = "track",
                   resumed: dict | None = None) -> Settings:
    """`settings` (default: ``Settings.default()``) with keyword overrides, validated for tracking.

    `resumed`: the settings stored in a results file being resumed. A resumed run must continue as
    it began, so ``refine = "auto"`` takes the stored run's mode (runs begun before ``track()``
    refined by default), and ``icgn_start`` and ``refine_retry``, unless given as keywords, the
    stored values (``"search"`` and False for runs stored before sequences had them)."""
    s = with_overrides(settings, overrides, TRACK_SECTIONS, where, TRACK_EXTRA)
    if resumed is not None:
        if s.refine.refine == "auto" and "refine" in resumed:
            s = s.replace(refine=resumed["refine"])
        if "icgn_start" not in overrides:
            s = s.replace(icgn_start=resumed.get("icgn_start", "search"))
        if "refine_retry" not in overrides:
            s = s.replace(refine_retry=resumed.get("refine_retry", False))
    if s.match.strategy != "full":
        raise ValueError('strategy="propagate" is for image pairs; tracking searches around each point\'s '
                         'prediction (strategy="full")')
    return s.for_entry("track")   # refine "auto": IC-GN; prefilter, smooth and shape as before issue 15


def run_record(s: Settings, shape: tuple[int, int], roi: bool, scale: float | None) -> dict:
    """The settings of a tracking run as stored in its results file (compared on resume)."""
    block, step, search = resolved_geometry(shape, s, SEARCH_TRACK)
    record = settings_record(s, block, step, search, s.match.min_std, roi)
    t = s.track
    update, every = ("every", t.update) if isinstance(t.update, int) else (t.update, t.every)
    record.update(update=update, every=every, max_displacement=t.max_displacement, min_quality=t.min_quality,
                  predict=t.predict, scale=scale, outlier_factor=s.match.outlier_factor,
                  outlier_floor=s.match.outlier_floor, median_threshold=s.match.median_threshold,
                  median_eps=s.match.median_eps, research=t.research)
    if t.research is not None:  # a file stored before the option existed resumes with research = None
        record["max_search"] = t.max_search
    if s.refine.refine == "icgn" or uses_csm_start(s):
        record["icgn_start"] = t.icgn_start
    if s.refine.refine == "icgn":
        record["refine_retry"] = s.refine.refine_retry
    return record


def _calibration_scale(calibration, shape, source) -> float:
    """Mean mm/px of a calibration's plane mapping at the image centre (or the origin if unknown)."""
    size = getattr(calibration, "image_size", None)
    if size is not None:
        centre = np.array([(size[0] - 1) / 2.0, (size[1] - 1) / 2.0])
    elif shape is not None:
        centre = np.array([(shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0])
    else:
        centre = np.zeros(2)
    p = calibration.to_plane(np.array([centre, centre + (1.0, 0.0), centre + (0.0, 1.0)]))
    return float(0.5 * (np.linalg.norm(p[1] - p[0]) + np.linalg.norm(p[2] - p[0])))


def track(frames, settings: Settings | None = None, *, roi=None, calibration=None, out=None, resume: bool = False,
          overwrite: bool = False, progress: bool = True, callback: Callable | None = None, pattern: str | None = None,
          file_attrs: dict | None = None, client=None, tiles: int | None = None, **options) -> Track:
    """Follow the points of a block grid on frame 0 through a sequence (Lagrangian tracking).

    Parameters
    ----------
    frames : str, Path, sequence of arrays, iterator or FrameSource
        A folder of images, a glob, a multi-page TIFF, a video, or in-memory frames (see
        :func:`optistrain.read_frames`). Only the current frame and the base image are held in memory.
        Frames that are numpy masked arrays are honoured (:mod:`optistrain.analysis.masks`): a
        point whose block holds masked pixels (in its base image, or in a frame at its matched
        position) is ``outside`` in that frame and follows its neighbours.
    settings : optistrain.Settings, optional
        All options at once (default ``Settings.default()``; ``Settings.paper()`` is the paper's
        method). Options given by name override it.
    roi : (H, W) bool ndarray, optional
        Region of interest in frame 0: only points whose centre is inside are matched; the others
        have status ``outside`` and follow their neighbours.
    calibration : optistrain.Calibration, optional
        Every frame is undistorted with it before matching (so `points` and `u` are undistorted
        pixels; ``calibration.to_mm(track)`` converts them). Its description is stored in the
        settings; when it has a plane scale and ``scale`` is not given, the mean mm/px at the image
        centre is used for ``max_displacement``.
    out : str or Path, optional
        HDF5 results file, written and flushed frame by frame (layout: ``docs/results_file.md``).
        An existing file is never replaced unless ``overwrite=True`` (FileExistsError otherwise).
    resume : bool
        With `out`: continue the run stored there (same frames and settings) from its last complete
        frame; the result is identical to an uninterrupted run. A missing file, or one left before
        its first frame was stored, starts a new run. Frame 0 must be the stored run's (its SHA-256
        is recorded in the file): other frames raise ValueError.
    overwrite : bool
        Replace an existing `out` file.
    progress : bool
        Show a tqdm progress bar (frames/s).
    callback : callable, optional
        ``callback(t, field)`` after each frame t is measured (and written), with the frame's
        :class:`~optistrain.Field` of total displacements; returning ``False`` stops the run
        (the result then has ``complete=False``).
    pattern : str, optional
        Glob pattern when `frames` is a folder.
    file_attrs : dict of str, optional
        Further root attributes of the results file, written when it is created (and on resume),
        e.g. the run configuration of ``optistrain run``: a killed run's file carries them too.
    client : distributed.Client, optional
        Measure each frame's points on this Dask cluster, in `tiles` contiguous blocks of points
        (:mod:`optistrain.analysis.distributed`): same results as without it, bit for bit, for
        every option (each point's matching is independent of the others; what couples them
        stays here). Frames given as a folder, glob or TIFF stack are read by the workers
        themselves (the path must be the same on every machine); other frames are read here and
        scattered once each (a masked array with its mask).
    tiles : int, optional
        Tiles per frame with `client` (default: 4 per worker thread).
    **options
        Any option of the ``match``, ``refine`` and ``track`` sections of the settings model, and
        ``threads`` (listed under Other Parameters). ``search`` is the half-width around each
        point's predicted position; ``normalize`` maps each frame's grey levels onto its base's;
        ``min_std`` defaults to 0.3 % of each base image's grey-level range.

    Returns
    -------
    Track
        Reference points, per-frame total displacement (pixels), score, status and base indices;
        with ``refine="icgn"`` also the total displacement gradient per frame.

    Raises
    ------
    optistrain.FrameError
        For a frame that cannot be read (or a truncated video) or that has another shape, naming
        it. Everything computed before it is already in `out`; the partial :class:`Track` is the
        exception's ``track`` attribute.
    FileExistsError
        If `out` exists and neither ``resume`` nor ``overwrite`` is set.
    optistrain.io.hdf5.ResultsWriteError
        (an OSError) Writing `out` failed (disk full, I/O error): the run stops at once; the frames
        stored before stay in the file and resume; the partial :class:`Track` is the exception's
        ``track`` attribute (None if the file cannot be read back).

    Notes
    -----
    Frame t is matched against a base image with each point's search window centred on its
    predicted position (``predict``). Points the search lost (``search_edge``, ``low_score``, ...)
    are searched again before they are given up (``research``, default ``"neighbours"``: around
    the displacement of their valid neighbours, then in wider windows up to ``max_search``; see
    :mod:`optistrain.analysis.tracking.research`); ``Track.timing["researched"]`` counts the points
    measured again (0 where nothing was lost). The base-update policies (``update``) are those of
    :mod:`optistrain.analysis.tracking.base_update`. With ``refine="icgn"`` each frame's CSM
    estimates (against the base, at the blocks' lattice positions there) seed an IC-GN refinement
    against the base image, before outlier replacement and smoothing; points whose refinement
    fails keep the CSM estimate and are ``refine_failed`` for that frame. With ``icgn_start =
    "prediction"`` (the default) a point refined in the previous frame against the same base skips
    the CSM search: IC-GN starts from its predicted sub-pixel displacement, and only where that
    fails (or leaves the search window) is the point searched as above; ``Track.timing["started"]``
    counts the points kept from their start. Points still refused after the re-search get a
    second IC-GN try from their valid neighbours' solution (``refine_retry``, as in
    :func:`~optistrain.match`; :mod:`optistrain.analysis.tracking.retry`), counted by
    ``Track.timing["recovered"]``. Each subset's shape is
    seeded with the previous frame's gradient since the same base (from the stored total
    gradients, so a resumed run is identical). After a base update the subsets are square in the
    new base again, at the points' current positions, so the strain since the base stays small
    and the match stays locked however large the total strain; the total gradient
    (``Track.gradient``) is composed across updates.
    """
    previous = _stored_run(out) if (resume and out is not None and not overwrite and results.exists(out)) else None
    s = track_settings(settings, options, resumed=None if previous is None else previous.settings)
    m, threads = s.match, s.run.threads
    check_tiles(tiles, client)
    if resume and out is None:
        raise ValueError("resume=True needs out= (the results file to continue)")
    if resume and overwrite:
        raise ValueError("resume and overwrite exclude each other: resume continues the stored run, overwrite "
                         "replaces it")
    if out is not None and not resume and not overwrite and results.exists(out):
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it or resume=True to continue it")
    source = read_frames(frames, pattern)
    original = source  # a cluster replaces `source` by references to frames the workers hold

    def digest(index: int, frame) -> str | None:
        """SHA-256 of frame `index` (stored at creation, compared on resume), from its pixels here."""
        if isinstance(frame, np.ndarray):
            return frame_digest(frame)
        return frame_digest(original.read(index)) if original.seekable else None
    length = source.length()

    buffers = None  # float32 buffers reused across frames (frame_buffers.py), made at the first frame

    def prepare(frame, what: str) -> tuple[np.ndarray, np.ndarray | None]:
        """The frame as the core matches it, and its masked pixels (None: none)."""
        nonlocal buffers
        mask = mask_of(frame)
        if mask is None and calibration is None and m.prefilter == 0:  # then float32 is all of prepare_frame
            if buffers is None:
                buffers = FrameBuffers(np.shape(frame))
            if buffers.accepts(frame):
                return buffers.converted(frame), None
        frame = filled(frame, what)
        return prepare_frame(frame, calibration, m.prefilter, what), prepare_mask(mask, calibration, m.prefilter)

    timing = new_timing()
    cluster = None
    if client is not None:  # frames become references to images the workers read or were sent
        cluster = ClusterFrames(client, frames, pattern, source, calibration, m.prefilter, tiles=tiles, timing=timing)
        source = cluster.source

        def prepare(frame, what: str):  # a frame read here is sent once; its mask stays here
            mask = mask_of(frame)
            return cluster.prepare(filled(frame, what), what), prepare_mask(mask, calibration, m.prefilter)

    if previous is not None and len(previous) == 0:
        previous = None  # killed before frame 0 was stored: start again, in its place
        overwrite = True
    scale = s.track.scale
    if calibration is not None and scale is None and getattr(calibration, "units", "px") == "mm":
        scale = _calibration_scale(calibration, previous.image_shape if previous is not None else None, source)
    clock = time.perf_counter()
    if previous is None:
        start = 0
        iterator = source.iter_from(0)
        first = next(iterator, None)
        if first is None:
            raise ValueError("the sequence has no frames")
        _, name0, stamp0, frame0 = first
        del first
        digest0 = digest(0, frame0)
        image0, mask0 = prepare(frame0, f"frame 0 ({name0})")
        shape = image0.shape
    else:
        start = len(previous)
        shape = tuple(previous.image_shape)
    block, step, search = resolved_geometry(shape, s, SEARCH_TRACK)
    record = run_record(s, shape, roi is not None, scale)
    if previous is not None:
        record["calibration"] = None if calibration is None else calibration.to_dict()
        results.check_resumable(previous, {k: v for k, v in record.items()}, source.description, length)
        base_index = results.resume_base(previous)
        base_image = digest0 = None
        if source.seekable:
            base_image = source.read(base_index)
            digest0 = digest(0, source.read(0))
            iterator = source.iter_from(start)
        else:
            iterator = source.iter_from(0)
            for index, name, stamp, frame in iterator:
                if index == 0:
                    digest0 = digest(0, frame)
                if index == base_index:
                    base_image = frame
                if index >= start - 1:
                    break
            if base_image is None:
                raise FrameError(start, f"frame {start}", "the sequence ends before the stored run's last frame")
        stored0 = results.read_attr(out, results.FRAME0_ATTR)
        if stored0 is not None and digest0 is not None and stored0 != digest0:
            raise ValueError(f"cannot resume {out}: frame 0 differs from the stored run's (SHA-256 {digest0[:12]}..., "
                             f"stored {str(stored0)[:12]}...): these are not the frames the run was started on")
        base_image, base_mask = prepare(base_image, f"frame {base_index} (base)")
        if base_image.shape != shape:
            raise FrameError(base_index, previous.names[base_index],
                             f"shape {base_image.shape} differs from the stored run's {shape}")
    read0 = time.perf_counter() - clock  # frame 0 (or the resumed run's base) read and prepared
    roi = as_roi(roi, shape)
    refining = s.refine.refine is not None
    core_settings = match_struct(m, block=block, search=search, min_std=0.0, threads=threads,
                                 shift_iterations=0 if refining else None)  # IC-GN supersedes the image shift
    points, grid_shape = block_grid(shape, block, step)
    active = np.ones(len(points), bool) if roi is None else inside_roi(points, roi).astype(bool)
    rsettings = refine_struct_for(s.refine, block, threads) if refining else None  # min_std: per base image
    tracker = Tracker(points, grid_shape, active, s, block, policy_for(s.track), 1.0 if scale is None else scale,
                      core_settings, roi, refine=rsettings, **({} if cluster is None else cluster.seams()))
    record["threads_note"] = "results do not depend on the thread count"
    record["calibration"] = None if calibration is None else calibration.to_dict()

    store = {"u": [], "score": [], "status": [], "base": [], "updated": [], "names": [], "timestamps": [],
             "gradient": []}
    writer = None
    keep = out is None  # with a results file, frames go to the file only: memory stays flat

    def build(complete: bool) -> Track:
        timing["researched"] = tracker.researched
        timing["started"] = tracker.started
        timing["recovered"] = tracker.recovered
        timing["read_wait"] = 0.0 if reader is None else reader.waited
        timing["frames"] = np.frombuffer(frame_seconds, dtype=np.float64).reshape(-1, len(FRAME_SPLIT)).copy()
        if writer is not None:
            result = writer.track(complete)
            result.timing = dict(timing)
            return result
        n = len(points)
        return Track(points=points, u=np.array(store["u"]).reshape(-1, n, 2),
                     score=np.array(store["score"], dtype=np.float64).reshape(-1, n),
                     status=np.array(store["status"], dtype=np.uint8).reshape(-1, n),
                     base=np.array(store["base"], dtype=np.int64), updated=np.array(store["updated"], dtype=bool),
                     names=list(store["names"]), timestamps=np.array(store["timestamps"], dtype=np.float64),
                     grid_shape=grid_shape, image_shape=tuple(shape), active=active, settings=record,
                     scale=scale, version=__version__, complete=complete, timing=dict(timing),
                     gradient=np.array(store["gradient"]).reshape(-1, n, 2, 2) if refining else None)

    def emit(t, name, stamp, u, score, status, base_index, updated, gradient, read_s):
        split = dict(tracker.seconds, read=read_s, write=0.0)
        for key in ("match", "refine", "post"):
            timing[key] += split[key]
        if keep:
            for key, value in (("u", u), ("score", score), ("status", status), ("base", base_index),
                               ("updated", updated), ("names", name), ("timestamps", stamp), ("gradient", gradient)):
                store[key].append(value)
        if writer is not None:
            clock = time.perf_counter()
            writer.append(u, score, status, base_index, updated, name, stamp, gradient)
            split["write"] = time.perf_counter() - clock
            timing["write"] += split["write"]
        frame_seconds.extend(split[key] for key in FRAME_SPLIT)
        if callback is not None:
            # copies: what the callback does to its field cannot reach the tracker's state
            f = Field(points=points, u=u.copy(), score=score.copy(), status=status.copy(), grid_shape=grid_shape,
                      settings=dict(record), gradient=None if gradient is None else gradient.copy())
            return callback(t, f) is not False
        return True

    if out is not None:
        clock = time.perf_counter()
        attrs = dict(file_attrs or {})
        if previous is None:
            if digest0 is not None:
                attrs[results.FRAME0_ATTR] = digest0
            writer = results.Writer.create(out, points=points, grid_shape=grid_shape, image_shape=shape,
                                           active=active, settings=record, scale=scale,
                                           source=source.description, version=__version__,
                                           length=length, overwrite=overwrite, gradient=refining, attrs=attrs)
        else:
            writer = results.Writer.reopen(out, attrs=attrs, length=length)
        timing["write"] += time.perf_counter() - clock

    def stored_so_far():
        """The frames in the file after a failed write (None if it cannot be read back)."""
        writer.close()
        try:
            return results.load(out)
        except (OSError, ValueError):
            return None

    frame_seconds = array("d")  # the per-frame split, FRAME_SPLIT values a frame (8 bytes each)

    def next_frame():
        """The next frame to match, prepared: (index, name, stamp, image, mask, seconds); None at the
        end. Runs in the read-ahead thread (locally) while the previous frame is matched."""
        clock = time.perf_counter()
        while True:
            item = next(iterator, None)
            if item is None:
                return None
            index, name, stamp, frame = item
            if index >= first_index:
                break
        if frame.shape != tuple(shape):
            raise FrameError(index, name, f"shape {frame.shape} differs from the sequence's {tuple(shape)}")
        image, mask = prepare(frame, f"frame {index} ({name})")
        return index, name, stamp, image, mask, time.perf_counter() - clock

    first_index = 1 if previous is None else start
    bar = reader = None
    try:
        from tqdm.auto import tqdm

        bar = tqdm(total=length, initial=start, unit="frame", disable=not progress, desc="track")
        # Locally the next frame is read and prepared while this one is matched (one frame ahead:
        # memory stays flat); a cluster's workers read ahead themselves (frame_cache.prefetch).
        reader = ReadAhead(next_frame, background=reads_ahead(threads) and cluster is None)
        timing["read"] += read0
        if previous is None:
            u, score, status, upd, grad = tracker.first_frame(image0, mask0)
            del image0, mask0, frame0  # the tracker holds frame 0 as its base
            keep_going = emit(0, name0, stamp0, u, score, status, 0, upd, grad, read0)
            bar.update(1)
            start = 1
        else:
            keep_going = True
            tracker.restore(previous, base_index, base_image, base_mask)
            del base_image, base_mask
        complete = True
        t = start
        if keep_going:
            while True:
                try:
                    item = reader.next()
                except FrameError as err:
                    err.track = build(False)
                    raise
                if item is None:
                    break
                index, name, stamp, image, mask, read_s = item
                timing["read"] += read_s
                base_index = tracker.state.base_index
                try:
                    u, score, status, upd, grad = tracker.step(index, image, mask)
                except FrameError as err:  # a frame a cluster worker could not read
                    err.track = build(False)
                    raise
                del item, image, mask  # the tracker holds what it keeps (a new base)
                bar.update(1)
                t = index + 1
                if not emit(index, name, stamp, u, score, status, base_index, upd, grad, read_s):
                    complete = length is not None and t >= length
                    break
        else:
            complete = length is not None and start >= length
        if t < 2 and complete:
            raise ValueError("the sequence has a single frame; tracking needs at least two")
        if writer is not None:
            writer.finish(complete)
        return build(complete)
    except ResultsWriteError as err:
        err.track = stored_so_far()
        raise
    finally:
        if reader is not None:
            reader.close()
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        if cluster is not None:
            cluster.close()


# The per-frame time split of Track.timing["frames"], in this column order.
FRAME_SPLIT = ("read", "match", "refine", "post", "write")


def new_timing() -> dict:
    """Track.timing before the first frame (its keys are documented on :class:`~optistrain.Track`)."""
    return {"read": 0.0, "read_wait": 0.0, "match": 0.0, "refine": 0.0, "post": 0.0, "write": 0.0, "researched": 0,
            "started": 0, "recovered": 0, "frames": np.zeros((0, len(FRAME_SPLIT)))}


def _stored_run(out) -> Track:
    """The run stored at `out`, for resuming it (ValueError naming the file if it cannot be)."""
    try:
        return results.load(out)
    except ResultsFileError as exc:
        raise ResultsFileError(f"cannot resume: {exc}; pass overwrite=True (--overwrite) to replace the file") \
            from None


track.__doc__ += options_section(TRACK_SECTIONS, TRACK_EXTRA)
