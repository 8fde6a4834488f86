"""How far IC-GN can be trusted to move a seed on a given texture, and how often it had to go farther.

A grey-level cosine of frequency f (cycles/px) gives the zero-normalised SSD a minimum every 1/f px;
Gauss-Newton started from a seed reaches the right one only from within a quarter period, 1/(4 f).
For a broadband texture the frequency that sets this range is the gradient-power-weighted RMS
frequency of its spectrum P (noise floor sigma^2 removed),

    f_rms^2 = sum(|f|^2 W) / sum(W),   W = |f|^2 P,      capture = 1 / (4 f_rms)   (px)

(a well-sampled speckle: f_rms ~ 0.1-0.2, capture 1.3-2.4 px; a rendered, nearly aliased scene
such as Yosemite: f_rms = 0.34, capture 0.74 px). A refined subset whose IC-GN solution lies farther
than that from its CSM seed (either component) started outside the basin of the texture's dominant
frequencies and may have ended on a neighbouring minimum. Where more than ``FAR_SEEDS`` (1 %) of the
refined subsets moved that far, ``prefilter = None`` applies the prefilter
(:func:`optistrain.analysis.matching.match`), whose blur lowers f_rms and widens the range (Yosemite:
f_rms 0.14, capture 1.8 px).

Measured on the rows of ``bench/hard_images.py`` (``--capture``; first IC-GN pass, unfiltered): no
subset moves beyond the range on the synthetic speckle pairs (sweep, sinusoids, lighting, strain,
rotation), DIC Challenge 1.0 Samples 1, 3, 4, 5 and 2.0 Star 2; at most 0.33 % on Sample 12 (subsets
at the hole's edge), 0.4 % on Sample 2 (prefiltered anyway: q > 1), 0.6 % on Sintel alley_1; 2.2 %
on Yosemite, where the raw result has 7.2 % of its points off by more than 0.5 px against 1.7 %
prefiltered, with the same median error (0.060 / 0.062 px; ``bench/yosemite_tail.py``): the
prefilter's gain there (default's mean endpoint error 0.165 -> 0.104 px) is in that tail, not a bias.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FAR_SEEDS", "MAX_SIDE", "capture_radius", "far_seed_fraction", "texture_frequency"]

# Fraction of refined subsets moved beyond the capture range above which the prefilter is applied: none
# moves that far on well-sampled speckle; subsets at edges and motion boundaries (Sample 12's hole, Sintel)
# make up to 0.6 %, a texture too fine for the motion (Yosemite) 2.2 % (module docstring).
FAR_SEEDS = 0.01
# The spectrum is taken on a central crop of at most MAX_SIDE x MAX_SIDE px: its moments are image-level
# averages, which a megapixel gives to well under a per cent, at the cost of one FFT.
MAX_SIDE = 1024


def texture_frequency(image: np.ndarray, noise_sigma: float = 0.0) -> float:
    """The gradient-power-weighted RMS frequency f_rms of `image` (cycles/px; module docstring).

    Parameters
    ----------
    image : (H, W) array
        Reference image as matched (after any prefilter), grey levels.
    noise_sigma : float
        Noise standard deviation (grey levels) whose flat floor is removed from the power spectrum.

    Returns
    -------
    float
        f_rms in cycles/px (0 < f_rms <= 0.71); NaN for an image with no texture above the noise.
    """
    h, w = image.shape
    y0, x0 = max(0, (h - MAX_SIDE) // 2), max(0, (w - MAX_SIDE) // 2)
    crop = np.asarray(image[y0:y0 + MAX_SIDE, x0:x0 + MAX_SIDE], dtype=np.float64)
    if min(crop.shape) < 4:
        return float("nan")
    # A Hann window keeps the crop's edges from adding a cross of spurious high frequencies; with the
    # power divided by sum(window^2), white noise of variance sigma^2 has the flat level sigma^2.
    window = np.outer(np.hanning(crop.shape[0]), np.hanning(crop.shape[1]))
    # The spectrum of a real image is symmetric: the half from rfft2 (half the work of fft2), each
    # column but the zero and (even width) Nyquist ones counted twice, gives the full sums.
    power = np.abs(np.fft.rfft2((crop - crop.mean()) * window)) ** 2 / (window ** 2).sum()
    power = np.maximum(power - float(noise_sigma) ** 2 if np.isfinite(noise_sigma) else power, 0.0)
    f2 = np.fft.fftfreq(crop.shape[0])[:, None] ** 2 + np.fft.rfftfreq(crop.shape[1])[None, :] ** 2
    twice = np.full(power.shape[1], 2.0)
    twice[0] = 1.0
    if crop.shape[1] % 2 == 0:
        twice[-1] = 1.0
    weight = f2 * power * twice
    total = weight.sum()
    return float(np.sqrt((f2 * weight).sum() / total)) if total > 0 else float("nan")


def capture_radius(f_rms: float) -> float:
    """Quarter period 1 / (4 f_rms) of the texture (px): how far Gauss-Newton finds the right minimum."""
    return 0.25 / f_rms if np.isfinite(f_rms) and f_rms > 0 else float("nan")


def far_seed_fraction(seeds: np.ndarray, refined_u: np.ndarray, refined: np.ndarray, capture: float) -> float:
    """Share of the `refined` subsets whose IC-GN displacement `refined_u` lies farther than the
    `capture` range (px) from its CSM seed in either component ((n, 2) px arrays; module docstring).
    NaN when nothing was refined or the range is unknown."""
    if not refined.any() or not np.isfinite(capture):
        return float("nan")
    moved = np.abs(refined_u[refined] - seeds[refined]).max(axis=1)
    return float(np.mean(moved > capture))
