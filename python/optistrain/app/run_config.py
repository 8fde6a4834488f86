"""Run configurations (``optistrain run``): TOML files and command-line flags, both spelled with the
option names of the settings model (``block = 32`` in TOML is ``--block 32``).

Every key of a configuration is an option of :mod:`optistrain.settings` (all four sections), plus
``preset`` (``"default"`` or ``"paper"``: the base the other keys override) and the ``[[gauges]]``
tables of :data:`GAUGE_KEYS`. A configuration is *resolved*: the preset's values filled in, every
value validated, relative paths made absolute against the configuration file's folder. The
resolved configuration is stored in the results file as JSON (root attribute ``run_config``), so
``optistrain run RESULTS.h5`` repeats the run from it.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from ..io.hdf5 import open_file
from ..settings import OPTION, Option, Settings, SettingsError, unknown_key

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["GAUGE_KEY", "GAUGE_KEYS", "PRESETS", "RUN_CONFIG_ATTR", "ConfigError", "read_config", "resolve",
           "settings_of", "stored_config", "to_toml"]

RUN_CONFIG_ATTR = "run_config"
PRESETS = {"default": Settings.default, "paper": Settings.paper}


class ConfigError(SettingsError):
    """A configuration key with an unknown name, a wrong type or an impossible value."""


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


def _check_gauge(g, k: int) -> dict:
    where = f"gauges[{k}]."
    if not isinstance(g, dict):
        raise ConfigError(f"gauges[{k}] must be a table with keys {', '.join(GAUGE_KEY)}, got {g!r}")
    for key in g:
        if key not in GAUGE_KEY:
            raise ConfigError(str(unknown_key(key, GAUGE_KEY, f" in gauges[{k}]")))
    out = {o.key: o.check(g.get(o.key, o.default), where) for o in GAUGE_KEYS}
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
    """A validated, complete configuration: every option of the settings model (the preset's value
    where not given), ``preset``, the checked gauges, paths made absolute against `base` (the
    configuration file's folder; default: the working folder).

    Raises ConfigError (a ValueError) naming the key for an unknown key, a wrong type or an
    impossible value.
    """
    if not isinstance(values, dict):
        raise ConfigError(f"a configuration must be a table of keys, got {type(values).__name__}")
    for key in values:
        if key not in OPTION and key != "preset":
            raise ConfigError(str(unknown_key(key, ["preset", *OPTION])))
    preset = values.get("preset", "default")
    if preset not in PRESETS:
        raise ConfigError(f"preset must be one of {', '.join(repr(p) for p in PRESETS)}, got {preset!r}")
    given = {k: v for k, v in values.items() if k not in ("preset", "gauges")}
    try:
        settings = PRESETS[preset]().replace(**given)
    except SettingsError as exc:
        raise ConfigError(str(exc)) from None
    cfg = settings.to_dict()
    if cfg["images"] is None:
        raise ConfigError(f"images is required: {OPTION['images'].help}")
    gauges = values.get("gauges", [])
    if not isinstance(gauges, (list, tuple)):
        raise ConfigError(f"gauges must be {OPTION['gauges'].allowed()}, got {gauges!r}")
    try:
        cfg["gauges"] = [_check_gauge(g, k) for k, g in enumerate(gauges)]
    except ConfigError:
        raise
    except SettingsError as exc:
        raise ConfigError(str(exc)) from None
    cfg["preset"] = preset
    names = [g["name"] for g in cfg["gauges"]]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"gauges: names must be unique, {dup[0]!r} appears more than once")
    if any("," in n for n in names):
        raise ConfigError("gauges: a name must not contain a comma")
    if cfg["calibration"] is not None and cfg["scale"] is not None:
        raise ConfigError("give either calibration or scale, not both")
    root = Path(base) if base is not None else Path.cwd()
    for key in [o.key for o in OPTION.values() if o.kind == "path"]:
        if cfg[key] is not None:
            cfg[key] = str((root / os.path.expanduser(cfg[key])).resolve())
    if isinstance(cfg["roi"], str):
        cfg["roi"] = str((root / os.path.expanduser(cfg["roi"])).resolve())
    return cfg


def settings_of(cfg: dict) -> Settings:
    """The :class:`~optistrain.Settings` of a resolved configuration."""
    return Settings.default().replace(**{k: v for k, v in cfg.items() if k in OPTION and k != "gauges"})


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
    with open_file(path, "r") as h5:
        text = h5.attrs.get(RUN_CONFIG_ATTR)
    if text is None:
        return None
    try:
        return json.loads(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}: its stored run configuration ({RUN_CONFIG_ATTR!r}) is not valid JSON: the file is "
                          "damaged") from None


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
    """A resolved configuration as TOML text (options left at none are written as comments)."""
    lines = [f"preset = {_toml_value(cfg.get('preset', 'default'))}"]
    for o in OPTION.values():
        if o.kind == "gauges":
            continue
        v = cfg.get(o.key)
        if v is None and None in (o.choices or ()):
            lines.append(f'{o.key} = "none"')
        elif v is None:
            lines.append(f"# {o.key} = ({o.describe_default()})  # {o.help}")
        else:
            lines.append(f"{o.key} = {_toml_value(v)}")
    for g in cfg.get("gauges", []):
        lines.append("")
        lines.append("[[gauges]]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in g.items())
    return "\n".join(lines) + "\n"
