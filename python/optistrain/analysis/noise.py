"""The image noise measured from a refined match, and how it compares with the speckle's gradients.

After IC-GN, each subset's zero-normalised correlation ZNCC = rho holds what the shape function
does not explain. With independent noise of standard deviation sigma in both images and a subset
of grey-level variance var (signal + noise), rho = 1 - sigma^2 / var to first order, so

    sigma_i = std_i * sqrt(1 - rho_i)        (grey levels, per subset)

is a noise estimate that the motion between the images does not inflate (a difference of the
two images would: half a pixel of shift of a speckle is tens of grey levels). Its median over
the refined subsets is the image's noise level.

The noise enters IC-GN through the reference's gradients: a central difference of white noise
has variance sigma^2 / 2 per component. The **noise-to-gradient ratio**

    q = (sigma^2 / 2) / (G - sigma^2 / 2),   G = the subset's mean squared gradient per component

compares the noise's share of the gradient power with the speckle's. Where q > 1 the noise
dominates the gradients: the Gauss-Newton Hessian is mostly noise, IC-GN needs tens of iterations
and many subsets fail (DIC Challenge 1.0 Sample 2: q = 1.6, median 25 iterations, 18 % failed);
a Gaussian prefilter of both images then helps (``prefilter = None`` applies one there). Elsewhere
it removes more signal than noise (Sample 4, q = 0.4: 0.041 px raw, 0.060 px prefiltered).

The same two numbers predict the scatter of each subset's displacement (Pan et al. 2008, the
sum of squared subset intensity gradients SSSIG = n (G - sigma^2 / 2) of its n pixels):

    sigma_u = sqrt(2) sigma / sqrt(SSSIG)    (px, per component)

Where its median exceeds ``NOISY_DISPLACEMENT`` the field is smoothed (``smooth = None``): there
the noise, not the field's detail, dominates what smoothing removes. Below it, smoothing is kept
only at the points where it changes the field by no more than that noise would (``FLAT_CHANGE``
times the predicted scatter, RMS over the point's 3 x 3 neighbourhood): where the field is flat at
the grid's scale it only removes noise (a uniform shift: 0.0063 -> 0.0051 px), where the field
curves (a sinusoid, a strain concentration) the change is the smoothing's bias and the points stay
as measured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AUTO_PREFILTER", "AUTO_SMOOTH", "FLAT_CHANGE", "MAX_SUBSETS", "NOISY_DISPLACEMENT", "NOISY_RATIO", "NoiseEstimate",
           "noise_estimate", "subset_statistics"]

# q above which the noise dominates the gradients and the prefilter is applied (module docstring).
NOISY_RATIO = 1.0
# The Gaussian sigma (px) applied then: DIC Challenge Sample 2 and the synthetic sweep of
# bench/hard_images.py --noise-sweep (0.5 removes too little noise there, 1.5 too much texture).
AUTO_PREFILTER = 1.0
# Predicted displacement scatter (px) above which smooth = None smooths with AUTO_SMOOTH grid units:
# three times IC-GN's scatter on clean images (0.003 px), where the 0.64x noise reduction of the
# smoothing outweighs its blur (Samples 2 and 4: 0.03-0.1 px predicted), and below which smoothing
# only blurs detail (Samples 1, 3, 5, 12: 0.001-0.006 px).
NOISY_DISPLACEMENT = 0.01
AUTO_SMOOTH = 0.5
# Below NOISY_DISPLACEMENT a point is still smoothed where the field is flat at the noise level: where
# smoothing changes the field (3 x 3 RMS per component) by at most this times the predicted scatter s.
# On a linear field with independent point errors the change is 0.42 s (the 0.5 grid-unit kernel
# keeps 0.62 of the centre's error); 1.5 x that admits a smoothing bias of at most ~0.5 s, where the
# smoothed point's error, sqrt(0.64^2 + 0.5^2) s ~ 0.8 s, is still below the raw one.
FLAT_CHANGE = 0.62

# Subsets the noise estimate looks at, at most (evenly spread over the refined ones): its figures
# are medians, which a few thousand subsets give to well under a per cent.
MAX_SUBSETS = 2048


@dataclass(frozen=True)
class NoiseEstimate:
    """Image-level noise of a refined match.

    Attributes
    ----------
    sigma : float
        Median per-subset noise, grey levels (NaN when no subset was refined).
    ratio : float
        Median noise-to-gradient ratio q (module docstring; inf where the gradients are all noise).
    displacement : float
        Median predicted scatter of a subset's displacement per component, px (module docstring).
    subsets : int
        Subsets the medians are taken over.
    """

    sigma: float
    ratio: float
    displacement: float
    subsets: int

    @property
    def noisy(self) -> bool:
        """Whether the noise dominates the speckle's gradients (q > NOISY_RATIO)."""
        return bool(self.ratio > NOISY_RATIO)

    def smooth_sigma(self) -> float:
        """The smoothing ``smooth = None`` applies after IC-GN everywhere (grid units; module docstring)."""
        return AUTO_SMOOTH if self.displacement > NOISY_DISPLACEMENT else 0.0

    def flat_limit(self) -> float:
        """Where ``smooth_sigma`` is 0: the largest local RMS change (px per component) with which
        ``smooth = None`` still smooths a point by AUTO_SMOOTH
        (:func:`~optistrain.analysis.filters.smooth_where_flat`; module docstring)."""
        return FLAT_CHANGE * self.displacement if np.isfinite(self.displacement) else 0.0


def subset_statistics(image: np.ndarray, centres: np.ndarray, block: int):
    """Mean, variance and mean of (gx^2 + gy^2) / 2 of `image` over the `block` x `block` px square of
    each centre (x, y) (top-left pixel ``round(c - (block - 1) / 2)``, as the block grid; clipped to
    the image), the gradient being numpy's (central differences, one-sided at the image's edges),
    each from its own pixels and a 1 px border."""
    h, w = image.shape
    x0 = np.clip(np.floor(centres[:, 0] - (block - 1) / 2 + 0.5).astype(np.int64), 0, w - 1)
    y0 = np.clip(np.floor(centres[:, 1] - (block - 1) / 2 + 0.5).astype(np.int64), 0, h - 1)
    x1, y1 = np.minimum(x0 + block, w), np.minimum(y0 + block, h)
    out = np.empty((len(centres), 3))
    # Subsets whose block and 1 px border lie inside the image: gathered in chunks and done at once
    # (the same differences and sums as one by one); the others, clipped, one by one below.
    inside = (x0 >= 1) & (y0 >= 1) & (x0 + block + 1 <= w) & (y0 + block + 1 <= h)
    windows = np.lib.stride_tricks.sliding_window_view(image, (block + 2, block + 2)) if inside.any() else None
    done = np.flatnonzero(inside)
    for part in np.array_split(done, max(1, -(-len(done) * (block + 2) ** 2 // 500_000))):
        if len(part) == 0:
            continue
        patches = np.asarray(windows[y0[part] - 1, x0[part] - 1], dtype=np.float64)
        # numpy's central differences at the block's pixels (np.gradient's interior formula)
        gx = (patches[:, 1:-1, 2:] - patches[:, 1:-1, :-2]) / 2.0
        gy = (patches[:, 2:, 1:-1] - patches[:, :-2, 1:-1]) / 2.0
        values = patches[:, 1:-1, 1:-1]
        g2 = 0.5 * (gx ** 2 + gy ** 2)
        out[part] = np.column_stack([values.mean(axis=(1, 2)), values.var(axis=(1, 2)), g2.mean(axis=(1, 2))])
    for k in np.flatnonzero(~inside):
        bx0, by0 = max(0, x0[k] - 1), max(0, y0[k] - 1)
        patch = np.asarray(image[by0:min(h, y1[k] + 1), bx0:min(w, x1[k] + 1)], dtype=np.float64)
        inner = (slice(y0[k] - by0, y1[k] - by0), slice(x0[k] - bx0, x1[k] - bx0))
        values = patch[inner]
        if min(patch.shape) >= 2:
            gy, gx = np.gradient(patch)
            g2 = 0.5 * (gx[inner] ** 2 + gy[inner] ** 2)
        else:  # a one-pixel-wide image: no gradient across it
            g2 = np.zeros_like(values)
        out[k] = values.mean(), values.var(), g2.mean()
    return out[:, 0], out[:, 1], out[:, 2]


def noise_estimate(ref: np.ndarray, centres: np.ndarray, block: int, zncc: np.ndarray,
                   refined: np.ndarray) -> NoiseEstimate:
    """The noise level and noise-to-gradient ratio of a refined match (module docstring).

    Parameters
    ----------
    ref : (H, W) float array
        Reference image as matched (after any prefilter), grey levels.
    centres : (n, 2) float64
        Subset centres (x, y), px.
    block : int
        Subset side, px.
    zncc : (n,) float64
        Final IC-GN ZNCC per subset.
    refined : (n,) bool
        Subsets IC-GN ran on (converged or not).
    """
    pick = refined & np.isfinite(zncc)
    if not pick.any():
        return NoiseEstimate(float("nan"), float("nan"), float("nan"), 0)
    # The estimates are medians: an even spread of at most MAX_SUBSETS subsets gives them, from the
    # subsets' own pixels (full-image temporaries cost a large pair more than its IC-GN).
    chosen = np.flatnonzero(pick)
    if len(chosen) > MAX_SUBSETS:
        chosen = chosen[np.linspace(0, len(chosen) - 1, MAX_SUBSETS).round().astype(np.int64)]
    pick = np.zeros_like(pick)
    pick[chosen] = True
    mean, var, grad = subset_statistics(ref, centres[pick], block)
    noise_var = var * np.clip(1.0 - zncc[pick], 0.0, 1.0)
    signal = grad - noise_var / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(signal > 0, (noise_var / 2) / signal, np.inf)
        scatter = np.where(signal > 0, np.sqrt(2 * noise_var / (block * block * signal)), np.inf)
    return NoiseEstimate(float(np.sqrt(np.median(noise_var))), float(np.median(ratio)), float(np.median(scatter)),
                         int(pick.sum()))
