#!/usr/bin/env python3
"""The two presets side by side on the same images: ``Settings.default()`` (the best measured
choice) and ``Settings.paper()`` (the paper's method exactly), each as a user gets it (block and
search resolved from the images).

Cases (8-bit speckle, noise sigma 1 GL, 512 x 512 px unless stated; error = RMS of the error
vector's length over the points both presets report valid, px):

* sub-pixel sweep: translations 0, 0.1, ..., 1.0 px along the diagonal;
* the same sweep with a lighting change (gain 0.7, offset +25 on the current image);
* 1 % uniaxial strain (Poisson 0.3) about the centre;
* DIC Challenge 1.0 Sample 3 (real images, 0.1 px steps; skipped without ../shared);
* a 20-frame sequence: 2 % strain ramp plus a 0.3 px/frame drift, final-frame error.

Run ``python bench/presets.py`` (about a minute); it writes bench/results/presets.md.
"""

from __future__ import annotations

import datetime
import os
import re
from pathlib import Path

import numpy as np
import tifffile

import optistrain
from optistrain import Settings, synthetic

OUT = Path(__file__).parent / "results" / "presets.md"
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
PRESETS = {"default": Settings.default(), "paper": Settings.paper()}


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))) if len(e) else float("nan")


def pair_errors(pairs) -> dict[str, tuple[float, float]]:
    """(RMS error over points valid in both presets, valid fraction) per preset, over `pairs` of
    (ref, cur, truth function)."""
    errs = {name: [] for name in PRESETS}
    valid = {name: [] for name in PRESETS}
    for ref, cur, truth in pairs:
        fields = {name: optistrain.match(ref, cur, s) for name, s in PRESETS.items()}
        both = np.logical_and.reduce([f.valid for f in fields.values()])
        for name, f in fields.items():
            errs[name].append(f.u[both] - truth(f.points[both]))
            valid[name].append(f.valid.mean())
    return {name: (rms(np.concatenate(errs[name])), float(np.mean(valid[name]))) for name in PRESETS}


def sweep(gain=1.0, offset=0.0):
    for k, s in enumerate(np.linspace(0.0, 1.0, 11)):
        field = synthetic.Translation(s, s)
        ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=10 + k, gain=gain, offset=offset)
        yield ref, cur, field


def strain_case():
    field = synthetic.uniaxial(0.01, center=(255.5, 255.5))
    ref, cur = synthetic.pair((512, 512), field=field, noise=1.0, seed=3)
    yield ref, cur, field


def sample3():
    folder = SHARED / "dicc1_sample03"
    ref = tifffile.imread(folder / "Sample3 Reference.tif")
    for path in sorted(folder.glob("Sample3-0*.tif")):
        x, y = (float(v) for v in re.search(r"X([\d.]+) Y([\d.]+)", path.name).groups())
        yield ref, tifffile.imread(path), (lambda p, x=x, y=y: np.broadcast_to([x, y], p.shape))


def sequence_case() -> dict[str, tuple[float, float]]:
    T = 20
    fields = [synthetic.uniaxial(0.02 * t / (T - 1), center=(255.5, 255.5), translation=(0.3 * t, -0.2 * t))
              for t in range(T)]
    frames = list(synthetic.sequence((512, 512), fields, noise=1.0, seed=5))
    out = {}
    for name, s in PRESETS.items():
        t = optistrain.track(frames, s, progress=False)
        ok = t.valid[-1]
        out[name] = (rms(t.u[-1][ok] - fields[-1](t.points[ok])), float(ok.mean()))
    return out


def main() -> None:
    rows = [("sub-pixel sweep 0-1 px", pair_errors(sweep())),
            ("same, gain 0.7 / offset +25", pair_errors(sweep(0.7, 25.0))),
            ("1 % uniaxial strain", pair_errors(strain_case()))]
    if SHARED.is_dir():
        rows.append(("DIC Challenge 1.0 Sample 3 (real)", pair_errors(sample3())))
    rows.append(("20-frame sequence, 2 % strain + drift (final frame)", sequence_case()))
    lines = [f"# Presets side by side (`python bench/presets.py`, {datetime.date.today()}, "
             f"load {os.getloadavg()[0]:.1f})", "",
             "RMS error (px) over the points both presets report valid; valid fraction in brackets.", "",
             "| case | `Settings.default()` | `Settings.paper()` |", "|---|---|---|"]
    for label, r in rows:
        cells = [f"{r[name][0]:.4f} ({100 * r[name][1]:.0f} %)" for name in PRESETS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    OUT.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
