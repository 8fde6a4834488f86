"""The results file of a tracking run: one HDF5 file, written and flushed frame by frame, that
survives an interrupted run (a kill, a full disk) and lets it resume. The layout is documented in
``docs/results_file.md``; :data:`FORMAT_VERSION` changes whenever it does.

Crash safety, in order of the failures it answers:

* the file appears under its name only once its whole skeleton is on disk (it is created as
  ``NAME.part`` and renamed), so a kill during creation leaves no half-made file under `out`;
* the per-frame datasets are allocated for the whole sequence when the file is created (in blocks
  of :data:`GROW_FRAMES` frames when its length is unknown), after checking the free space, so a
  disk too small for the run is reported before the first frame and a frame's write overwrites
  space the file already has;
* each frame is flushed before the ``frames`` attribute counts it, and a failed write raises
  :class:`~optistrain.io.hdf5.ResultsWriteError` at once: the frames before it stay readable and
  resumable;
* every dataset carries an HDF5 Fletcher-32 checksum per chunk, and the reader checks the values
  (finite displacements, known status codes, base indices), so a damaged file is reported, naming
  the dataset and frame, instead of read. Files of format version 1 (no checksums) still load.
"""

from __future__ import annotations

import datetime
import errno
import json
import os
import re
import shutil

import h5py
import numpy as np

from ..data.status import Status
from ..data.track_result import Track
from .hdf5 import H5_ERRORS, ResultsFileError, ResultsWriteError, errno_of, hdf5_reason, open_file

FORMAT = "optistrain.track"
FORMAT_VERSION = 2
NAME_BYTES = 512        # frame names: fixed-length UTF-8, so a frame's write never grows the file
GROW_FRAMES = 64        # frames allocated at a time when the sequence length is unknown
FRAME0_ATTR = "frame0_sha256"
_PER_FRAME = ("u", "score", "status", "base", "updated", "frame_name", "timestamp")
_OPTIONAL_PER_FRAME = ("gradient",)  # only in refine="icgn" runs
_STATUS_CODES = np.array(sorted(int(s) for s in Status), dtype=np.uint8)


def _per_frame(h5: h5py.File) -> tuple[str, ...]:
    """The per-frame datasets this file has."""
    return _PER_FRAME + tuple(name for name in _OPTIONAL_PER_FRAME if name in h5)


def exists(path) -> bool:
    """Whether a results file (or anything else) is at `path`."""
    return os.path.exists(os.fspath(path))


def _canonical(settings: dict) -> dict:
    """Settings as they read back from the file (JSON types)."""
    return json.loads(json.dumps(settings))


def _row_layout(n: int, gradient: bool) -> dict:
    """Per-frame datasets: name -> (row shape, dtype, fill value, frames per chunk)."""
    layout = {"u": ((n, 2), np.float64, np.nan, 1), "score": ((n,), np.float64, np.nan, 1),
              "status": ((n,), np.uint8, 255, 1), "base": ((), np.int64, -1, 256), "updated": ((), bool, False, 256),
              "frame_name": ((), h5py.string_dtype("utf-8", NAME_BYTES), b"", 256),
              "timestamp": ((), np.float64, np.nan, 256)}
    if gradient:
        layout["gradient"] = ((n, 2, 2), np.float64, np.nan, 1)
    return layout


def _row_bytes(h5_or_layout) -> int:
    """Bytes one frame takes in the per-frame datasets (data plus the 4-byte chunk checksums)."""
    total = 0
    for shape, dtype, _, chunk in h5_or_layout.values():
        size = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        total += size + 4 // chunk
    return total


def _check_space(path: str, needed: int, what: str, advice: str = "free some space or choose another out (--out)") \
        -> None:
    """Raise ResultsWriteError (ENOSPC) unless the folder of `path` has `needed` bytes free."""
    folder = os.path.dirname(os.path.abspath(path))
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return  # not measurable here (a special file system): HDF5's own error will tell
    margin = 1 << 20
    if free < needed + margin:
        raise ResultsWriteError(f"{path}: not enough free space for {what}: it needs about "
                                f"{_mb(needed + margin)}, {folder} has {_mb(free)} free; {advice}", errno.ENOSPC, path)


def _reserve(path: str, nbytes: int, what: str, advice: str) -> None:
    """Give the file `nbytes` more bytes on disk past its end (``posix_fallocate``) before the HDF5
    library allocates space for `what`: HDF5 then writes into space the file has, and a disk
    that is full (or a file-size limit) fails here, cleanly, before HDF5 has recorded an end of
    file that is not on disk (which would leave the whole file unreadable: "truncated file").
    HDF5 trims the file to what it uses when it closes it."""
    fallocate = getattr(os, "posix_fallocate", None)  # not on macOS or Windows: HDF5's own error tells there
    if fallocate is None:
        return
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return
    try:
        fallocate(fd, os.fstat(fd).st_size, int(nbytes))
    except OSError as exc:
        if exc.errno in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
            return  # a file system without preallocation: HDF5's own error will tell
        raise ResultsWriteError(f"{path}: no room for {what}: {os.strerror(exc.errno)} (errno {exc.errno}); "
                                f"{advice}", exc.errno, path) from None
    finally:
        os.close(fd)


def _repair_end(path: str) -> None:
    """After a failed write: if HDF5 recorded an end of file beyond the bytes on disk (its
    allocation succeeded, the write did not), extend the file with a hole to that end, so that it
    opens again; the frames counted by ``frames`` were flushed before and read back intact."""
    try:
        h5py.File(path, "r").close()
        return
    except H5_ERRORS as exc:
        found = re.search(r"stored_eof = (\d+)", str(exc))
    if found and int(found.group(1)) > os.path.getsize(path):
        try:
            os.truncate(path, int(found.group(1)))
        except OSError:
            pass


def _mb(nbytes: int) -> str:
    return f"{nbytes / 1e6:.1f} MB"


def _early_allocation() -> h5py.h5p.PropDCID:
    """Dataset creation properties that allocate (and fill) every chunk when the dataset is created
    or extended: later writes of a frame overwrite that space instead of growing the file."""
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    return dcpl


def _fit_name(name: str) -> bytes:
    """A frame name as at most NAME_BYTES bytes of UTF-8 (cut at a character boundary)."""
    data = str(name).encode("utf-8")
    if len(data) <= NAME_BYTES:
        return data
    return data[:NAME_BYTES - 3].decode("utf-8", "ignore").encode("utf-8") + b"..."


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass


class Writer:
    """Appends frames to a results file; every frame is flushed before the next is computed.

    A failed write raises :class:`ResultsWriteError` (the frames before it are kept); the writer
    then only closes."""

    def __init__(self, h5: h5py.File, path, length: int | None = None):
        self.h5, self.path = h5, os.fspath(path)
        self.frames = int(h5.attrs["frames"])
        self.length = length
        self.failed = False

    @classmethod
    def create(cls, path, *, points, grid_shape, image_shape, active, settings: dict, scale, source: str,
               version: str, length: int | None, overwrite: bool = False, gradient: bool = False,
               attrs: dict | None = None) -> Writer:
        """Start a new file at `path` (FileExistsError if one is there, unless `overwrite`); with
        `gradient`, a per-frame (T, n, 2, 2) displacement-gradient dataset too. `attrs`: further
        root attributes (strings), e.g. the run configuration. The file is built as ``path.part``
        and renamed to `path` once complete."""
        path = os.fspath(path)
        if os.path.isdir(path):
            raise ResultsFileError(f"{path} is a folder; give the path of a results file (.h5)")
        if os.path.exists(path) and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        n = len(points)
        layout = _row_layout(n, gradient)
        rows = int(length) if length else GROW_FRAMES
        _check_space(path, rows * _row_bytes(layout) + 32 * n + 65536,
                     f"{rows} frames of {n} points" + ("" if length else " (the first block of an unknown length)"))
        partial = path + ".part"
        _remove(partial)  # left by a run killed while creating its file
        try:
            with h5py.File(partial, "w") as h5:
                a = h5.attrs
                a["format"] = FORMAT
                a["format_version"] = FORMAT_VERSION
                a["library_version"] = version
                a["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
                a["units"] = "px"
                a["scale_mm_per_px"] = np.nan if scale is None else float(scale)
                a["settings"] = json.dumps(settings, sort_keys=True)
                a["source"] = str(source)
                a["expected_frames"] = -1 if length is None else int(length)
                a["grid_shape"] = np.asarray(grid_shape, dtype=np.int64)
                a["image_shape"] = np.asarray(image_shape, dtype=np.int64)
                a["complete"] = False
                for key, value in (attrs or {}).items():
                    a[key] = value
                h5.create_dataset("points", data=np.asarray(points, dtype=np.float64), fletcher32=True)
                h5.create_dataset("active", data=np.asarray(active, dtype=bool), fletcher32=True)
                for name, (shape, dtype, fill, chunk) in layout.items():
                    h5.create_dataset(name, shape=(rows,) + shape, maxshape=(None,) + shape, chunks=(chunk,) + shape,
                                      dtype=dtype, fillvalue=fill, fletcher32=True, dcpl=_early_allocation())
                if gradient:
                    h5["gradient"].attrs["units"] = "1"
                for name, unit in (("points", "px"), ("u", "px"), ("score", "CSM"), ("timestamp", "s")):
                    h5[name].attrs["units"] = unit
                a["frames"] = 0  # the count of complete frames, written after each frame's data
        except H5_ERRORS as exc:
            _remove(partial)
            raise ResultsWriteError(f"{path}: cannot create the results file: {hdf5_reason(exc)}", errno_of(exc),
                                    path) from None
        except BaseException:
            _remove(partial)
            raise
        os.replace(partial, path)
        return cls(open_file(path, "r+"), path, length)

    @classmethod
    def reopen(cls, path, attrs: dict | None = None, length: int | None = None) -> Writer:
        """Open an existing file to append to it; rows at and above ``frames`` (an incomplete last
        frame, or allocated space) are overwritten by the next frames."""
        path = os.fspath(path)
        _reserve(path, 1 << 20, "reopening it", "free space on its disk and resume again")
        h5 = open_file(path, "r+")
        writer = cls(h5, path, length)
        try:
            _check_format(h5, path)
            h5.attrs["complete"] = False
            for key, value in (attrs or {}).items():
                h5.attrs[key] = value
            h5.flush()
        except ResultsFileError:
            writer.close()
            raise
        except H5_ERRORS as exc:
            raise writer._failed("reopening it", exc) from None
        return writer

    def _failed(self, what: str, exc: BaseException) -> ResultsWriteError:
        """The error of a failed write, with what the user keeps and can do."""
        self.failed = True
        number = errno_of(exc)
        advice = ("free space on its disk (or move the file) and continue the run with --resume (resume=True)"
                  if number == errno.ENOSPC else "continue the run with --resume (resume=True) once the cause is fixed")
        return ResultsWriteError(f"{self.path}: {what} failed: {hdf5_reason(exc)}; the run stops here and the "
                                 f"{self.frames} frames stored before are kept: {advice}", number, self.path)

    def _ensure_rows(self, rows: int) -> None:
        """Allocate the per-frame datasets up to `rows` frames (the whole known length at once, else
        GROW_FRAMES more), after checking the disk has room."""
        h5 = self.h5
        have = h5["u"].shape[0]
        if have >= rows:
            return
        target = self.length if self.length and rows <= self.length else rows + GROW_FRAMES - 1
        layout = {name: (h5[name].shape[1:], h5[name].dtype, None, h5[name].chunks[0]) for name in _per_frame(h5)}
        needed = (target - have) * _row_bytes(layout)
        advice = (f"the {self.frames} frames stored are kept: free space on its disk and continue the run with "
                  "--resume (resume=True)")
        _check_space(self.path, needed, f"{target - have} more frames", advice)
        h5.flush()
        _reserve(self.path, needed + needed // 8 + (1 << 20), f"{target - have} more frames", advice)
        for name in _per_frame(h5):
            h5[name].resize(target, axis=0)

    def append(self, u, score, status, base, updated, name: str, timestamp: float, gradient=None) -> None:
        """Write one frame and flush; the frame counts only once ``frames`` is updated (last)."""
        t = self.frames
        h5 = self.h5
        if ("gradient" in h5) != (gradient is not None):
            raise ValueError("gradient must be given exactly when the file has a gradient dataset")
        try:
            self._ensure_rows(t + 1)
            if gradient is not None:
                h5["gradient"][t] = gradient
            h5["u"][t] = u
            h5["score"][t] = score
            h5["status"][t] = status
            h5["base"][t] = base
            h5["updated"][t] = updated
            h5["frame_name"][t] = _fit_name(name)
            h5["timestamp"][t] = timestamp
            h5.flush()
            h5.attrs["frames"] = t + 1
            h5.flush()
        except ResultsWriteError:
            self.failed = True
            raise
        except H5_ERRORS as exc:
            raise self._failed(f"writing frame {t}", exc) from None
        self.frames = t + 1

    def track(self, complete: bool):
        """The Track held in the file so far."""
        return read_track(self.h5, complete, self.path)

    def finish(self, complete: bool) -> None:
        """Mark the run complete (or not); a complete run's datasets are cut to its frames."""
        try:
            if complete:
                for name in _per_frame(self.h5):
                    if self.h5[name].shape[0] > self.frames:
                        self.h5[name].resize(self.frames, axis=0)
            self.h5.attrs["complete"] = bool(complete)
            self.h5.flush()
        except H5_ERRORS as exc:
            raise self._failed("finishing the file", exc) from None

    def close(self) -> None:
        """Close the file. After a failed write, an error of the close itself is not raised again
        (the failure was reported; what HDF5 could not write is lost, the stored frames are not)."""
        if not self.h5.id.valid:
            return
        try:
            self.h5.close()
        except H5_ERRORS as exc:
            if not self.failed:
                self.failed = True
                _repair_end(self.path)
                raise self._failed("closing the file", exc) from None
        if self.failed:
            _repair_end(self.path)


def _check_format(h5: h5py.File, path) -> None:
    fmt = h5.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode("utf-8", "replace")
    if fmt != FORMAT:
        raise ResultsFileError(f"{path} is an HDF5 file but not an optistrain tracking results file (its 'format' "
                               f"attribute is {fmt!r}, not {FORMAT!r})")
    try:
        version = int(h5.attrs["format_version"])
    except (KeyError, TypeError, ValueError):
        raise ResultsFileError(f"{path}: the 'format_version' attribute is missing or not an integer") from None
    if version > FORMAT_VERSION:
        raise ResultsFileError(f"{path} has format version {version}; this optistrain reads up to {FORMAT_VERSION}")


def _read(h5: h5py.File, path, name: str, frames: int | None = None) -> np.ndarray:
    """Dataset `name` (its first `frames` rows), or ResultsFileError naming the damaged frame."""
    if name not in h5:
        raise ResultsFileError(f"{path} has no dataset {name!r}: not a complete optistrain results file")
    dataset = h5[name]
    try:
        return dataset[...] if frames is None else dataset[:frames]
    except H5_ERRORS as exc:
        reason = hdf5_reason(exc)
    where = ""
    if frames is not None:  # find the first damaged frame (its chunk fails its checksum)
        for t in range(frames):
            try:
                dataset[t]
            except H5_ERRORS:
                where = f" at frame {t} (frames before it read back intact)"
                break
    raise ResultsFileError(f"{path}: dataset {name!r} is damaged{where}: {reason}; the file is corrupted "
                           "(a checksum mismatch means its bytes changed after they were written)")


def _first(mask: np.ndarray) -> tuple:
    return tuple(int(v) for v in np.argwhere(mask)[0])


def _check_values(path, frames: int, points, u, status, base, gradient) -> None:
    """Values no results file holds: the file was damaged after it was written (files of format
    version 1 have no checksums; these checks find what would otherwise be read as data)."""
    n = len(points)
    if points.ndim != 2 or points.shape[1] != 2 or not np.isfinite(points).all():
        raise ResultsFileError(f"{path}: dataset 'points' is damaged (it must be finite (n, 2) positions)")
    for name, values, shape in (("u", u, (frames, n, 2)), ("status", status, (frames, n)), ("base", base, (frames,))):
        if values.shape != shape:
            raise ResultsFileError(f"{path}: dataset {name!r} has shape {values.shape}, expected {shape} for "
                                   f"{frames} frames of {n} points: the file is damaged")
    bad = ~np.isfinite(u)
    if bad.any():
        t, i, _ = _first(bad)
        raise ResultsFileError(f"{path}: dataset 'u' holds a NaN or infinite displacement at frame {t}, point {i} "
                               "(a results file never does): the file is damaged")
    bad = ~np.isin(status, _STATUS_CODES)
    if bad.any():
        t, i = _first(bad)
        raise ResultsFileError(f"{path}: dataset 'status' holds code {int(status[t, i])} at frame {t}, point {i}, "
                               f"not an optistrain status ({_STATUS_CODES.min()}..{_STATUS_CODES.max()}): the file is "
                               "damaged")
    bad = (base < 0) | (base > np.arange(frames))
    if bad.any():
        t = int(np.flatnonzero(bad)[0])
        raise ResultsFileError(f"{path}: dataset 'base' says frame {t} was matched against frame {int(base[t])} "
                               "(a base is an earlier frame): the file is damaged")
    if gradient is not None and not np.isfinite(gradient).all():
        t, i = _first(~np.isfinite(gradient).all(axis=(2, 3)))
        raise ResultsFileError(f"{path}: dataset 'gradient' holds a NaN or infinite value at frame {t}, point {i}: "
                               "the file is damaged")


def _attr(h5: h5py.File, path, name: str):
    try:
        return h5.attrs[name]
    except KeyError:
        raise ResultsFileError(f"{path} has no {name!r} attribute: not a complete optistrain results file") from None


def read_track(h5: h5py.File, complete: bool | None = None, path=None):
    """Read a :class:`~optistrain.Track` from an open results file, up to the last complete frame.

    Raises ResultsFileError naming the dataset (and frame) for a damaged file."""
    path = h5.filename if path is None else os.fspath(path)
    _check_format(h5, path)
    a = h5.attrs
    try:
        frames = min([int(_attr(h5, path, "frames"))] + [h5[name].shape[0] for name in _per_frame(h5) if name in h5])
        scale = float(_attr(h5, path, "scale_mm_per_px"))
        settings = json.loads(_attr(h5, path, "settings"))
        grid_shape = tuple(int(v) for v in _attr(h5, path, "grid_shape"))
        image_shape = tuple(int(v) for v in _attr(h5, path, "image_shape"))
    except ResultsFileError:
        raise
    except (TypeError, ValueError) as exc:
        raise ResultsFileError(f"{path}: a root attribute is damaged ({exc})") from None
    frames = max(frames, 0)
    points = _read(h5, path, "points")
    u, status = _read(h5, path, "u", frames), _read(h5, path, "status", frames)
    base = _read(h5, path, "base", frames)
    gradient = _read(h5, path, "gradient", frames) if "gradient" in h5 else None
    _check_values(path, frames, points, u, status, base, gradient)
    names = [v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)
             for v in _read(h5, path, "frame_name", frames)]
    return Track(points=points, u=u, score=_read(h5, path, "score", frames), status=status, base=base,
                 updated=_read(h5, path, "updated", frames).astype(bool), names=names,
                 timestamps=_read(h5, path, "timestamp", frames), grid_shape=grid_shape, image_shape=image_shape,
                 active=_read(h5, path, "active").astype(bool), settings=settings, units=str(a.get("units", "px")),
                 scale=None if np.isnan(scale) else scale, version=str(a.get("library_version", "")),
                 complete=bool(a.get("complete", False)) if complete is None else complete, gradient=gradient)


def load(path):
    """Read a results file written by ``optistrain.track(..., out=path)``.

    A file left by a killed run opens too: it holds every frame up to the last complete one
    (``Track.complete`` is then False).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Track
        The same object :func:`optistrain.track` returns.

    Raises
    ------
    FileNotFoundError
        No file at `path`.
    optistrain.io.hdf5.ResultsFileError
        (a ValueError) The file is not an optistrain results file, or is damaged: a dataset whose
        checksum fails, or a value no results file holds (the message names the dataset and frame).
    """
    path = os.fspath(path)
    with open_file(path, "r") as h5:
        return read_track(h5, path=path)


def read_attr(path, name: str):
    """A root attribute of a results file (None if absent)."""
    with open_file(path, "r") as h5:
        return h5.attrs.get(name)


# ---------------------------------------------------------------------------------------------
# Resume: the tracker's state after the last stored frame is a function of the stored results
# ---------------------------------------------------------------------------------------------


# Settings added after the first release of the format, with the value that runs stored before them
# were computed with: a stored run without the key is resumable when the key has this value now.
_ADDED_SETTINGS = {"prefilter": 0.0, "strategy": "full"}
# The same for settings stored only where they apply (icgn_start: with IC-GN, or in the CSM mode
# with image-shift steps; refine_retry: with IC-GN).
_ADDED_WHERE_STORED = {"icgn_start": "search", "refine_retry": False}


def check_resumable(previous, settings: dict, source: str, length: int | None) -> None:
    """Raise ValueError unless the stored run can be continued with these settings and frames."""
    added = {**_ADDED_SETTINGS, **{k: v for k, v in _ADDED_WHERE_STORED.items() if k in settings}}
    stored, wanted = _canonical({**added, **previous.settings}), _canonical(settings)
    wanted["threads_note"] = stored.get("threads_note")
    diff = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
    if diff:
        detail = ", ".join(f"{k}: stored {stored.get(k)!r}, now {wanted.get(k)!r}" for k in diff)
        raise ValueError(f"cannot resume: settings differ from the stored run ({detail})")
    if length is not None and length < len(previous):
        raise ValueError(f"cannot resume: the sequence has {length} frames, the stored run already {len(previous)}")


def resume_base(previous) -> int:
    """Index of the base image for the frame after the last stored one."""
    last = len(previous) - 1
    return last if bool(previous.updated[last]) else int(previous.base[last])


# --------------------------------------------------------------------------- derived results


def write_derived(path, strain_field, gauges: dict | None = None, gauge_valid: dict | None = None,
                  gauge_units: str = "1") -> None:
    """Store a strain field and gauge readings beside the displacements of a results file.

    Group ``strain``: one (T, n) dataset per component of :meth:`StrainField.to_dict` (dimensionless;
    ``grad`` is (T, n, 2, 2)), with ``window``, ``method``, ``measure`` and ``units`` (of the
    positions the gradient was taken in) as attributes. Group ``gauges``: one (T,) dataset per gauge
    (relative elongation, dimensionless) and ``<name>_valid``. Both groups are replaced if present;
    the displacement data are not touched. The free space is checked first; a failed write raises
    ResultsWriteError (the frames stay readable).
    """
    path = os.fspath(path)
    arrays = {k: v for k, v in strain_field.to_dict().items() if isinstance(v, np.ndarray)
              and k not in ("points", "grid_shape")}
    needed = sum(v.nbytes for v in arrays.values()) + sum(np.asarray(v).nbytes * 2 for v in (gauges or {}).values())
    _check_space(path, needed, "the strain and gauge results",
                 "the tracked frames are all stored (report and export compute strain from them); to store the strain "
                 "too, free space and repeat with --resume")
    _reserve(path, needed + needed // 8 + (1 << 20), "the strain and gauge results",
             "the tracked frames are all stored; free space and repeat with --resume")
    with open_file(path, "r+") as h5:
        _check_format(h5, path)
        try:
            for name in ("strain", "gauges"):
                if name in h5:
                    del h5[name]
            group = h5.create_group("strain")
            for key, value in strain_field.to_dict().items():
                if key in ("points", "grid_shape"):
                    continue
                if isinstance(value, np.ndarray):
                    group.create_dataset(key, data=value, fletcher32=value.size > 0)
                else:
                    group.attrs[key] = value
            if gauges:
                g = h5.create_group("gauges")
                g.attrs["units"] = gauge_units
                for key, value in gauges.items():
                    g.create_dataset(key, data=np.atleast_1d(np.asarray(value, dtype=np.float64)), fletcher32=True)
                    if gauge_valid and key in gauge_valid:
                        g.create_dataset(f"{key}_valid", data=np.atleast_1d(np.asarray(gauge_valid[key], dtype=bool)),
                                         fletcher32=True)
            h5.flush()
        except H5_ERRORS as exc:
            raise ResultsWriteError(f"{path}: storing the strain and gauge results failed: {hdf5_reason(exc)}; the "
                                    "tracked frames are kept (optistrain report/export recompute strain from them)",
                                    errno_of(exc), path) from None


def read_derived(path) -> tuple[dict | None, dict | None]:
    """The ``strain`` and ``gauges`` groups of a results file as dicts of arrays (None if absent)."""
    with open_file(path, "r") as h5:
        _check_format(h5, path)
        out = []
        for name in ("strain", "gauges"):
            if name not in h5:
                out.append(None)
                continue
            group = h5[name]
            d = {k: _read(h5, path, f"{name}/{k}") for k in group}
            d.update({k: v for k, v in group.attrs.items()})
            out.append(d)
    return out[0], out[1]
