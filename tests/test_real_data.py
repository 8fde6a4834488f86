"""Real benchmark images with known motion (DIC Challenge 1.0; ../shared/data, skipped without it)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import tifffile

import optistrain
from conftest import rms, shared_data


def sample3_frames():
    folder = shared_data("dicc1_sample03")
    ref = tifffile.imread(folder / "Sample3 Reference.tif")
    frames = []
    for path in sorted(folder.glob("Sample3-0*.tif")):
        x, y = (float(v) for v in re.search(r"X([\d.]+) Y([\d.]+)", path.name).groups())
        frames.append((path.name, tifffile.imread(path), (x, y)))  # SOURCE.md: u = X, v = Y
    return ref, frames


def test_dic_challenge_sample3_subpixel_shifts():
    ref, frames = sample3_frames()
    assert len(frames) == 11
    errors = []
    for name, cur, truth in frames:
        f = optistrain.match(ref, cur, block=32, step=16, search=4)
        assert f.valid.mean() > 0.95, name
        mean = f.u[f.valid].mean(axis=0)
        assert np.all(np.abs(mean - truth) < 0.02), (name, mean, truth)  # bias per image
        errors.append(f.u[f.valid] - truth)
    assert rms(np.concatenate(errors)) < 0.03  # scatter with noise in both images


def test_dic_challenge_sample1_translation_series():
    folder = shared_data("dicc1_sample01")
    paths = sorted(folder.glob("trxy_s2_*.tif"))
    ref = tifffile.imread(paths[0])
    for k in (4, 10, 20):  # SOURCE: u = +0.05 k, v = -0.05 k px relative to frame 00
        f = optistrain.match(ref, tifffile.imread(paths[k]), block=32, step=16, search=4)
        truth = np.array([0.05 * k, -0.05 * k])
        assert f.valid.mean() > 0.95
        assert rms(f.u[f.valid] - truth) < 0.03, k
