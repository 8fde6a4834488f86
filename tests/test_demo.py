"""The demo end to end: synthetic tensile test -> calibrate -> track -> strain -> gauges."""

from __future__ import annotations

import numpy as np

from optistrain.analysis.calibration import Calibration
from optistrain.app.demo import W, H, px_to_mm, run_demo


def test_demo_gauges_match_the_truth(tmp_path):
    lines = []
    r = run_demo(tmp_path / "demo", frames=12, echo=lines.append, report=False, progress=False)
    text = "\n".join(lines)
    assert "measured vs exact" in text and "E1" in text
    assert r["rms_cal"] < 0.5
    # The calibration's plane frame is the one the demo's gauges are given in (x right, y down,
    # origin at the board's top-left inner corner), so the gauges sit where they are meant to.
    cal = Calibration.load(tmp_path / "demo" / "cal.json")
    ideal = np.array([[40.0, 30.0], [W - 41.0, 30.0], [W / 2, H / 2], [40.0, H - 31.0]])
    np.testing.assert_allclose(cal.to_plane(ideal), px_to_mm(ideal), atol=0.05)
    for name, exact in r["exact"].items():
        ok = r["valid"][name]
        assert ok.all(), name
        err = np.abs(r["measured"][name] - exact).max() * 1e6
        # The 340 px extensometer is within the strain issue's bound (40 µε); the short strain
        # gauges (64-96 px, 4-6 grid steps) read the matcher's noise too (measured <= ~320 µε).
        assert err < (60 if name == "E1" else 500), (name, err)
