"""Shared fixtures: ground-truth image pairs from the project's generator, and the benchmark
data folder ``../shared/data`` (beside the clone in CI; tests that need it skip without it)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from optistrain import synthetic

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# Modules whose tests take long (real data, subprocess kills, fuzzing, browsers, the demo): run once
# per CI on the main Python; the wheels of the other CPythons run the rest (-m "not slow").
SLOW_MODULES = {"test_crash", "test_fuzz", "test_real_data", "test_large_motion", "test_demo", "test_docs",
                "test_report", "test_lab_inputs", "test_cluster"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)


def shared_data(folder: str) -> Path:
    """Path of a benchmark folder in ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA / folder
    if not path.is_dir():
        pytest.skip(f"benchmark data {path} is absent (it sits beside the clone in CI, not in a fresh clone)")
    return path


@dataclass
class GridResult:
    """The least a strain or gauge function needs of a result: points, u ((n, 2) or (T, n, 2)),
    valid and grid_shape (what match's Field and track's Track both carry)."""

    points: np.ndarray
    u: np.ndarray
    valid: np.ndarray
    grid_shape: tuple
    units: str = "px"


def rms(err: np.ndarray) -> float:
    """Root mean square of the error vector lengths, pixels."""
    return float(np.sqrt(np.mean(np.sum(np.asarray(err) ** 2, axis=-1))))


def final_rms(t, fields) -> float:
    """RMS error (px) of a Track's last frame against the exact field of its last frame, over its
    valid points."""
    err = t.u[-1] - synthetic.truth(fields[-1], t.points)
    return rms(err[t.valid[-1]])


def strain_ramp(shape: tuple[int, int]):
    """12 frames (noise 1 GL, seed 3) of a uniaxial strain ramp to 2 % (Poisson 0.3, about the
    image centre) with a drift to (3, 4) px: (the exact fields, the frames)."""
    centre = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
    fields = [synthetic.uniaxial(0.02 * k / 11, 0.3, center=centre, translation=(3.0 * k / 11, 4.0 * k / 11))
              for k in range(12)]
    return fields, list(synthetic.sequence(shape, fields, noise=1.0, seed=3))


@pytest.fixture(scope="session")
def shifted_pair():
    """A 384 x 384 8-bit pair (noise sigma 1) with a sub-pixel translation, and its field."""
    field = synthetic.Translation(2.35, -1.6)
    ref, cur = synthetic.pair((384, 384), field=field, noise=1.0, seed=11)
    return ref, cur, field
