"""The report: a lab report's order (results, quality, calibration, settings), the values it shows
(gauge table, mapped values), map axes that run the way the image does, perceptually uniform
colour maps by default and jet on request, progress, and the page rendered in a real headless
browser."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from html.parser import HTMLParser

import numpy as np
import pytest
from PIL import Image

from optistrain.app import plots
from optistrain.app.cli import main
from optistrain.app.report import default_frames, write_report
from optistrain.app.run import load_run
from test_cli import write_frames

FRAMES = 4


class Page(HTMLParser):
    """Images (src), headings and table cells of a page, in order."""

    def __init__(self):
        super().__init__()
        self.src, self.headings, self.cells = [], [], []
        self._in = None

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.src.append(dict(attrs).get("src", ""))
        if tag in ("h1", "h2", "h3", "td"):
            self._in = tag
            (self.headings if tag != "td" else self.cells).append("")

    def handle_endtag(self, tag):
        if tag == self._in:
            self._in = None

    def handle_data(self, data):
        if self._in in ("h1", "h2", "h3"):
            self.headings[-1] += data
        elif self._in == "td":
            self.cells[-1] += data


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    frames = write_frames(root / "frames", frames=FRAMES)
    load = root / "load.csv"
    load.write_text("frame,force (N)\n0,0\n3,900\n", encoding="utf-8")
    assert main(["run", "--images", str(frames), "--block", "16", "--step", "8", "--search", "3", "--quiet",
                 "--gauge", "name=E1 type=extensometer a=40,64 b=150,64", "--load", str(load), "--area", "10",
                 "--out", str(root / "r.h5")]) == 0
    return root


@pytest.fixture(scope="module")
def report(run):
    assert main(["report", str(run / "r.h5"), "--out", str(run / "rep"), "--quiet"]) == 0
    return run / "rep" / "index.html"


def parse(page) -> Page:
    p = Page()
    p.feed(page.read_text(encoding="utf-8"))
    return p


def test_results_first_settings_last(report):
    p = parse(report)
    order = [h for h in p.headings if h[:2] in ("1.", "2.", "3.", "4.")]
    assert order == ["1. Results", "1.1 Gauges", "1.2 Strain maps", "1.3 Displacement",
                     "2. Quality of the measurement", "3. Calibration", "4. Run settings"]
    text = report.read_text(encoding="utf-8")
    assert text.index("Virtual gauge readings") < text.index("Strain (µε") < text.index("<h2>4. Run settings")
    assert text.index("<pre>") > text.index("<h2>4. Run settings")    # the TOML configuration at the end
    assert "Coordinates: image pixels, origin at the centre of the top-left pixel, x to the right, y down." in text


def test_every_figure_is_embedded_and_beside(report):
    p = parse(report)
    pngs = sorted(f.name for f in report.parent.glob("*.png"))
    # strain maps at the default frames, displacement, vectors, grid, 2 quality figures, gauges, stress-strain
    strain = [f"strain_frame_{t:04d}.png" for t in default_frames(FRAMES)]
    assert default_frames(FRAMES) == [1, 3]
    assert pngs == sorted(strain + ["displacement.png", "vectors.png", "deformed_grid.png", "quality.png",
                                    "quality_over_time.png", "gauges.png", "stress_strain.png"])
    embedded = [base64.b64decode(s.split(",", 1)[1]) for s in p.src if s.startswith("data:image/png;base64,")]
    assert sorted(embedded) == sorted((report.parent / f).read_bytes() for f in pngs)
    assert "von_mises.gif" in p.src
    with Image.open(report.parent / "von_mises.gif") as gif:
        assert gif.n_frames == FRAMES


def test_gauge_table_shows_the_readings(run, report):
    data = load_run(run / "r.h5")
    cells = parse(report).cells
    row = cells[cells.index("E1"):cells.index("E1") + 6]
    r = data.gauges["E1"] * 1e6
    k = int(np.argmax(np.abs(r)))
    assert row[1] == "extensometer" and row[2] == f"{r[-1]:.0f}" and row[3] == f"{r[k]:.0f} at frame {k}"
    assert row[4] == f"{FRAMES}/{FRAMES}" and '"a": [40.0, 64.0]' in row[5]
    assert abs(r[-1] - 3 * 2500) < 300   # the frames stretch 2500 µε per frame along x


def test_map_values_axes_and_colour_maps(run):
    data = load_run(run / "r.h5")
    t = FRAMES - 1
    fig = plots.map_panel(data, ("exx", "von_mises", "ux"), t)
    axes = [ax for ax in fig.axes if ax.collections and ax.get_label() != "<colorbar>"]
    exx, vm, ux = (ax.collections[0] for ax in axes)
    ok = data.strain.valid[t] & data.track.active
    got = np.ma.masked_invalid(exx.get_array()).ravel()
    np.testing.assert_array_equal(got.mask, ~ok)
    np.testing.assert_allclose(got.compressed(), data.strain.exx[t][ok] * 1e6)
    # Perceptually uniform by default: diverging cool-warm centred on zero for signed values.
    assert exx.get_cmap().name == "coolwarm" and ux.get_cmap().name == "coolwarm"
    lo, hi = exx.get_clim()
    assert lo == -hi and hi >= np.percentile(data.strain.exx[t][ok] * 1e6, 99) - 1e-9
    assert vm.get_cmap().name == "viridis" and vm.get_clim()[0] > 0
    for ax in axes:   # x to the right, y down, over the whole frame (pixels: -0.5 .. size - 0.5)
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert x0 < x1 and y0 > y1
        assert (x0, x1, y1, y0) == (-0.5, data.track.image_shape[1] - 0.5, -0.5, data.track.image_shape[0] - 0.5)
    jet = plots.map_panel(data, ("exx",), t, colormap="jet").axes[0].collections[0]
    assert jet.get_cmap().name == "jet"
    np.testing.assert_allclose(jet.get_clim(), np.percentile(data.strain.exx[t][ok] * 1e6, [1, 99]))
    assert plots.quality_map(data, t).axes[0].collections[0].get_cmap().name == "cividis"


def test_mm_axes_with_a_uniform_scale(run, tmp_path):
    assert main(["run", "--images", str(run / "frames"), "--block", "16", "--step", "8", "--search", "3",
                 "--scale", "0.05", "--quiet", "--out", str(tmp_path / "mm.h5")]) == 0
    data = load_run(tmp_path / "mm.h5")
    assert data.units == "mm"
    assert plots.coordinate_note(data) == ("Coordinates: mm at a uniform 0.05 mm/px, origin at the centre of the "
                                           "top-left pixel, x to the right, y down.")
    fig = plots.field_map(data, "exx")
    ax = fig.axes[0]
    rows, cols = data.track.image_shape
    np.testing.assert_allclose(ax.get_xlim(), (-0.025, (cols - 0.5) * 0.05))
    np.testing.assert_allclose(ax.get_ylim(), ((rows - 0.5) * 0.05, -0.025))
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "y (mm)"


def test_chosen_frames_colormap_option_and_progress(run, tmp_path, capsys):
    data = load_run(run / "r.h5")
    page = write_report(data, tmp_path / "rep", frames=[2, 1], animate="none", colormap="jet", progress=True)
    err = capsys.readouterr().err
    # 2 strain maps + displacement, vectors, grid, 2 quality figures, gauges, stress-strain
    assert re.search(r"report: 100%\|.*\| 9/9", err), err[-300:]
    assert sorted(f.name for f in page.parent.glob("strain_frame_*.png")) == ["strain_frame_0001.png",
                                                                             "strain_frame_0002.png"]
    assert "Colour map: jet, over the data&#x27;s range." in page.read_text(encoding="utf-8")
    assert not (page.parent / "von_mises.gif").exists()
    assert main(["report", str(run / "r.h5"), "--out", str(tmp_path / "r2"), "--frame", "1", "--animate", "none",
                 "--colormap", "jet", "--quiet"]) == 0
    assert [f.name for f in (tmp_path / "r2").glob("strain_frame_*.png")] == ["strain_frame_0001.png"]
    for argv, message in ((["--colormap", "nope"], "colormap: 'nope' is not a matplotlib colour map"),
                          (["--frame", "9"], f"--frame must be frames in 0..{FRAMES - 1}")):
        capsys.readouterr()
        assert main(["report", str(run / "r.h5"), "--out", str(tmp_path / "r3"), "--quiet", *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err


def test_renders_in_headless_chromium(report, tmp_path):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("the chromium binary is absent (bash scripts/install.sh --dev installs it)")
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                    "--window-size=1200,3000", "--hide-scrollbars", report.as_uri()],
                   capture_output=True, timeout=120, check=False)
    assert shot.is_file(), "chromium wrote no screenshot"
    img = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert img.std() > 10  # not blank: text and figures
    rows = (img < 250).mean(axis=1)
    assert (rows > 0.2).sum() > 300  # figures fill many rows of the page
