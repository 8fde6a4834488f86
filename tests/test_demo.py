"""The demo end to end: synthetic tensile test -> calibrate -> track -> strain -> gauges."""

from __future__ import annotations

import numpy as np

from optistrain.analysis.calibration import Calibration
from optistrain.app.demo import W, H, px_to_mm, run_demo


BOUNDS = {"E1": 30.0, "SG_neck": 264.0, "SG_side": 118.0, "SG_trans": 148.0}   # µε


def test_demo_gauges_match_the_truth(tmp_path):
    lines = []
    r = run_demo(tmp_path / "demo", frames=12, echo=lines.append, report=False, progress=False)
    text = "\n".join(lines)
    assert "measured vs exact" in text and "E1" in text
    assert r["rms_cal"] < 0.048   # README: 0.032 px; the bound is 1.5x
    # The calibration's plane frame is the one the demo's gauges are given in (x right, y down,
    # origin at the board's top-left inner corner), so the gauges sit where they are meant to.
    cal = Calibration.load(tmp_path / "demo" / "cal.json")
    ideal = np.array([[40.0, 30.0], [W - 41.0, 30.0], [W / 2, H / 2], [40.0, H - 31.0]])
    np.testing.assert_allclose(cal.to_plane(ideal), px_to_mm(ideal), atol=0.05)
    for name, exact in r["exact"].items():
        ok = r["valid"][name]
        assert ok.all(), name
        err = np.abs(r["measured"][name] - exact).max() * 1e6
        # 1.5x the README's max |err| over the 32-frame demo (E1 20, SG_neck 176, SG_side 79,
        # SG_trans 99 µε); this 12-frame run measures 14, 130, 105, 55 µε.
        assert err < BOUNDS[name], (name, err)
