"""The run configuration: one option table drives TOML validation, CLI flags and error messages."""

from __future__ import annotations

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import pytest

from optistrain.app import run_config as config
from optistrain.app.cli import build_parser
from optistrain.settings import OPTION, Settings


def test_defaults_and_paths(tmp_path):
    cfg = config.resolve({"images": "frames", "calibration": "cal.json"}, tmp_path)
    # block and search left to the data (by image size; 4 px around the prediction when tracking)
    assert cfg["block"] is None and cfg["search"] is None and cfg["update"] == "auto" and cfg["gauges"] == []
    assert cfg["preset"] == "default"
    assert cfg["images"] == str((tmp_path / "frames").resolve())
    assert cfg["out"] == str((tmp_path / "results.h5").resolve())
    assert set(cfg) == set(OPTION) | {"preset"}


@pytest.mark.parametrize("values, message", [
    ({"images": "f", "blok": 16}, "unknown option 'blok' (did you mean 'block'?)"),
    ({"images": "f", "block": "16"}, "block must be an integer from 3 to 4096"),
    ({"images": "f", "block": 2}, "block must be an integer from 3 to 4096"),
    ({"images": "f", "search": 1.5}, "search must be an integer"),
    ({"images": "f", "update": "sometimes"}, "update must be one of 'auto'"),
    ({"images": "f", "update": 0}, "update must be one of"),
    ({"images": "f", "strain_window": 4}, "strain_window must be an integer from 3 to 101, odd"),
    ({"images": "f", "strain_measure": "true"}, "strain_measure must be one of 'small', 'green', 'log'"),
    ({"images": "f", "roi": [10, 10, 5, 20]}, "roi must be"),
    ({"images": "f", "update": "displacement"}, "needs max_displacement"),
    ({"images": "f", "strain_method": "shape"}, "needs refine = 'icgn'"),
    ({"images": "f", "refine": "lucas-kanade"}, "refine must be one of"),
    ({"images": "f", "shape": "quadratic"}, "shape = 'quadratic' only applies with refine"),
    ({"images": "f", "prefilter": -1.0}, "prefilter must be"),
    ({"images": "f", "load": "l.csv"}, "load needs area"),
    ({"block": 16}, "images is required"),
    ({"images": "f", "gauges": [{"name": "E1", "type": "extensometer", "a": [0, 0]}]}, "gauges[0].b is required"),
    ({"images": "f", "gauges": [{"name": "E1", "type": "rosette"}]}, "gauges[0].type must be one of"),
    ({"images": "f", "gauges": [{"name": "E1", "type": "extensometer", "a": [0, 0], "b": [1, 0], "lenght": 3}]},
     "unknown option 'lenght' in gauges[0]"),
    ({"images": "f", "gauges": [{"name": "E1", "type": "extensometer", "a": [0, 0], "b": [1, 0], "width": 3}]},
     "gauges[0].width does not apply to a extensometer"),
    ({"images": "f", "gauges": [{"name": "G", "type": "strain_gauge", "center": [0, 0], "length": 3}] * 2},
     "names must be unique"),
])
def test_validation_names_the_key(values, message):
    with pytest.raises(config.ConfigError) as err:
        config.resolve(values)
    assert message in str(err.value)


def test_toml_file_errors_name_the_file(tmp_path):
    p = tmp_path / "run.toml"
    p.write_text('images = "f"\nblock = 33.5\n', encoding="utf-8")
    with pytest.raises(config.ConfigError, match=r"run.toml: block must be an integer"):
        config.read_config(p)
    p.write_text('images = "f\n', encoding="utf-8")
    with pytest.raises(config.ConfigError, match="not valid TOML"):
        config.read_config(p)
    with pytest.raises(config.ConfigError, match="no such configuration file"):
        config.read_config(tmp_path / "missing.toml")


def test_toml_round_trip(tmp_path):
    cfg = config.resolve({"images": "f", "roi": [1, 2, 30, 40], "update": 5, "fps": 10.0, "gauges": [
        {"name": "E1", "type": "extensometer", "a": [10, 20], "b": [60, 20], "line": 4.0},
        {"name": "SG", "type": "strain_gauge", "center": [30, 20], "length": 20, "angle_deg": 90}]}, tmp_path)
    text = config.to_toml(cfg)
    assert config.resolve(tomllib.loads(text), tmp_path) == cfg


def test_every_option_is_a_flag_with_its_help():
    text = build_parser()._subparsers._group_actions[0].choices["run"].format_help()
    for o in OPTION.values():
        flag = "--gauge" if o.key == "gauges" else "--" + o.key.replace("_", "-")
        assert flag in text, o.key
    assert "strain window: grid points per side" in text and "odd" in text
