"""Run configuration: every option of ``optistrain run`` declared once (DICe's habit).

:data:`OPTIONS` is the single table of configuration keys (type, default, allowed values,
description). The TOML validation, the command-line flags and their help, and every error message
come from it, so a key is spelled the same in a configuration file and on the command line
(``block = 32`` in TOML is ``--block 32``).

A configuration is resolved (defaults filled in, relative paths made absolute against the
configuration file's folder) and stored in the results file as JSON (root attribute
``run_config``), so that ``optistrain run RESULTS.h5`` repeats the run from it. :func:`run`
executes one; :func:`load_run` reads a finished run back with its calibration, strain field and
gauge readings, in millimetres when the calibration sets a scale.
"""

from __future__ import annotations

import difflib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, published as tomli
    import tomli as tomllib

import numpy as np

__all__ = ["OPTIONS", "GAUGE_KEYS", "ConfigError", "Option", "resolve", "read_config", "run", "load_run",
           "RunData", "to_toml"]

RUN_CONFIG_ATTR = "run_config"


class ConfigError(ValueError):
    """A configuration key with an unknown name, a wrong type or an impossible value."""


@dataclass(frozen=True)
class Option:
    """One configuration key.

    kind: "int", "float", "str", "path", "bool", "update" (policy name or int), "roi" (four
    numbers or a mask image path), "gauges" (array of tables, see :data:`GAUGE_KEYS`),
    "point" (two numbers).
    """

    key: str
    kind: str
    default: Any
    help: str
    choices: tuple | None = None
    minimum: float | None = None
    odd: bool = False
    required: bool = False

    def allowed(self) -> str:
        """What values are allowed, in words (used by help and error messages)."""
        words = {"int": "an integer", "float": "a number", "str": "a string", "path": "a path", "bool": "true or false",
                 "update": f"one of {', '.join(repr(c) for c in self.choices or ())} or an integer N (every N frames)",
                 "roi": "[x0, y0, x1, y1] (px, frame 0) or the path of a mask image (non-zero = inside)",
                 "gauges": "an array of tables ([[gauges]]), each with name, type and its geometry",
                 "point": "two numbers [x, y]"}[self.kind]
        if self.choices and self.kind not in ("update",):
            words = f"one of {', '.join(repr(c) for c in self.choices)}"
        if self.minimum is not None:
            words += f" >= {self.minimum:g}"
        if self.odd:
            words += ", odd"
        return words


# The single table of run options. Units: px in the frames, mm on the specimen plane.
OPTIONS: tuple[Option, ...] = (
    Option("images", "path", None, "frames of the test: a folder (natural order), a glob, a multi-page TIFF or a video",
           required=True),
    Option("pattern", "str", None, "glob of the frame files inside the images folder (e.g. '*.tif')"),
    Option("roi", "roi", None, "region of interest in frame 0: only blocks whose centre is inside are measured"),
    Option("block", "int", 32, "block side, px", minimum=3),
    Option("step", "int", None, "grid spacing, px (default: block / 2)", minimum=1),
    Option("search", "int", 4, "search half-width around each point's predicted position, px", minimum=0),
    Option("update", "update", "auto", "base-image policy", choices=("auto", "first", "previous", "displacement")),
    Option("max_displacement", "float", None,
           "displacement since the base that triggers an update (px, or mm with a calibration scale)", minimum=0),
    Option("smooth", "float", 0.5, "Gaussian smoothing of each displacement field, sigma in grid units (0: off)",
           minimum=0),
    Option("refine", "str", "none",
           "sub-pixel refinement after the CSM match: 'none' (the paper's method) or 'icgn' (inverse-compositional "
           "Gauss-Newton with a shape function; most accurate, and gives the pointwise strain of strain_method='shape')",
           choices=("none", "icgn")),
    Option("shape", "str", "affine", "IC-GN shape function (with refine = 'icgn')", choices=("affine", "quadratic")),
    Option("prefilter", "float", 0.0, "Gaussian blur of every frame before matching, sigma in px (0: off; 0.5-1.5 "
           "for very noisy images)", minimum=0),
    Option("calibration", "path", None, "calibration JSON written by 'optistrain calibrate' (undistortion and mm)"),
    Option("scale", "float", None, "mm per pixel when there is no calibration file (a known uniform scale)",
           minimum=0),
    Option("strain_window", "int", 5, "strain window: grid points per side of the local plane fit", minimum=3,
           odd=True),
    Option("strain_method", "str", "fit",
           "strain from a local plane fit of the displacements ('fit'), the paper's differences ('differences'), or "
           "each subset's IC-GN shape function ('shape', needs refine = 'icgn')", choices=("fit", "differences", "shape")),
    Option("strain_measure", "str", "small", "strain tensor shown in maps", choices=("small", "green", "log")),
    Option("fps", "float", None, "frame rate, frames per second (gives a time axis; videos carry their own)",
           minimum=0),
    Option("load", "path", None, "CSV of the testing machine's force: columns time (s) or frame, then force (N)"),
    Option("area", "float", None, "cross-section area of the specimen, mm^2 (stress = force / area)", minimum=0),
    Option("gauges", "gauges", [], "virtual gauges read from the displacement field"),
    Option("threads", "int", None, "OpenMP threads (default: all); results do not depend on it", minimum=1),
    Option("out", "path", "results.h5", "results file (HDF5) to write"),
)
OPTION = {o.key: o for o in OPTIONS}

# Keys of one [[gauges]] table; coordinates in the results' unit (mm with a calibration scale, else px).
GAUGE_KEYS: tuple[Option, ...] = (
    Option("name", "str", None, "gauge name (a column of the gauge CSV)", required=True),
    Option("type", "str", None, "gauge kind", choices=("extensometer", "strain_gauge"), required=True),
    Option("a", "point", None, "extensometer: first end point [x, y]"),
    Option("b", "point", None, "extensometer: second end point [x, y]"),
    Option("line", "float", 0.0, "extensometer: knife-edge line length at each end (0: points)", minimum=0),
    Option("center", "point", None, "strain gauge: centre [x, y]"),
    Option("length", "float", None, "strain gauge: length along its direction", minimum=0),
    Option("width", "float", 0.0, "strain gauge: width across its direction", minimum=0),
    Option("angle_deg", "float", 0.0, "strain gauge: direction, degrees from +x towards +y"),
    Option("window", "int", 5, "grid points per side of the surface fit that interpolates u at the gauge", minimum=3,
           odd=True),
    Option("fit", "str", "plane", "surface fitted over the window: 'plane' (least noise; exact for uniform strain) or "
           "'quadratic' (also exact where the strain varies, e.g. a neck or a hole; ~2x the noise)",
           choices=("plane", "quadratic")),
)
GAUGE_KEY = {o.key: o for o in GAUGE_KEYS}
_GAUGE_NEEDS = {"extensometer": ("a", "b"), "strain_gauge": ("center", "length")}
_GAUGE_COMMON = ("name", "type", "window", "fit")  # keys every gauge kind takes
_GAUGE_ONLY = {"extensometer": ("a", "b", "line"), "strain_gauge": ("center", "length", "width", "angle_deg")}


def _unknown(key: str, allowed, where: str) -> ConfigError:
    close = difflib.get_close_matches(key, list(allowed), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(f"unknown key {key!r}{where}{hint}; allowed keys: {', '.join(allowed)}")


def _check(opt: Option, value, where: str = ""):
    """Value of `opt` converted to its canonical type, or ConfigError naming the key."""
    name = f"{where}{opt.key}"

    def bad(detail: str = "") -> ConfigError:
        return ConfigError(f"{name} must be {opt.allowed()}{detail}, got {value!r}")

    if value is None:
        if opt.required:
            raise ConfigError(f"{name} is required: {opt.help}")
        return None
    kind = opt.kind
    if kind == "update":
        if isinstance(value, str) and value.isdigit():
            value = int(value)
        if isinstance(value, bool):
            raise bad()
        if isinstance(value, int):
            if value < 1:
                raise bad()
            return value
        if value not in opt.choices:
            raise bad()
        return value
    if kind == "roi":
        if isinstance(value, str):
            return str(value)
        if isinstance(value, (list, tuple)) and len(value) == 4 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
            x0, y0, x1, y1 = (float(v) for v in value)
            if not (x1 > x0 and y1 > y0):
                raise bad(" with x1 > x0 and y1 > y0")
            return [x0, y0, x1, y1]
        raise bad()
    if kind == "point":
        if (isinstance(value, (list, tuple)) and len(value) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            return [float(v) for v in value]
        raise bad()
    if kind == "gauges":
        if not isinstance(value, (list, tuple)):
            raise bad()
        return [_check_gauge(g, k) for k, g in enumerate(value)]
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad()
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad()
    elif kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise bad()
        value = float(value)
    elif kind in ("str", "path"):
        if not isinstance(value, str) or not value:
            raise bad()
    if opt.choices and value not in opt.choices:
        raise bad()
    if opt.minimum is not None and value < opt.minimum:
        raise bad()
    if opt.odd and value % 2 == 0:
        raise bad()
    return value


def _check_gauge(g, k: int) -> dict:
    where = f"gauges[{k}]."
    if not isinstance(g, dict):
        raise ConfigError(f"gauges[{k}] must be a table with keys {', '.join(GAUGE_KEY)}, got {g!r}")
    for key in g:
        if key not in GAUGE_KEY:
            raise _unknown(key, GAUGE_KEY, f" in gauges[{k}]")
    out = {o.key: _check(o, g.get(o.key, o.default), where) for o in GAUGE_KEYS}
    kind = out["type"]
    for key in _GAUGE_NEEDS[kind]:
        if out[key] is None:
            raise ConfigError(f"{where}{key} is required for a {kind}: {GAUGE_KEY[key].help}")
    foreign = [key for key in g if key in GAUGE_KEY and key not in _GAUGE_COMMON and key not in _GAUGE_ONLY[kind]]
    if foreign:
        raise ConfigError(f"{where}{foreign[0]} does not apply to a {kind} (its keys: "
                          f"{', '.join(_GAUGE_COMMON[:2] + _GAUGE_ONLY[kind] + _GAUGE_COMMON[2:])})")
    if kind == "extensometer" and out["a"] == out["b"]:
        raise ConfigError(f"{where}a and b must differ, got {out['a']!r} twice")
    if kind == "strain_gauge" and not out["length"] > 0:
        raise ConfigError(f"{where}length must be > 0, got {out['length']!r}")
    return {key: value for key, value in out.items() if key in _GAUGE_COMMON + _GAUGE_ONLY[kind]}


def resolve(values: dict, base: str | os.PathLike | None = None) -> dict:
    """A validated, complete configuration: every key of :data:`OPTIONS`, defaults filled in, paths
    made absolute against `base` (the configuration file's folder; default: the working folder).

    Raises ConfigError (a ValueError) naming the key for an unknown key, a wrong type or an
    impossible value.
    """
    if not isinstance(values, dict):
        raise ConfigError(f"a configuration must be a table of keys, got {type(values).__name__}")
    for key in values:
        if key not in OPTION:
            raise _unknown(key, OPTION, "")
    cfg = {o.key: _check(o, values.get(o.key, o.default)) for o in OPTIONS}
    names = [g["name"] for g in cfg["gauges"]]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"gauges: names must be unique, {dup[0]!r} appears more than once")
    if any("," in n for n in names):
        raise ConfigError("gauges: a name must not contain a comma")
    if cfg["update"] == "displacement" and cfg["max_displacement"] is None:
        raise ConfigError("update = 'displacement' needs max_displacement")
    if cfg["strain_method"] == "shape" and cfg["refine"] != "icgn":
        raise ConfigError("strain_method = 'shape' needs refine = 'icgn' (the IC-GN shape functions)")
    if cfg["shape"] != "affine" and cfg["refine"] != "icgn":
        raise ConfigError("shape only applies with refine = 'icgn'")
    if cfg["calibration"] is not None and cfg["scale"] is not None:
        raise ConfigError("give either calibration or scale, not both")
    if cfg["load"] is not None and cfg["area"] is None:
        raise ConfigError("load needs area (the cross-section, mm^2) to compute stress")
    if cfg["block"] is not None and cfg["step"] is not None and cfg["step"] > cfg["block"] * 4:
        raise ConfigError(f"step must be at most 4 x block ({4 * cfg['block']}), got {cfg['step']}")
    root = Path(base) if base is not None else Path.cwd()
    for o in OPTIONS:
        if o.kind == "path" and cfg[o.key] is not None:
            cfg[o.key] = str((root / os.path.expanduser(cfg[o.key])).resolve())
    if isinstance(cfg["roi"], str):
        cfg["roi"] = str((root / os.path.expanduser(cfg["roi"])).resolve())
    return cfg


def read_config(path) -> dict:
    """Read and resolve a TOML configuration file, or the configuration stored in a results file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"no such configuration file: {path}")
    if p.suffix.lower() in (".h5", ".hdf5"):
        stored = stored_config(p)
        if stored is None:
            raise ConfigError(f"{path} holds no run configuration (it was not written by 'optistrain run')")
        return resolve(stored, p.parent)
    try:
        with open(p, "rb") as fh:
            values = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read {path}: {exc}") from exc
    try:
        return resolve(values, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def stored_config(path) -> dict | None:
    """The resolved configuration stored in a results file, or None."""
    import h5py

    with h5py.File(os.fspath(path), "r") as h5:
        text = h5.attrs.get(RUN_CONFIG_ATTR)
    return None if text is None else json.loads(text)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(cfg: dict) -> str:
    """A resolved configuration as TOML text (keys left at None are written as comments)."""
    lines = []
    for o in OPTIONS:
        if o.kind == "gauges":
            continue
        v = cfg.get(o.key)
        lines.append(f"# {o.key} = (default)  # {o.help}" if v is None else f"{o.key} = {_toml_value(v)}")
    for g in cfg.get("gauges", []):
        lines.append("")
        lines.append("[[gauges]]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in g.items())
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Running a configuration and reading a run back
# ---------------------------------------------------------------------------------------------

def _roi_mask(roi, shape: tuple[int, int]) -> np.ndarray | None:
    if roi is None:
        return None
    if isinstance(roi, str):
        from .frames import _read_image_file

        if not os.path.isfile(roi):
            raise ConfigError(f"roi: no such mask image: {roi}")
        img = _read_image_file(roi)
        if img is None:
            raise ConfigError(f"roi: cannot read {roi} as an image")
        img = np.asarray(img)
        if img.ndim == 3:
            img = img.max(axis=2)
        if img.shape != tuple(shape):
            raise ConfigError(f"roi: the mask {roi} has shape {img.shape}, the frames {tuple(shape)}")
        return img > 0
    x0, y0, x1, y1 = roi
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]]
    return (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)


def load_calibration(cfg: dict):
    """The run's Calibration (from the file, or a uniform scale), or None."""
    from .calibration import Calibration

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


def run(cfg: dict, *, resume: bool = False, overwrite: bool = False, progress: bool = True):
    """Track the frames of a resolved configuration into its results file (``cfg["out"]``) and
    store the configuration in it. Returns the :class:`~optistrain.Track` (pixels)."""
    import h5py

    from .frames import read_frames
    from .track import track

    images = cfg["images"]
    if not any(c in os.path.basename(images) for c in "*?[") and not os.path.exists(images):
        raise ConfigError(f"images: no such folder or file: {images}")
    source = read_frames(images, cfg["pattern"])
    if source.length() == 0:
        raise ConfigError(f"images: no image files in {images}"
                          + (f" matching {cfg['pattern']!r}" if cfg["pattern"] else ""))
    calibration = load_calibration(cfg)
    first = next(iter(source.iter_from(0)))[3]
    roi = _roi_mask(cfg["roi"], first.shape[:2])
    update = cfg["update"]
    out = Path(cfg["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists() and not resume and not overwrite:
        raise ConfigError(f"out: {out} exists; use --resume to continue it or --overwrite to replace it")
    if resume and out.exists():
        stored = stored_config(out)
        if stored is not None:
            stored = resolve(stored)  # keys added since it was written take their defaults
        if stored is not None and stored != cfg:
            diff = sorted(k for k in set(stored) | set(cfg) if stored.get(k) != cfg.get(k))
            raise ConfigError(f"cannot resume {out}: the configuration differs from the stored one in {', '.join(diff)}")
    result = track(source, block=cfg["block"], step=cfg["step"], search=cfg["search"], update=update,
                   max_displacement=cfg["max_displacement"], smooth=cfg["smooth"], roi=roi,
                   refine=None if cfg["refine"] == "none" else cfg["refine"], shape=cfg["shape"],
                   prefilter=cfg["prefilter"],
                   calibration=calibration, threads=cfg["threads"], out=str(out), resume=resume,
                   overwrite=overwrite and not resume, progress=progress)
    with h5py.File(out, "r+") as h5:
        h5.attrs[RUN_CONFIG_ATTR] = json.dumps(cfg, sort_keys=True)
    # Strain and gauge readings are stored beside the displacements (groups "strain", "gauges").
    from .results import write_derived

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
    from .gauges import Gauges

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
    from .gauges import extensometer, strain_gauge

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
    from .calibration import Calibration
    from .results import load
    from .strain import strain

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
