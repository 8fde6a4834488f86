"""The results file of a tracking run: one HDF5 file, appended and flushed frame by frame, that
survives an interrupted run and lets it resume. The layout is documented in
``docs/results_file.md``; :data:`FORMAT_VERSION` changes whenever it does."""

from __future__ import annotations

import datetime
import json
import os

import h5py
import numpy as np

from ..data.track_result import Track

FORMAT = "optistrain.track"
FORMAT_VERSION = 1
_PER_FRAME = ("u", "score", "status", "base", "updated", "frame_name", "timestamp")
_OPTIONAL_PER_FRAME = ("gradient",)  # only in refine="icgn" runs


def _per_frame(h5: h5py.File) -> tuple[str, ...]:
    """The per-frame datasets this file has."""
    return _PER_FRAME + tuple(name for name in _OPTIONAL_PER_FRAME if name in h5)


def exists(path) -> bool:
    """Whether a results file (or anything else) is at `path`."""
    return os.path.exists(os.fspath(path))


def _canonical(settings: dict) -> dict:
    """Settings as they read back from the file (JSON types)."""
    return json.loads(json.dumps(settings))


class Writer:
    """Appends frames to a results file; every frame is flushed before the next is computed."""

    def __init__(self, h5: h5py.File):
        self.h5 = h5
        self.frames = int(h5.attrs["frames"])

    @classmethod
    def create(cls, path, *, points, grid_shape, image_shape, active, settings: dict, scale, source: str,
               version: str, length: int | None, overwrite: bool = False, gradient: bool = False) -> Writer:
        """Start a new file at `path` (FileExistsError if one is there, unless `overwrite`); with
        `gradient`, a per-frame (T, n, 2, 2) displacement-gradient dataset too."""
        path = os.fspath(path)
        if os.path.exists(path) and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        h5 = h5py.File(path, "w" if overwrite else "x")
        n = len(points)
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
        h5.create_dataset("points", data=np.asarray(points, dtype=np.float64))
        h5.create_dataset("active", data=np.asarray(active, dtype=bool))
        h5.create_dataset("u", shape=(0, n, 2), maxshape=(None, n, 2), chunks=(1, n, 2), dtype=np.float64)
        h5.create_dataset("score", shape=(0, n), maxshape=(None, n), chunks=(1, n), dtype=np.float64)
        h5.create_dataset("status", shape=(0, n), maxshape=(None, n), chunks=(1, n), dtype=np.uint8)
        h5.create_dataset("base", shape=(0,), maxshape=(None,), chunks=(256,), dtype=np.int64)
        h5.create_dataset("updated", shape=(0,), maxshape=(None,), chunks=(256,), dtype=bool)
        h5.create_dataset("frame_name", shape=(0,), maxshape=(None,), chunks=(256,),
                          dtype=h5py.string_dtype())
        h5.create_dataset("timestamp", shape=(0,), maxshape=(None,), chunks=(256,), dtype=np.float64)
        if gradient:
            h5.create_dataset("gradient", shape=(0, n, 2, 2), maxshape=(None, n, 2, 2), chunks=(1, n, 2, 2),
                              dtype=np.float64)
            h5["gradient"].attrs["units"] = "1"
        for name, unit in (("points", "px"), ("u", "px"), ("score", "CSM"), ("timestamp", "s")):
            h5[name].attrs["units"] = unit
        a["frames"] = 0  # written last, after each frame's data: the count of complete frames
        h5.flush()
        return cls(h5)

    @classmethod
    def reopen(cls, path) -> Writer:
        """Open an existing file to append to it, dropping any incomplete last frame."""
        h5 = h5py.File(os.fspath(path), "r+")
        _check_format(h5, path)
        frames = int(h5.attrs["frames"])
        for name in _per_frame(h5):
            h5[name].resize(frames, axis=0)
        h5.attrs["complete"] = False
        h5.flush()
        return cls(h5)

    def append(self, u, score, status, base, updated, name: str, timestamp: float, gradient=None) -> None:
        """Write one frame and flush; the frame counts only once ``frames`` is updated (last)."""
        t = self.frames
        h5 = self.h5
        if ("gradient" in h5) != (gradient is not None):
            raise ValueError("gradient must be given exactly when the file has a gradient dataset")
        for key in _per_frame(h5):
            h5[key].resize(t + 1, axis=0)
        if gradient is not None:
            h5["gradient"][t] = gradient
        h5["u"][t] = u
        h5["score"][t] = score
        h5["status"][t] = status
        h5["base"][t] = base
        h5["updated"][t] = updated
        h5["frame_name"][t] = name
        h5["timestamp"][t] = timestamp
        h5.flush()
        h5.attrs["frames"] = t + 1
        h5.flush()
        self.frames = t + 1

    def track(self, complete: bool):
        """The Track held in the file so far."""
        return read_track(self.h5, complete)

    def finish(self, complete: bool) -> None:
        self.h5.attrs["complete"] = bool(complete)
        self.h5.flush()

    def close(self) -> None:
        if self.h5.id.valid:
            self.h5.close()


def _check_format(h5: h5py.File, path) -> None:
    if h5.attrs.get("format") != FORMAT:
        raise ValueError(f"{path} is not an optistrain tracking results file")
    version = int(h5.attrs["format_version"])
    if version > FORMAT_VERSION:
        raise ValueError(f"{path} has format version {version}; this optistrain reads up to {FORMAT_VERSION}")


def read_track(h5: h5py.File, complete: bool | None = None):
    """Read a :class:`~optistrain.Track` from an open results file, up to the last complete frame."""

    _check_format(h5, h5.filename)
    a = h5.attrs
    frames = min([int(a["frames"])] + [h5[name].shape[0] for name in _per_frame(h5)])
    scale = float(a["scale_mm_per_px"])
    names = [v.decode() if isinstance(v, bytes) else str(v) for v in h5["frame_name"][:frames]]
    return Track(points=h5["points"][...], u=h5["u"][:frames], score=h5["score"][:frames],
                 status=h5["status"][:frames], base=h5["base"][:frames], updated=h5["updated"][:frames].astype(bool),
                 names=names, timestamps=h5["timestamp"][:frames], grid_shape=tuple(int(v) for v in a["grid_shape"]),
                 image_shape=tuple(int(v) for v in a["image_shape"]), active=h5["active"][...].astype(bool),
                 settings=json.loads(a["settings"]), units=str(a["units"]),
                 scale=None if np.isnan(scale) else scale, version=str(a["library_version"]),
                 complete=bool(a["complete"]) if complete is None else complete,
                 gradient=h5["gradient"][:frames] if "gradient" in h5 else None)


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
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no results file at {path}")
    with h5py.File(path, "r") as h5:
        return read_track(h5)


# ---------------------------------------------------------------------------------------------
# Resume: the tracker's state after the last stored frame is a function of the stored results
# ---------------------------------------------------------------------------------------------


# Settings added after the first release of the format, with the value that runs stored before them
# were computed with: a stored run without the key is resumable when the key has this value now.
_ADDED_SETTINGS = {"prefilter": 0.0, "strategy": "full"}


def check_resumable(previous, settings: dict, source: str, length: int | None) -> None:
    """Raise ValueError unless the stored run can be continued with these settings and frames."""
    stored, wanted = _canonical({**_ADDED_SETTINGS, **previous.settings}), _canonical(settings)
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
    the displacement data are not touched.
    """
    with h5py.File(path, "r+") as h5:
        _check_format(h5, path)
        for name in ("strain", "gauges"):
            if name in h5:
                del h5[name]
        group = h5.create_group("strain")
        for key, value in strain_field.to_dict().items():
            if key in ("points", "grid_shape"):
                continue
            if isinstance(value, np.ndarray):
                group.create_dataset(key, data=value)
            else:
                group.attrs[key] = value
        if gauges:
            g = h5.create_group("gauges")
            g.attrs["units"] = gauge_units
            for key, value in gauges.items():
                g.create_dataset(key, data=np.atleast_1d(np.asarray(value, dtype=np.float64)))
                if gauge_valid and key in gauge_valid:
                    g.create_dataset(f"{key}_valid", data=np.atleast_1d(np.asarray(gauge_valid[key], dtype=bool)))
        h5.flush()


def read_derived(path) -> tuple[dict | None, dict | None]:
    """The ``strain`` and ``gauges`` groups of a results file as dicts of arrays (None if absent)."""
    with h5py.File(path, "r") as h5:
        _check_format(h5, path)
        out = []
        for name in ("strain", "gauges"):
            if name not in h5:
                out.append(None)
                continue
            group = h5[name]
            d = {k: group[k][()] for k in group}
            d.update({k: v for k, v in group.attrs.items()})
            out.append(d)
    return out[0], out[1]
