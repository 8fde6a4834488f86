"""Tests of optistrain.synthetic: speckle patterns, fields and rendering."""

import math

import numpy as np
import pytest
from scipy import optimize

from optistrain import synthetic as syn


def pixel_grid(shape):
    """Pixel-centre coordinates (x, y) of an image, shape (rows*cols, 2)."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    return np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)


def correlation_shift(ref, cur):
    """Sub-pixel shift of ``cur`` relative to ``ref`` from cross-correlation.

    The cross-power spectrum of the Hann-windowed images is evaluated as a
    continuous (band-limited) correlation surface and maximised, which
    avoids the pixel-locking bias of three-point peak fits.
    """
    window = np.outer(np.hanning(ref.shape[0]), np.hanning(ref.shape[1]))
    a = np.fft.fft2((ref - ref.mean()) * window)
    b = np.fft.fft2((cur - cur.mean()) * window)
    cross = np.conj(a) * b
    ky = np.fft.fftfreq(ref.shape[0])[:, None]
    kx = np.fft.fftfreq(ref.shape[1])[None, :]

    def negative_correlation(t):
        return -np.real(np.sum(cross * np.exp(2j * np.pi * (kx * t[0] + ky * t[1]))))

    result = optimize.minimize(
        negative_correlation, [0.0, 0.0], method="Nelder-Mead", options={"xatol": 1e-5}
    )
    return result.x


# ---------------------------------------------------------------- pattern


def test_pattern_is_reproducible_from_seed():
    a = syn.speckle_pattern((64, 80), seed=7)
    b = syn.speckle_pattern((64, 80), seed=7)
    c = syn.speckle_pattern((64, 80), seed=8)
    np.testing.assert_array_equal(a.centres, b.centres)
    np.testing.assert_array_equal(a.radii, b.radii)
    np.testing.assert_array_equal(a.amplitudes, b.amplitudes)
    assert len(a) != len(c) or not np.array_equal(a.centres, c.centres)
    np.testing.assert_array_equal(syn.render(a), syn.render(b))
    assert np.abs(syn.render(a).astype(int) - syn.render(c).astype(int)).max() > 50


def test_pattern_statistics_follow_parameters():
    shape, radius, density, margin = (300, 400), 2.0, 0.5, 12.0
    p = syn.speckle_pattern(shape, radius=radius, density=density, seed=1, margin=margin)
    area = (shape[0] + 2 * margin) * (shape[1] + 2 * margin)
    expected = density * area / (math.pi * radius**2)
    assert abs(len(p) - expected) < 5 * math.sqrt(expected)  # Poisson count
    assert p.centres.shape == (len(p), 2) and p.centres.dtype == np.float64
    assert p.centres[:, 0].min() >= -0.5 - margin and p.centres[:, 0].max() <= 399.5 + margin
    assert p.centres[:, 1].min() >= -0.5 - margin and p.centres[:, 1].max() <= 299.5 + margin
    # Uniform placement: blobs in the margin in proportion to its area.
    inside = (np.abs(p.centres[:, 0] - 199.5) < 200) & (np.abs(p.centres[:, 1] - 149.5) < 150)
    assert abs(inside.mean() - 400 * 300 / area) < 0.02
    assert p.radii.min() >= 0.8 * radius and p.radii.max() <= 1.2 * radius
    assert abs(p.radii.mean() - radius) < 0.01
    assert p.amplitudes.min() >= 0.6 and p.amplitudes.max() <= 1.0
    assert p.shape == shape


def test_pattern_is_immutable():
    p = syn.speckle_pattern((32, 32))
    with pytest.raises(ValueError):
        p.centres[0, 0] = 1.0
    with pytest.raises(AttributeError):
        p.radii = np.ones(3)


def test_default_margin_keeps_image_covered_after_rotation():
    # A 6 degree rotation about the centre moves the corners by ~19 px.
    shape, field = (256, 256), syn.rotation(6.0, (127.5, 127.5))

    def corner_fill(margin):
        """Mean corner brightness above background, relative to the interior."""
        img = (
            syn.render(syn.speckle_pattern(shape, seed=2, margin=margin), shape, field, bits=None)
            - 40.0
        )
        corners = [img[:16, :16], img[:16, -16:], img[-16:, :16], img[-16:, -16:]]
        return np.mean([c.mean() for c in corners]) / img[40:-40, 40:-40].mean()

    assert corner_fill(None) > 0.7  # default margin: corners as speckled as the rest
    assert corner_fill(0.0) < 0.5  # no margin: the corners go dark, so the check bites


# ---------------------------------------------------------------- fields


def test_translation_and_affine_values():
    X = np.array([[0.0, 0.0], [10.0, -3.0], [2.5, 7.0]])
    np.testing.assert_array_equal(syn.Translation(1.5, -2.0)(X), [[1.5, -2.0]] * 3)
    np.testing.assert_array_equal(syn.Translation(1.5, -2.0).gradient(X), np.zeros((3, 2, 2)))
    f = syn.Affine([[0.1, 0.2], [-0.3, 0.05]], translation=(1.0, 2.0), center=(2.0, 1.0))
    expected = np.array([1.0, 2.0]) + (X - [2.0, 1.0]) @ np.array([[0.1, 0.2], [-0.3, 0.05]]).T
    np.testing.assert_allclose(f(X), expected, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(f.gradient(X)[1], [[0.1, 0.2], [-0.3, 0.05]])
    # Single points and (..., 2) stacks keep their shape.
    assert f([3.0, 4.0]).shape == (2,)
    assert f(np.zeros((4, 5, 2))).shape == (4, 5, 2)
    assert f.gradient(np.zeros((4, 5, 2))).shape == (4, 5, 2, 2)


def test_uniaxial_gradient_and_centre():
    e, nu = 0.01, 0.3
    f = syn.uniaxial(e, nu, center=(100.0, 50.0))
    X = np.array([[100.0, 50.0], [150.0, 50.0], [100.0, 80.0]])
    np.testing.assert_allclose(f.gradient(X), [[[e, 0.0], [0.0, -nu * e]]] * 3, atol=1e-16)
    np.testing.assert_allclose(f(X), [[0.0, 0.0], [0.5, 0.0], [0.0, -0.09]], atol=1e-14)
    # Along 90 degrees the roles of x and y swap; any angle keeps trace e(1-nu).
    g = syn.uniaxial(e, nu, angle=90.0).gradient(X[:1])[0]
    np.testing.assert_allclose(g, [[-nu * e, 0.0], [0.0, e]], atol=1e-15)
    g = syn.uniaxial(e, nu, angle=30.0).gradient(X[:1])[0]
    d = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert math.isclose(d @ g @ d, e, rel_tol=1e-12)
    assert math.isclose(np.trace(g), e * (1 - nu), rel_tol=1e-12)


def test_rotation_turns_x_towards_y():
    c = np.array([10.0, 20.0])
    f = syn.rotation(90.0, c)
    moved = np.array([[11.0, 20.0]]) + f([[11.0, 20.0]])
    np.testing.assert_allclose(moved, [[10.0, 21.0]], atol=1e-12)  # +x -> +y (down)
    np.testing.assert_allclose(f([c]), [[0.0, 0.0]], atol=1e-12)
    a = math.radians(5.0)
    np.testing.assert_allclose(
        syn.rotation(5.0).gradient([[0.0, 0.0]])[0],
        [[math.cos(a) - 1, -math.sin(a)], [math.sin(a), math.cos(a) - 1]],
        atol=1e-15,
    )


def test_pure_shear_gradient():
    g = syn.pure_shear(0.02, center=(5.0, 5.0)).gradient([[0.0, 0.0]])[0]
    np.testing.assert_array_equal(g, [[0.0, 0.01], [0.01, 0.0]])


def test_sinusoid_and_function_field_gradients():
    s = syn.Sinusoid(0.8, 40.0, axis="y", component="x")
    X = np.random.default_rng(0).uniform(0, 100, (50, 2))
    u = s(X)
    np.testing.assert_allclose(u[:, 0], 0.8 * np.sin(2 * np.pi * X[:, 1] / 40.0), atol=1e-15)
    np.testing.assert_array_equal(u[:, 1], 0.0)
    grad = s.gradient(X)
    np.testing.assert_allclose(
        grad[:, 0, 1], 0.8 * 2 * np.pi / 40.0 * np.cos(2 * np.pi * X[:, 1] / 40.0), atol=1e-15
    )
    assert np.all(grad[:, [0, 1, 1], [0, 0, 1]] == 0.0)
    # Central differences (h = 1e-3 px) reproduce the analytic gradient.
    numeric = syn.FunctionField(s).gradient(X)
    np.testing.assert_allclose(numeric, grad, atol=1e-8)
    analytic = syn.FunctionField(s, gradient=s.gradient)
    np.testing.assert_array_equal(analytic.gradient(X), grad)
    np.testing.assert_array_equal(analytic(X), u)


def test_truth_is_field_at_points():
    f = syn.uniaxial(0.02, 0.25, center=(32.0, 32.0))
    pts = np.array([[0.0, 0.0], [64.0, 10.0]])
    np.testing.assert_array_equal(syn.truth(f, pts), f(pts))
    np.testing.assert_array_equal(syn.truth(None, pts), np.zeros((2, 2)))


# ---------------------------------------------------------------- rendering


def test_integer_translation_is_exact_shift():
    shape = (96, 112)
    p = syn.speckle_pattern(shape, seed=3)
    ref = syn.render(p, shape, bits=None)
    cur = syn.render(p, shape, syn.Translation(3, -2), bits=None)
    # cur(x, y) = ref(x - 3, y + 2), i.e. cur[r, c] = ref[r + 2, c - 3].
    np.testing.assert_allclose(cur[: shape[0] - 2, 3:], ref[2:, : shape[1] - 3], rtol=0, atol=1e-9)
    assert np.abs(cur - ref).max() > 10  # it did move


def test_render_matches_continuous_model():
    shape = (36, 44)
    p = syn.speckle_pattern(shape, seed=4, margin=14.0)
    pts = pixel_grid(shape)
    # Sub-pixel translation: exactly the reference model at x - t.
    t = np.array([0.37, -0.21])
    cur = syn.render(p, shape, syn.Translation(*t), bits=None)
    model = syn.model_intensity(p, pts - t).reshape(shape)
    np.testing.assert_allclose(cur, model, rtol=0, atol=1e-9)
    # General affine field with shear: same model evaluated at the pixels.
    f = syn.Affine([[0.05, 0.2], [-0.1, 0.03]], translation=(1.3, -0.4), center=(22.0, 18.0))
    cur = syn.render(p, shape, f, bits=None)
    np.testing.assert_allclose(cur, syn.model_intensity(p, pts, f).reshape(shape), atol=1e-9)


def test_subpixel_translation_recovered_by_correlation():
    ref, cur = syn.pair((256, 256), syn.Translation(0.37, 0.0), noise=1.0, seed=0)
    window = np.s_[64:192, 64:192]
    ux, uy = correlation_shift(ref[window].astype(float), cur[window].astype(float))
    assert abs(ux - 0.37) < 0.02
    assert abs(uy) < 0.02


def test_blob_moves_to_displaced_centre_with_deformed_shape():
    # One faint blob (no saturation) under a strong oblique uniaxial strain.
    f = syn.uniaxial(0.2, 0.3, center=(30.0, 30.0), angle=30.0)
    c = np.array([31.3, 28.6])
    blob = syn.SpecklePattern([c], [2.5], [1e-4])
    img = syn.render(blob, (64, 64), f, background=0.0, contrast=1.0, bits=None)
    w = (img / img.sum()).ravel()
    pts = pixel_grid((64, 64))
    centroid = w @ pts
    np.testing.assert_allclose(centroid, c + f(c), atol=1e-3)
    d = pts - centroid
    cov = (w[:, None] * d).T @ d
    F = np.eye(2) + f.gradient(c)
    S = 2.5**2 * F @ F.T + np.eye(2) / 12.0
    np.testing.assert_allclose(cov, S, rtol=0.02)  # truncation at 4 sigma shrinks it by ~1 %


def test_output_dtype_and_range():
    shape = (64, 64)
    p = syn.speckle_pattern(shape, seed=5)
    img8 = syn.render(p, shape, noise=2.0, seed=1)
    assert img8.dtype == np.uint8 and img8.shape == shape
    assert 30 <= img8.min() and img8.max() <= 230
    clipped = syn.render(p, shape, gain=3.0, bits=8)
    assert clipped.max() == 255 and (clipped == 255).mean() > 0.1
    img16 = syn.render(p, shape, background=1000.0, contrast=50000.0, bits=16)
    assert img16.dtype == np.uint16 and img16.max() > 255 and img16.min() >= 1000
    img12 = syn.render(p, shape, background=0.0, contrast=1e5, bits=12)
    assert img12.dtype == np.uint16 and img12.max() == 4095
    real = syn.render(p, shape, bits=None)
    assert real.dtype == np.float64 and np.any(real != np.round(real))
    np.testing.assert_array_equal(
        img8.astype(float), syn.render(p, shape, noise=2.0, seed=1, dtype=np.float64)
    )
    assert syn.render(p, shape, bits=None, dtype=np.float32).dtype == np.float32
    np.testing.assert_array_equal(syn.render(p, shape, bits=8), np.clip(np.rint(real), 0, 255))
    # Soft saturation keeps even a dense pattern within [background, background + contrast].
    dense = syn.speckle_pattern(shape, density=4.0, seed=6)
    img = syn.render(dense, shape, bits=None)
    assert img.min() >= 40.0 and img.max() <= 220.0 and img.max() > 219.0


def test_gain_and_offset():
    shape = (48, 48)
    p = syn.speckle_pattern(shape, seed=7)
    base = syn.render(p, shape, bits=None)
    np.testing.assert_allclose(
        syn.render(p, shape, gain=1.5, offset=-12.0, bits=None), 1.5 * base - 12.0, atol=1e-12
    )


@pytest.mark.parametrize("bits, expected", [(None, 3.0), (8, math.sqrt(9.0 + 1.0 / 12.0))])
def test_noise_standard_deviation(bits, expected):
    shape = (256, 256)
    flat = syn.render(
        syn.speckle_pattern(shape),
        shape,
        background=100.0,
        contrast=0.0,
        noise=3.0,
        bits=bits,
        seed=11,
    )
    assert abs(flat.mean() - 100.0) < 0.05
    assert abs(flat.std() - expected) < 0.03 * expected
    again = syn.render(
        syn.speckle_pattern(shape),
        shape,
        background=100.0,
        contrast=0.0,
        noise=3.0,
        bits=bits,
        seed=11,
    )
    np.testing.assert_array_equal(flat, again)


def test_empty_and_custom_patterns():
    empty = syn.SpecklePattern(np.zeros((0, 2)), [], [])
    np.testing.assert_array_equal(syn.render(empty, (8, 9), bits=None), np.full((8, 9), 40.0))
    # Dark speckles: negative contrast, still bounded by the soft saturation.
    p = syn.speckle_pattern((32, 32), density=3.0, seed=1)
    dark = syn.render(p, contrast=-200.0, background=230.0, bits=None)
    assert dark.max() <= 230.0 and dark.min() >= 30.0 and dark.min() < 31.0
    with pytest.raises(ValueError):
        syn.SpecklePattern([[0.0, 0.0]], [1.0], [-1.0])


def test_rejects_bad_arguments():
    p = syn.speckle_pattern((16, 16))
    with pytest.raises(ValueError):
        syn.render(p, (16, 16), bits=17)
    with pytest.raises(ValueError):
        syn.render(p, (16, 16), noise=-1.0)
    with pytest.raises(ValueError):
        syn.speckle_pattern((0, 16))
    with pytest.raises(ValueError):
        syn.Sinusoid(1.0, 10.0, axis="z")


# ---------------------------------------------------------------- convenience


def test_pair_shares_pattern_with_independent_noise():
    ref, cur = syn.pair((128, 128), None, noise=2.0, bits=None, seed=3)
    diff = cur - ref
    assert abs(diff.std() - 2.0 * math.sqrt(2.0)) < 0.15  # same pattern, independent noise
    ref2, cur2 = syn.pair((128, 128), None, noise=2.0, bits=None, seed=3)
    np.testing.assert_array_equal(ref, ref2)
    np.testing.assert_array_equal(cur, cur2)
    ref3, _ = syn.pair((128, 128), None, noise=2.0, bits=None, seed=4)
    assert np.abs(ref3 - ref).max() > 50
    # gain/offset change the current image only.
    _, lit = syn.pair((128, 128), None, noise=0.0, bits=None, seed=3, gain=1.2, offset=5.0)
    ref0, cur0 = syn.pair((128, 128), None, noise=0.0, bits=None, seed=3)
    np.testing.assert_array_equal(ref0, cur0)
    np.testing.assert_allclose(lit, 1.2 * ref0 + 5.0, atol=1e-12)


def test_pair_matches_sequence_frames():
    f = syn.Translation(1.25, 0.5)
    ref, cur = syn.pair((64, 64), f, seed=9)
    frames = list(syn.sequence((64, 64), [None, f], seed=9))
    np.testing.assert_array_equal(frames[0], ref)
    np.testing.assert_array_equal(frames[1], cur)


def test_sequence_is_lazy_and_follows_fields():
    shape = (64, 64)
    fields = (syn.Translation(float(k), 0.0) if k else None for k in range(4))
    frames = syn.sequence(shape, fields, noise=0.0, bits=None, seed=2)
    assert not isinstance(frames, (list, tuple))
    frames = list(frames)
    assert len(frames) == 4
    for k in range(1, 4):  # frame k is frame 0 shifted right by k pixels
        np.testing.assert_allclose(frames[k][:, k:], frames[0][:, : 64 - k], atol=1e-9)
    p = syn.speckle_pattern(shape, seed=1)
    (only,) = syn.sequence(shape, [None], pattern=p, noise=0.0, bits=None)
    np.testing.assert_array_equal(only, syn.render(p, shape, bits=None))


def test_large_render_runs():
    shape = (2048, 2048)
    p = syn.speckle_pattern(shape, seed=0)
    img = syn.render(p, shape, syn.uniaxial(0.01, 0.3, center=(1023.5, 1023.5)), noise=1.0, seed=0)
    assert img.shape == shape and img.dtype == np.uint8
    # Uniformly covered: every 256x256 tile has about the same mean grey level.
    tiles = img.reshape(8, 256, 8, 256).mean(axis=(1, 3))
    assert 100 < tiles.min() and tiles.max() - tiles.min() < 10
