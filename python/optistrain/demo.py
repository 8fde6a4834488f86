"""The built-in demo: a synthetic speckle pair with an exact known field, matched and compared
with the truth. It needs no data and shows what the package measures and how well."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from . import synthetic
from .matching import match


def demo_field(shape: tuple[int, int]) -> synthetic.Affine:
    """1 % uniaxial tension along x (Poisson 0.3) about the image centre, plus a rigid shift."""
    centre = ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    return synthetic.uniaxial(0.01, poisson=0.3, center=centre, translation=(3.4, -1.7))


def run_demo(out: str | Path | None = None, size: int = 1024, seed: int = 0, echo=print) -> dict:
    """Render, match and report; returns the measured errors (pixels) and times (seconds).

    Parameters
    ----------
    out : path, optional
        Folder to write the rendered images (PNG) and the measured field (``field.npz``) to.
    size : int
        Image side, pixels.
    """
    shape = (size, size)
    field = demo_field(shape)
    echo(f"Rendering a {size}x{size} 8-bit speckle pair: 1 % tension, Poisson 0.3, shift (3.4, -1.7) px,")
    echo("noise sigma 1 grey level, brightness gain 0.8 / offset +20 on the deformed image.")
    ref, cur = synthetic.pair(shape, field=field, noise=1.0, gain=0.8, offset=20.0, seed=seed)

    report = {}
    echo(f"{'method':<28}{'time (s)':>10}{'valid':>12}{'RMS err (px)':>14}{'max err (px)':>14}")
    for label, options in (("CSM full search", dict(strategy="full")),
                           ("CSM seeded propagation", dict(strategy="propagate")),
                           ("paper method (no shift ref.)", dict(strategy="full", shift_iterations=0))):
        start = time.perf_counter()
        f = match(ref, cur, block=32, step=16, search=12, **options)
        elapsed = time.perf_counter() - start
        err = f.u[f.valid] - synthetic.truth(field, f.points[f.valid])
        length = np.hypot(err[:, 0], err[:, 1])
        rms = float(np.sqrt(np.mean(length ** 2)))
        echo(f"{label:<28}{elapsed:>10.3f}{f'{f.valid.sum()}/{f.valid.size}':>12}{rms:>14.4f}{length.max():>14.4f}")
        report[label] = dict(time=elapsed, rms=rms, max=float(length.max()), valid=int(f.valid.sum()))
        if out is not None and options["strategy"] == "full" and "shift_iterations" not in options:
            _save(Path(out), ref, cur, f, field)
    if out is not None:
        echo(f"Images and the measured field written to {Path(out).resolve()}")
    return report


def _save(out: Path, ref, cur, f, field) -> None:
    import cv2

    out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out / "reference.png"), ref)
    cv2.imwrite(str(out / "deformed.png"), cur)
    np.savez(out / "field.npz", points=f.points, u=f.u, score=f.score, status=f.status,
             grid_shape=np.array(f.grid_shape), truth=synthetic.truth(field, f.points))
