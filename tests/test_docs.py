"""The documentation site: built with every warning an error (scripts/docs.sh), its API page
documents every public name of ``optistrain`` with the numpydoc sections of its docstring, the
settings and benchmark pages are generated from the code and bench/results, and the API page
renders in headless Chromium.

The site is built once into a temporary folder, or taken from ``$OPTISTRAIN_DOCS_HTML`` when
scripts/test.sh has just built it with the same command.
"""

from __future__ import annotations

import html
import inspect
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import optistrain

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# Public names with a page of their own elsewhere or none: the version string, and the test-image
# generator (documented in its own module docstring, imported only when used).
NOT_ON_API_PAGE = {"__version__", "synthetic"}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    if not (DOCS / "conf.py").is_file():
        pytest.skip(f"{DOCS / 'conf.py'} is absent (tests run outside the source tree)")
    for module in ("sphinx", "numpydoc", "pydata_sphinx_theme", "myst_parser"):
        pytest.importorskip(module, reason="the [docs] extra is not installed (scripts/install.sh --dev)")
    built = os.environ.get("OPTISTRAIN_DOCS_HTML")
    if built:
        out = Path(built)
        assert (out / "api.html").is_file(), f"OPTISTRAIN_DOCS_HTML={built} holds no built site"
        return out
    out = tmp_path_factory.mktemp("docs") / "html"
    done = subprocess.run(["bash", str(ROOT / "scripts" / "docs.sh"), str(out)], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "PYTHON": sys.executable})
    assert done.returncode == 0, f"the docs build failed (warnings are errors):\n{done.stdout}\n{done.stderr}"
    return out


def page(site: Path, name: str) -> str:
    return (site / name).read_text(encoding="utf-8")


def api_names() -> list[str]:
    return sorted(set(optistrain.__all__) - NOT_ON_API_PAGE)


def entry(api: str, name: str) -> str:
    """The HTML of one documented object: from its anchor to the next object of the page."""
    start = api.find(f'id="optistrain.{name}"')
    assert start >= 0, f"optistrain.{name} is not documented on the API page"
    nxt = re.compile(r'<dl class="py (function|class|exception|data)').search(api, start + 1)
    return api[start:nxt.start() if nxt else len(api)]


def text_of(fragment: str) -> str:
    return html.unescape(re.sub(r"<[^>]+>", "", fragment))


def test_api_page_documents_every_public_name(site):
    api = page(site, "api.html")
    for name in api_names():
        obj = getattr(optistrain, name)
        if inspect.ismodule(obj):
            assert f'id="module-{obj.__name__}"' in api, f"module {obj.__name__} is not on the API page"
            for fname, func in inspect.getmembers(obj, inspect.isfunction):
                if func.__module__ == obj.__name__ and not fname.startswith("_") and func.__doc__:
                    assert f'id="{obj.__name__}.{fname}"' in api, f"{obj.__name__}.{fname} is not documented"
        else:
            entry(api, name)


def documented_parameters(fragment: str) -> set[str]:
    """Names of the entries of the rendered Parameters/Other Parameters lists ("a, b : type")."""
    names = set()
    for dt in re.findall(r"<dt[^>]*>\s*<strong>(.*?)</strong>", fragment, re.S):
        names |= {n.strip().lstrip("*") for n in text_of(dt).split(",")}
    return names


# Parameters described only in the prose of another entry (``outliers``) today, not in an entry
# of their own. The settings-model docstrings list every option; empty this then.
KNOWN_GAPS: dict[str, set] = {}


def test_functions_show_their_numpydoc_parameters(site):
    api = page(site, "api.html")
    functions = [n for n in api_names() if inspect.isfunction(getattr(optistrain, n))]
    assert {"match", "similarity_map", "track", "load", "strain", "extensometer", "strain_gauge", "calibrate",
            "read_frames"} <= set(functions)
    for name in functions:
        fragment = entry(api, name)
        body = text_of(fragment)
        assert "Parameters" in body, f"{name}: no Parameters section rendered"
        assert "Returns" in body, f"{name}: no Returns section rendered"
        # Every parameter of the signature has an entry of its own in the rendered sections.
        params = inspect.signature(getattr(optistrain, name)).parameters.values()
        named = {p.name for p in params if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}
        missing = named - documented_parameters(fragment)
        gaps = KNOWN_GAPS.get(name, set())
        assert missing <= gaps, f"{name}: parameters without an entry in the docs: {sorted(missing - gaps)}"
        assert gaps <= missing, f"{name}: {sorted(gaps - missing)} are documented now: remove them from KNOWN_GAPS"


def test_classes_show_their_attributes(site):
    api = page(site, "api.html")
    for name in ("Field", "Track", "StrainField", "Calibration", "Gauges", "Status"):
        body = text_of(entry(api, name))
        assert len(body) > 200, f"{name}: its entry is nearly empty"
    # The Field attributes a user reads first, with their units.
    field = text_of(entry(api, "Field"))
    for attribute in ("points", "u", "score", "status", "grid_shape", "valid"):
        assert re.search(rf"\b{attribute}\b", field)
    assert "pixels" in field


def test_settings_page_lists_every_option(site):
    sys.path.insert(0, str(DOCS / "_ext"))
    try:
        from settings_table import option_sections
    finally:
        sys.path.remove(str(DOCS / "_ext"))
    text = text_of(page(site, "settings.html"))
    sections = option_sections()
    assert sum(len(options) for _, options in sections) >= 20
    for _, options in sections:
        for o in options:
            flag = "--" + o.key.replace("_", "-")
            assert f"{o.key} {flag}" in text, f"option {o.key} is missing from the settings page"
            assert o.help in text


def test_benchmark_pages_include_every_result_file(site):
    results = sorted((ROOT / "bench" / "results").glob("*.md"))
    assert results
    index = text_of(page(site, "benchmarks.html"))
    assert "bench_match.py" in index  # bench/README.md itself
    for md in results:
        title = md.read_text(encoding="utf-8").splitlines()[0].lstrip("# ").strip().replace("`", "")  # as rendered
        generated = site / "_generated" / "bench" / (md.stem + ".html")
        assert generated.is_file(), f"no page for {md.name}"
        assert title in text_of(generated.read_text(encoding="utf-8"))
        # A table row of the results file reaches the page unchanged.
        row = next((line for line in md.read_text(encoding="utf-8").splitlines() if line.startswith("| ")), None)
        if row is not None:
            first_cell = text_of(row.split("|")[1]).strip().strip("`*")
            assert first_cell in text_of(generated.read_text(encoding="utf-8"))


def test_version_on_the_site(site):
    assert f"optistrain {optistrain.__version__}" in text_of(page(site, "index.html"))


def test_api_page_renders_in_headless_chromium(site, tmp_path):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("the chromium binary is absent (bash scripts/install.sh --dev installs it)")
    from PIL import Image

    shot = tmp_path / "api.png"
    width, height = 1280, 1600
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--window-size={width},{height}", f"--screenshot={shot}", (site / "api.html").resolve().as_uri()],
                   capture_output=True, timeout=120, check=False)
    assert shot.is_file(), "chromium wrote no screenshot"
    image = Image.open(shot)
    assert image.size == (width, height)
    grey = np.asarray(image.convert("L"), dtype=np.float64)
    assert grey.std() > 10, "the screenshot is (nearly) one colour"
    ink = grey < 128  # text, not the white page
    assert 0.01 < ink.mean() < 0.5, f"{ink.mean():.3f} of the page is dark: not a page of text"
    rows_with_text = ink.any(axis=1).mean()
    assert rows_with_text > 0.3, "text covers too few rows: the page did not lay out"
    colours = len(np.unique(np.asarray(image.convert("RGB")).reshape(-1, 3), axis=0))
    assert colours > 50, "too few colours for a rendered, styled page"
