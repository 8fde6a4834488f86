"""The settings model is the one source of every option: the C++ structs, the command line, the
TOML keys, the docstrings and the extension's stub all follow it, and the presets are what they
say they are."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import optistrain
from optistrain import Settings, SettingsError, synthetic
from optistrain.app.cli import build_parser
from optistrain.app.run_config import resolve, to_toml
from optistrain.native import SUBPIXEL, core, match_struct, refine_struct
from optistrain.settings import OPTION, OPTIONS, SECTION_OF

if __import__("sys").version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def test_option_names_are_unique_and_typed():
    assert len(OPTION) == sum(len(v) for v in OPTIONS.values())
    for o in OPTION.values():
        assert o.help and o.kind in ("int", "float", "str", "bool", "path", "update", "roi", "point", "gauges")
        if o.default is not None and o.kind not in ("gauges", "update"):
            assert o.check(o.default) == o.default, o.key  # every default passes its own rule


def test_cpp_defaults_are_the_papers_method():
    paper, m = Settings.paper(), core.MatchSettings()
    assert m.k == paper.match.k
    assert m.subpixel == SUBPIXEL[paper.match.subpixel]
    assert m.fit_window == paper.match.fit_window
    assert m.shift_iterations == paper.match.shift_iterations and m.shift_tolerance == paper.match.shift_tolerance
    assert m.min_std == paper.match.min_std and m.min_score == paper.match.min_score
    p = core.PropagationSettings()
    assert (p.seeds, p.local_search, p.collapse) == (paper.match.seeds, paper.match.local_search,
                                                     paper.match.collapse)
    r = core.RefineSettings()
    assert (r.tolerance, r.max_iterations, r.min_zncc) == (paper.refine.refine_tolerance,
                                                           paper.refine.max_iterations, paper.refine.min_zncc)


def test_every_struct_field_is_filled_from_the_model():
    """match_struct/refine_struct set every field the Python side owns (a field left at the C++
    default would be a competing default)."""
    s = Settings.default().replace(k=0.37, fit_window=5, shift_iterations=3, shift_tolerance=0.02, min_score=0.25,
                                   subpixel="none",
                                   refine="icgn", shape="quadratic", refine_tolerance=2e-3, max_iterations=7,
                                   min_zncc=0.3)
    m = match_struct(s.match, block=24, search=5, min_std=1.5, threads=1)
    assert (m.block, m.search, m.k, m.fit_window, m.shift_iterations, m.shift_tolerance, m.min_std, m.min_score,
            m.threads) == (24, 5, 0.37, 5, 3, 0.02, 1.5, 0.25, 1)
    assert m.subpixel == core.Subpixel.none
    r = refine_struct(s.refine, block=24, min_std=1.5, threads=1)
    assert (r.block, r.tolerance, r.max_iterations, r.min_std, r.min_zncc, r.threads) == (24, 2e-3, 7, 1.5, 0.3, 1)
    assert r.shape == core.RefineShape.quadratic


def test_presets_differ_exactly_where_the_paper_has_no_such_step():
    d, p = Settings.default().to_dict(), Settings.paper().to_dict()
    differ = {k for k in d if d[k] != p[k]}
    assert differ == {"normalize", "min_score", "min_std", "shift_iterations", "outlier_floor", "update", "predict",
                      "icgn_start", "research", "strain_support", "refine", "refine_retry", "shape", "prefilter", "smooth"}
    assert d["refine"] == "auto" and d["shape"] == "auto" and d["prefilter"] is None and d["smooth"] is None
    assert Settings.default().for_entry("match")["refine"] == "icgn"
    track = Settings.default().for_entry("track")
    assert track["refine"] == "icgn" and track["smooth"] == 0.5 and track["prefilter"] == 0.0
    assert p["refine"] is None and p["prefilter"] == 0 and p["strategy"] == "full" and p["k"] == 0.2
    assert p["subpixel"] == "gaussian" and p["fit_window"] == 3 and p["outliers"] == "rms"


def test_flat_overrides_and_errors():
    s = Settings.paper().replace(block=24, refine="icgn")
    assert s.match.block == 24 and s.refine.refine == "icgn" and s["normalize"] is False
    assert Settings.default().replace(outliers="none").match.outliers is None
    with pytest.raises(SettingsError, match="did you mean 'block'"):
        Settings.default().replace(blok=3)
    with pytest.raises(TypeError, match="block must be an integer"):
        Settings.default().replace(block=2.5)
    with pytest.raises(ValueError, match="block must be <= 2147483647"):
        Settings.default().replace(block=2**31)
    with pytest.raises(ValueError, match="block must be an integer from 3 to 4096"):
        Settings.default().replace(block=5000)
    with pytest.raises(ValueError, match="only applies with refine"):
        Settings.default().replace(refine=None, shape="quadratic")
    with pytest.raises(ValueError, match="'update' is a track option and does not apply to match"):
        optistrain.match(np.zeros((64, 64), np.uint8), np.zeros((64, 64), np.uint8), update="first")
    with pytest.raises(TypeError, match="settings must be an optistrain.Settings"):
        optistrain.match(np.zeros((64, 64), np.uint8), np.zeros((64, 64), np.uint8), 32)


def test_settings_travel_as_plain_data():
    import pickle

    s = Settings.paper().replace(refine="icgn", update=5)
    assert pickle.loads(pickle.dumps(s)) == s
    assert Settings.from_dict(s.to_dict(), Settings.default()) == s


def test_every_option_reaches_the_command_line():
    sub = build_parser()._subparsers._group_actions[0].choices
    run_help, match_help = sub["run"].format_help(), sub["match"].format_help()
    for o in OPTION.values():
        flag = "--gauge" if o.key == "gauges" else o.flag
        assert flag in run_help, o.key
        if SECTION_OF[o.key] in ("match", "refine") or o.key == "threads":
            assert flag in match_help, o.key
    for flag in ("--preset", "--roi", "--calibration", "--threads"):
        assert flag in match_help


def test_every_option_is_a_toml_key(tmp_path):
    cfg = resolve({"images": "f"}, tmp_path)
    assert set(cfg) == set(OPTION) | {"preset"}
    assert resolve(tomllib.loads(to_toml(cfg)), tmp_path) == cfg
    paper = resolve({"images": "f", "preset": "paper"}, tmp_path)
    assert {k: paper[k] for k in OPTION if k not in ("images", "out", "gauges")} == \
        {k: v for k, v in Settings.paper().to_dict().items() if k not in ("images", "out", "gauges")}


@pytest.mark.parametrize("function, sections", [(optistrain.match, ("match", "refine")),
                                                (optistrain.track, ("match", "refine", "track"))])
def test_docstrings_list_every_option(function, sections):
    doc = function.__doc__
    for name in sections:
        for o in OPTIONS[name]:
            assert f"\n    {o.key} : " in doc, (function.__name__, o.key)
    assert "\n    threads : " in doc


def test_stub_matches_the_extension():
    stub = ast.parse((Path(optistrain.__file__).parent / "_core.pyi").read_text(encoding="utf-8"))
    names = {n.name for n in stub.body if isinstance(n, (ast.ClassDef, ast.FunctionDef))}
    assert names == {n for n in dir(core) if not n.startswith("_")}, "run scripts/stubs.sh"


def test_paper_preset_runs_the_papers_method():
    """Settings.paper() on a sub-pixel shift: the paper's CSM + 3x3 Gaussian fit, no image-shift
    iterations (so the Gaussian fit's own bias shows) and no brightness normalisation."""
    field = synthetic.Translation(0.3, -0.2)
    ref, cur = synthetic.pair((256, 256), field=field, noise=0.5, seed=3)
    paper = optistrain.match(ref, cur, Settings.paper(), search=4)
    default = optistrain.match(ref, cur, search=4)
    assert paper.settings["shift_iterations"] == 0 and paper.settings["normalize"] is False
    ok = paper.valid & default.valid
    truth = field(paper.points)
    err_paper = np.sqrt(np.mean(np.sum((paper.u - truth)[ok] ** 2, axis=1)))
    err_default = np.sqrt(np.mean(np.sum((default.u - truth)[ok] ** 2, axis=1)))
    assert err_default < err_paper < 0.1   # the image-shift refinement removes the fit's bias
    same = dataclasses.replace(Settings.paper())
    assert optistrain.match(ref, cur, same, search=4).u.tobytes() == paper.u.tobytes()


def test_readme_table_is_the_generated_one():
    from optistrain.settings.docs import markdown_table

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    start = readme.index("<!-- settings-table:start")
    block = readme[readme.index("\n", start) + 1:readme.index("<!-- settings-table:end -->")]
    assert block == markdown_table(), "regenerate the README table: optistrain.settings.docs.markdown_table()"
