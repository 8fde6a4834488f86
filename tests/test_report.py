"""The report: figures and a self-contained HTML page, rendered in a real headless browser."""

from __future__ import annotations

import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from optistrain.app.cli import main
from test_cli import write_frames


class Images(HTMLParser):
    def __init__(self):
        super().__init__()
        self.src = []

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.src.append(dict(attrs).get("src", ""))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    frames = write_frames(root / "frames", frames=4)
    load = root / "load.csv"
    load.write_text("frame,force (N)\n0,0\n3,900\n", encoding="utf-8")
    assert main(["run", "--images", str(frames), "--block", "16", "--step", "8", "--search", "3", "--quiet",
                 "--gauge", "name=E1 type=extensometer a=40,64 b=150,64", "--load", str(load), "--area", "10",
                 "--out", str(root / "r.h5")]) == 0
    assert main(["report", str(root / "r.h5"), "--out", str(root / "rep")]) == 0
    return root / "rep" / "index.html"


def test_every_figure_is_embedded_or_beside(report):
    text = report.read_text(encoding="utf-8")
    p = Images()
    p.feed(text)
    assert len(p.src) >= 12  # vectors, grid, 6 maps, quality, gauges, stress-strain, animation
    for src in p.src:
        assert src.startswith("data:image/png;base64,") or (report.parent / src).is_file(), src[:60]
    for words in ("Run settings", "Calibration", "Quality", "Gauges", "E1", "µε", "Stress-strain"):
        assert words in text


def test_renders_in_headless_chromium(report, tmp_path):
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("the chromium binary is absent (bash scripts/install.sh --dev installs it)")
    shot = tmp_path / "shot.png"
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
                    "--window-size=1200,3000", "--hide-scrollbars", report.as_uri()],
                   capture_output=True, timeout=120, check=False)
    assert shot.is_file(), "chromium wrote no screenshot"
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert img.std() > 10  # not blank: text and figures
    rows = (img < 250).mean(axis=1)
    assert (rows > 0.2).sum() > 300  # figures fill many rows of the page
