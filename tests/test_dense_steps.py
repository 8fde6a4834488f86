"""Dense grids (issue 15: steps of 1-4 px, where the full search sums each block from column strips
shared by its row): fine detail against the exact field of the synthetic generator, and the same
results for any thread count."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from conftest import rms

# u_x = 0.25 sin(2 pi x / 32) px: a period of two blocks, strain up to ±4.9 %.
FIELD = synthetic.Sinusoid(0.25, 32.0)
GEOMETRY = dict(block=16, step=2, search=4)


@pytest.fixture(scope="module")
def pair():
    return synthetic.pair((192, 192), FIELD, noise=1.0, seed=21)


def fitted_sinusoid(f) -> tuple[float, float]:
    """Amplitude (px) and phase (rad) of the least-squares a sin(kx) + b cos(kx) + c through u_x."""
    x, u = f.points[f.valid, 0], f.u[f.valid, 0]
    k = 2 * np.pi / FIELD.period
    design = np.stack([np.sin(k * x), np.cos(k * x), np.ones_like(x)], axis=1)
    a, b, _ = np.linalg.lstsq(design, u, rcond=None)[0]
    return float(np.hypot(a, b)), float(np.arctan2(b, a))


@pytest.mark.parametrize("refine, bound", [("icgn", 0.068), (None, 0.129)])
def test_short_period_sinusoid_resolved_at_step_2(pair, refine, bound):
    """16 points per period: every point valid, the error within 1.5x the README's figures (RMS of
    |u - truth|: IC-GN 0.046 px, CSM mode 0.086 px; bench/dense_steps.py), the sinusoid's phase
    recovered, its amplitude within the bounds (the CSM mode's tends to that of the block-averaged
    field, 0.64 of the truth's for a block of half a period: 0.71 here; IC-GN's 1.10)."""
    ref, cur = pair
    f = optistrain.match(ref, cur, refine=refine, **GEOMETRY)
    assert f.valid.all()
    assert rms(f.u - synthetic.truth(FIELD, f.points)) <= bound
    amplitude, phase = fitted_sinusoid(f)
    assert abs(phase) < 0.05
    assert 0.55 * FIELD.amplitude < amplitude < 1.2 * FIELD.amplitude


@pytest.mark.parametrize("step", [1, 2, 4])
def test_dense_steps_do_not_depend_on_the_thread_count(step):
    ref, cur = synthetic.pair((96, 96), FIELD, noise=1.0, seed=22)
    one, two = (optistrain.match(ref, cur, block=16, step=step, search=4, refine=None, threads=t) for t in (1, 2))
    np.testing.assert_array_equal(one.u, two.u)
    np.testing.assert_array_equal(one.status, two.status)
