#!/usr/bin/env python3
"""Virtual gauges of the built-in demo: how the displacement interpolation at the gauge ends
(plane or quadratic local fit, window 5) and the matcher (the paper's CSM method or IC-GN) each
contribute to the gauge error, against the demo's exact readings.

For each gauge: max |error| over the 32 frames (µε) of
  * "exact u on grid": the exact displacement field sampled at the grid points, then interpolated
    exactly as for measured data (the interpolation's own bias);
  * "CSM" / "IC-GN" / "IC-GN quadratic shape": the tracked displacements with ``refine = "none"``,
    ``"icgn"`` (affine shape function) and ``"icgn"`` with ``shape = "quadratic"``.

Run ``python bench/gauge_fits.py`` (renders the demo into a temporary folder, ~40 s).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from optistrain.app import demo
from optistrain.app.run import run
from optistrain.app.run_config import read_config
from optistrain.analysis.gauges import extensometer, strain_gauge
from optistrain.io.results_file import load


def reading(result, g: dict, fit: str) -> np.ndarray:
    """Per-frame reading of one demo gauge (pixel geometry) on a pixel result."""
    if g["type"] == "extensometer":
        return extensometer(result, g["a"], g["b"], window=5, fit=fit)
    return strain_gauge(result, g["center"], g["length"], g["width"], math.radians(g["angle_deg"]), window=5, fit=fit)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        demo.run_demo(out=out, report=False, progress=False, echo=lambda *a: None)
        cfg = read_config(out / "demo.toml")
        tracks = {}
        for label, refine, shape in (("CSM", "none", "affine"), ("IC-GN", "icgn", "affine"),
                                     ("IC-GN quadratic shape", "icgn", "quadratic")):
            c = dict(cfg, refine=refine, shape=shape, out=str(out / f"{refine}_{shape}.h5"))
            run(c, overwrite=True, progress=False)
            tracks[label] = load(c["out"])
    frames = len(tracks["CSM"])
    nominal, neck, drift = demo.loading(frames)
    fields = [demo.TensileField(float(nominal[t]), float(neck[t]), tuple(drift[t])) for t in range(frames)]
    exact = demo.exact_gauges(fields)
    grid = tracks["CSM"]
    on_grid = replace(grid, u=np.stack([f(grid.points) for f in fields]), status=np.zeros_like(grid.status))
    print("| gauge | fit | exact u on grid | " + " | ".join(tracks) + " |")
    print("|---|---|---|" + "---|" * len(tracks))
    for g in demo.GAUGES_PX:
        for fit in ("plane", "quadratic"):
            cells = [np.abs(reading(r, g, fit) - exact[g["name"]]).max() * 1e6
                     for r in (on_grid, *tracks.values())]
            print(f"| {g['name']} | {fit} | " + " | ".join(f"{v:.0f}" for v in cells) + " |")


if __name__ == "__main__":
    main()
