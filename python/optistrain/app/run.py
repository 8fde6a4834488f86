"""Running a resolved configuration (:mod:`optistrain.app.run_config`) and reading a finished run
back with its calibration, strain field and gauge readings, in millimetres when the calibration
sets a scale."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.calibration import Calibration, CalibrationError
from ..analysis.gauges import Gauges, extensometer, strain_gauge
from ..analysis.strain import strain
from ..analysis.tracking.sequence import track
from ..io.frames import Video, read_frames
from ..io.grey import ImageReadError, read_image
from ..io.hdf5 import ResultsFileError
from ..io.results_file import load, read_attr, write_derived
from ..settings import OPTION
from .run_config import RUN_CONFIG_ATTR, ConfigError, resolve, settings_of, stored_config

__all__ = ["RunData", "check_out", "gauge_set", "load_calibration", "load_run", "parse_load", "read_gauges",
           "read_load", "roi_mask", "run", "stored_frames"]


def roi_mask(roi, shape: tuple[int, int]) -> np.ndarray | None:
    """The region of interest of a configuration as a boolean image of `shape`: a mask image's
    non-zero pixels, or the pixels (x, y) with x0 <= x <= x1 and y0 <= y <= y1 of a rectangle."""
    if roi is None:
        return None
    if isinstance(roi, str):
        try:
            img = read_image(roi)
        except ImageReadError as exc:
            raise ConfigError(f"roi: {exc}") from None
        if img.shape != tuple(shape):
            raise ConfigError(f"roi: the mask {roi} has shape {img.shape}, the frames {tuple(shape)}")
        return img > 0
    x0, y0, x1, y1 = roi
    mask = np.zeros(shape, dtype=bool)  # set by slices: no coordinate grid of the whole frame
    c0, c1 = max(0, int(np.ceil(x0))), min(shape[1] - 1, int(np.floor(x1)))
    r0, r1 = max(0, int(np.ceil(y0))), min(shape[0] - 1, int(np.floor(y1)))
    if c1 >= c0 and r1 >= r0:
        mask[r0:r1 + 1, c0:c1 + 1] = True
    return mask


def load_calibration(cfg: dict):
    """The run's Calibration (from the file, or a uniform scale), or None."""
    if cfg.get("calibration"):
        path = cfg["calibration"]
        if not os.path.isfile(path):
            raise ConfigError(f"calibration: no such file: {path}")
        try:
            return Calibration.load(path)
        except CalibrationError as exc:
            raise ConfigError(f"calibration: {exc}") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"calibration: cannot read {path} as an optistrain calibration ({exc})") from exc
    if cfg.get("scale"):
        return Calibration.from_scale(cfg["scale"])
    return None


def check_out(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse what cannot be right about the results path before the first frame (ConfigError): a
    folder, an existing file without resume or overwrite, resume with overwrite."""
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other: --resume continues the run stored in the "
                          "results file, --overwrite replaces it; give one")
    if out.is_dir():
        raise ConfigError(f"out: {out} is a folder; give the path of a results file (e.g. {out / 'results.h5'})")
    if out.exists() and not resume and not overwrite:
        raise ConfigError(f"out: {out} exists; use --resume to continue it or --overwrite to replace it")


def run(cfg: dict, *, resume: bool = False, overwrite: bool = False, progress: bool = True, client=None,
        tiles: int | None = None, threads: int | None = None, callback=None):
    """Track the frames of a resolved configuration into its results file (``cfg["out"]``), which
    carries the configuration from its creation on (root attribute ``run_config``), then store the
    strain and gauge readings in it. Returns the :class:`~optistrain.Track` (pixels).

    Everything that can be checked before the first frame is: the images, the calibration file,
    the ROI, the load CSV, the output path (:func:`check_out`), and on resume the stored
    configuration. `client` and `tiles` spread each frame's points over a Dask cluster (see
    :func:`optistrain.track`); `threads` overrides the configuration's thread count without
    changing the stored configuration (results do not depend on it); `callback` is track's.
    """
    out = Path(cfg["out"])
    check_out(out, resume, overwrite)
    images = cfg["images"]
    if not any(c in os.path.basename(images) for c in "*?[") and not os.path.exists(images):
        raise ConfigError(f"images: no such folder or file: {images}")
    source = read_frames(images, cfg["pattern"])
    if source.length() == 0:
        raise ConfigError(f"images: no image files in {images}"
                          + (f" matching {cfg['pattern']!r}" if cfg["pattern"] else ""))
    calibration = load_calibration(cfg)
    first = next(iter(source.iter_from(0)))[3]
    roi = roi_mask(cfg["roi"], first.shape[:2])
    if cfg.get("load"):
        parse_load(cfg["load"], cfg.get("fps") is not None or isinstance(source, Video))
    out.parent.mkdir(parents=True, exist_ok=True)
    if resume and out.exists() and _resumable_frames(out) > 0:
        stored = stored_config(out)
        if stored is not None:
            stored = resolve(stored)  # keys added since it was written take their defaults
        # the thread count does not change results: a run may be resumed with another
        diff = [] if stored is None else sorted(k for k in set(stored) | set(cfg)
                                                if k != "threads" and stored.get(k) != cfg.get(k))
        if diff:
            raise ConfigError(f"cannot resume {out}: the configuration differs from the stored one in {', '.join(diff)}")
    settings = settings_of(cfg)
    if threads is not None:
        settings = settings.replace(threads=threads)
    # the path, not the source: cluster workers read the frames from it themselves
    result = track(images, settings, roi=roi, calibration=calibration, out=str(out), resume=resume,
                   overwrite=overwrite, progress=progress, callback=callback, pattern=cfg["pattern"],
                   client=client, tiles=tiles, file_attrs={RUN_CONFIG_ATTR: json.dumps(cfg, sort_keys=True)})
    # Strain and gauge readings are stored beside the displacements (groups "strain", "gauges").
    data = load_run(out)
    write_derived(out, data.strain, data.gauges, data.gauge_valid)
    return result


def _resumable_frames(out: Path) -> int:
    try:
        return stored_frames(out)
    except ResultsFileError as exc:
        raise ConfigError(f"cannot resume: {exc}; --overwrite replaces the file") from None


def stored_frames(path) -> int:
    """Complete frames in the results file at `path` (0 for a file left before its first frame)."""
    value = read_attr(path, "frames")
    return 0 if value is None else int(value)


@dataclass
class RunData:
    """A finished run read back: its configuration, tracking result (in mm when the calibration
    sets a scale, else px), calibration, strain field and gauge readings (dimensionless)."""

    path: str
    cfg: dict
    track: Any
    result: Any           # track, converted to mm when a scale is known
    calibration: Any
    strain: Any
    gauges: dict
    gauge_valid: dict
    time: np.ndarray | None   # (T,) seconds, or None

    @property
    def units(self) -> str:
        return str(getattr(self.result, "units", "px"))


def gauge_set(cfg: dict):
    """The configuration's gauges as an :class:`optistrain.Gauges`."""
    g = Gauges()
    for d in cfg.get("gauges", []):
        if d["type"] == "extensometer":
            g.add_extensometer(d["name"], d["a"], d["b"], line=d.get("line", 0.0), window=d.get("window", 5),
                               fit=d.get("fit", "plane"))
        else:
            g.add_strain_gauge(d["name"], d["center"], d["length"], d.get("width", 0.0),
                               math.radians(d.get("angle_deg", 0.0)), window=d.get("window", 5),
                               fit=d.get("fit", "plane"))
    return g


def read_gauges(cfg: dict, result) -> tuple[dict, dict]:
    """Readings (name -> (T,) dimensionless, 0 where invalid) and validity of the configured gauges."""
    readings, valid = {}, {}
    for d in cfg.get("gauges", []):
        try:
            if d["type"] == "extensometer":
                r, ok = extensometer(result, d["a"], d["b"], line=d.get("line", 0.0), window=d.get("window", 5),
                                     fit=d.get("fit", "plane"), return_valid=True)
            else:
                r, ok = strain_gauge(result, d["center"], d["length"], d.get("width", 0.0),
                                     math.radians(d.get("angle_deg", 0.0)), window=d.get("window", 5),
                                     fit=d.get("fit", "plane"), return_valid=True)
        except ValueError as exc:
            raise ConfigError(f"gauge {d['name']!r}: {exc} (coordinates are in {getattr(result, 'units', 'px')})") \
                from exc
        readings[d["name"]], valid[d["name"]] = np.atleast_1d(r), np.atleast_1d(ok)
    return readings, valid


def _config_of_bare_file(tr) -> dict:
    """The configuration of a results file written by ``optistrain.track`` (no ``run_config``): the
    settings it records that are options of the model, so a report shows the run's values."""
    given = {"images": "?"}
    for key, value in tr.settings.items():
        if key in OPTION and OPTION[key].kind not in ("roi", "path", "gauges") and key != "update":
            given[key] = value
    update = tr.settings.get("update")
    if update is not None:
        given["update"] = update
        if update == "every" and tr.settings.get("every") is not None:
            given["every"] = tr.settings["every"]
    try:
        cfg = resolve(given)
    except ConfigError:
        cfg = resolve({"images": "?"})  # settings of another optistrain version: show the defaults
    cfg["images"] = None
    return cfg


def load_run(path) -> RunData:
    """Read a results file with the configuration stored by :func:`run` (or a bare tracking
    results file: then no gauges, px or the stored scale) and compute strain and gauges.

    Raises ConfigError for a file that holds no complete frame (a run stopped before its first
    frame was stored), naming the file and how to continue it."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ConfigError(f"no such results file: {path}")
    tr = load(path)
    if len(tr) == 0:
        raise ConfigError(f"{path} holds no complete frame (its run stopped before the first frame was stored): "
                          f"continue it with 'optistrain run {path} --resume' or start again with --overwrite")
    stored = stored_config(path)
    cfg = resolve(stored) if stored is not None else _config_of_bare_file(tr)
    cal = None
    cal_dict = tr.settings.get("calibration")
    if cal_dict:
        cal = Calibration.from_dict(cal_dict)
    elif tr.scale is not None and np.isfinite(tr.scale):
        cal = Calibration.from_scale(tr.scale)
    result = cal.to_mm(tr) if cal is not None and cal.units == "mm" else tr
    sf = strain(result, window=cfg["strain_window"], measure=cfg["strain_measure"], method=cfg["strain_method"],
                support=cfg["strain_support"], threads=cfg["threads"])
    readings, valid = read_gauges(cfg, result)
    time = None
    if cfg.get("fps"):
        time = np.arange(len(tr)) / cfg["fps"]
    elif len(tr) and np.isfinite(tr.timestamps).all():
        time = np.asarray(tr.timestamps, dtype=np.float64)
    return RunData(path=path, cfg=cfg, track=tr, result=result, calibration=cal, strain=sf, gauges=readings,
                   gauge_valid=valid, time=time)


def parse_load(path: str, timed: bool = True) -> tuple[np.ndarray, bool]:
    """The force table of a load CSV, checked: (rows, 2) sorted by its first column, and whether
    that column is time (s; a header starting 'time') or frame (the default).

    Parameters
    ----------
    path : str
        CSV with two columns: time (s) or frame, then force (N); an optional header line.
    timed : bool
        Whether the frames have times (``fps`` set, or a video); a table by time needs them.

    Raises
    ------
    ConfigError
        Naming the file and what is wrong: missing, not numbers, fewer than two rows or two
        columns, a NaN or infinite value, a repeated time or frame, or by time without frame times.
    """
    if not os.path.isfile(path):
        raise ConfigError(f"load: no such file: {path}")
    try:
        with open(path, encoding="utf-8") as fh:
            first = fh.readline()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"load: cannot read {path} as a text CSV ({exc})") from None
    has_header = any(c.isalpha() for c in first)
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1 if has_header else 0, ndmin=2)
    except (ValueError, UnicodeDecodeError) as exc:
        detail = " ".join(str(exc).split())
        raise ConfigError(f"load: {path} is not a CSV of numbers ({detail})") from None
    if data.ndim != 2 or data.shape[1] < 2 or len(data) < 2:
        raise ConfigError(f"load: {path} needs two columns (time or frame, force) and at least two rows")
    if not np.isfinite(data[:, :2]).all():
        raise ConfigError(f"load: {path} holds a NaN or infinite value; every time/frame and force must be a number")
    by_time = has_header and first.strip().lower().startswith("time")
    if by_time and not timed:
        raise ConfigError(f"load: {path} is by time but the frames have no time (set fps)")
    order = np.argsort(data[:, 0], kind="stable")
    table = data[order, :2]
    if np.any(np.diff(table[:, 0]) == 0):
        raise ConfigError(f"load: {path} gives the same {'time' if by_time else 'frame'} twice")
    return table, by_time


def read_load(path: str, frames: int, time: np.ndarray | None) -> np.ndarray:
    """Force (N) at each frame from a CSV of time (s) or frame vs force (:func:`parse_load`),
    interpolated linearly."""
    table, by_time = parse_load(path, time is not None)
    x = time if by_time else np.arange(frames, dtype=np.float64)
    return np.interp(x, table[:, 0], table[:, 1])
