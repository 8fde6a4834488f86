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

import h5py
import numpy as np

from ..analysis.calibration import Calibration
from ..analysis.gauges import Gauges, extensometer, strain_gauge
from ..analysis.strain import strain
from ..analysis.tracking.sequence import track
from ..io.frames import read_frames
from ..io.grey import ImageReadError, read_image
from ..io.results_file import load, write_derived
from .run_config import RUN_CONFIG_ATTR, ConfigError, resolve, settings_of, stored_config

__all__ = ["RunData", "check_out", "gauge_set", "load_calibration", "load_run", "read_gauges", "read_load", "roi_mask",
           "run"]


def roi_mask(roi, shape: tuple[int, int]) -> np.ndarray | None:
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
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]]
    return (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)


def load_calibration(cfg: dict):
    """The run's Calibration (from the file, or a uniform scale), or None."""
    if cfg.get("calibration"):
        path = cfg["calibration"]
        if not os.path.isfile(path):
            raise ConfigError(f"calibration: no such file: {path}")
        try:
            return Calibration.load(path)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"calibration: cannot read {path} as an optistrain calibration ({exc})") from exc
    if cfg.get("scale"):
        return Calibration.from_scale(cfg["scale"])
    return None


def check_out(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to replace an existing results file unless resuming or overwriting (ConfigError)."""
    if out.exists() and not resume and not overwrite:
        raise ConfigError(f"out: {out} exists; use --resume to continue it or --overwrite to replace it")


def run(cfg: dict, *, resume: bool = False, overwrite: bool = False, progress: bool = True, client=None,
        tiles: int | None = None, threads: int | None = None, callback=None):
    """Track the frames of a resolved configuration into its results file (``cfg["out"]``) and
    store the configuration in it. Returns the :class:`~optistrain.Track` (pixels).

    `client` and `tiles` spread each frame's points over a Dask cluster (see
    :func:`optistrain.track`); `threads` overrides the configuration's thread count without
    changing the stored configuration (results do not depend on it); `callback` is track's."""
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
    out = Path(cfg["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    check_out(out, resume, overwrite)
    if resume and out.exists():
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
                   overwrite=overwrite and not resume, progress=progress, callback=callback, pattern=cfg["pattern"],
                   client=client, tiles=tiles)
    with h5py.File(out, "r+") as h5:
        h5.attrs[RUN_CONFIG_ATTR] = json.dumps(cfg, sort_keys=True)
    # Strain and gauge readings are stored beside the displacements (groups "strain", "gauges").
    data = load_run(out)
    write_derived(out, data.strain, data.gauges, data.gauge_valid)
    return result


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


def load_run(path) -> RunData:
    """Read a results file with the configuration stored by :func:`run` (or a bare tracking
    results file: then no gauges, px or the stored scale) and compute strain and gauges."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ConfigError(f"no such results file: {path}")
    try:
        tr = load(path)
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"cannot read {path} as an optistrain results file ({exc})") from exc
    stored = stored_config(path)
    cfg = resolve(stored) if stored is not None else resolve({"images": tr.settings.get("source", "?")})
    if stored is None:
        cfg["images"] = None
    cal = None
    cal_dict = tr.settings.get("calibration")
    if cal_dict:
        cal = Calibration.from_dict(cal_dict)
    elif tr.scale is not None and np.isfinite(tr.scale):
        cal = Calibration.from_scale(tr.scale)
    result = cal.to_mm(tr) if cal is not None and cal.units == "mm" else tr
    sf = strain(result, window=cfg["strain_window"], measure=cfg["strain_measure"], method=cfg["strain_method"])
    readings, valid = read_gauges(cfg, result)
    time = None
    if cfg.get("fps"):
        time = np.arange(len(tr)) / cfg["fps"]
    elif len(tr) and np.isfinite(tr.timestamps).all():
        time = np.asarray(tr.timestamps, dtype=np.float64)
    return RunData(path=path, cfg=cfg, track=tr, result=result, calibration=cal, strain=sf, gauges=readings,
                   gauge_valid=valid, time=time)


def read_load(path: str, frames: int, time: np.ndarray | None) -> np.ndarray:
    """Force (N) at each frame from a CSV of time (s) or frame vs force: a header naming the first
    column 'time...' or 'frame...' (default frame), interpolated linearly."""
    if not os.path.isfile(path):
        raise ConfigError(f"load: no such file: {path}")
    with open(path, encoding="utf-8") as fh:
        first = fh.readline()
    has_header = any(c.isalpha() for c in first)
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1 if has_header else 0, ndmin=2)
    except ValueError as exc:
        raise ConfigError(f"load: {path} is not a CSV of numbers ({exc})") from exc
    if data.shape[1] < 2 or len(data) < 2:
        raise ConfigError(f"load: {path} needs two columns (time or frame, force) and at least two rows")
    by_time = has_header and first.strip().lower().startswith("time")
    if by_time:
        if time is None:
            raise ConfigError("load: the load file is by time but the frames have no time (set fps)")
        x = time
    else:
        x = np.arange(frames, dtype=np.float64)
    order = np.argsort(data[:, 0])
    return np.interp(x, data[order, 0], data[order, 1])
