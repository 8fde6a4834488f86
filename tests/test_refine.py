"""IC-GN refinement (refine="icgn") against the exact ground truth of the synthetic generator
(block 32, step 16, 8-bit images, noise sigma = 1 grey level in *both* images), raw pointwise values
(outliers=None, smooth=0). The bounds are what the implementation reaches plus a small margin; the
estimated noise floor of a 32 x 32 subset on this pattern is about 0.0058 px (vector RMS), so the
issue's 0.003 px is out of reach here (see bench/results/refine.md)."""

from __future__ import annotations

import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain import Settings
from optistrain.native import core as _core
from optistrain.analysis.refinement import refine_icgn, refine_settings
from conftest import rms

SHIFTS = np.linspace(0.0, 1.0, 11)
RAW = dict(block=32, step=16, outliers=None, smooth=0, refine="icgn")


def errors(field, size=(320, 320), seed=1, search=4, gain=1.0, offset=0.0, **options):
    ref, cur = synthetic.pair(size, field=field, noise=1.0, seed=seed, gain=gain, offset=offset)
    f = optistrain.match(ref, cur, search=search, **{**RAW, **options})
    return f, f.u[f.valid] - synthetic.truth(field, f.points[f.valid])


def test_subpixel_sweep():
    err, plain = [], []
    for i, s in enumerate(SHIFTS):
        field = synthetic.Translation(s, 0.3 * s)
        f, e = errors(field, seed=100 + i)
        assert f.valid.mean() > 0.95
        assert f.iterations[f.valid].mean() < 4
        err.append(e)
        plain.append(errors(field, seed=100 + i, refine=None)[1])
    assert rms(np.concatenate(err)) <= 0.007  # measured 0.0063
    assert rms(np.concatenate(err)) < 0.5 * rms(np.concatenate(plain))


def test_peak_locking_curve_is_flat():
    for i, s in enumerate(SHIFTS[::2]):
        _, e = errors(synthetic.Translation(s, 0.0), size=(448, 448), seed=200 + i)
        bias = e.mean(axis=0)
        assert np.all(np.abs(bias) < 0.001), (s, bias)


def test_brightness_gain_and_offset():
    _, e = errors(synthetic.Translation(0.4, 0.12), gain=0.7, offset=25.0)
    assert rms(e) <= 0.0085  # measured 0.0078: the gain also lowers the current image's contrast-to-noise


@pytest.mark.parametrize("name, field", [
    ("uniform strain 1 %", synthetic.uniaxial(0.01, 0.3, center=(255.5, 255.5))),
    ("rotation 2 deg", synthetic.rotation(2.0, center=(255.5, 255.5))),
])
def test_deformation_and_gradient(name, field):
    f, e = errors(field, size=(512, 512), seed=5, search=8)
    assert f.valid.mean() > 0.7, name
    assert rms(e) <= 0.007, name  # measured 0.0064 (the paper's method: 0.025 and 0.10)
    # the true gradient of these fields is uniform: central differences of the exact field
    p = f.points[f.valid]
    h = 1.0
    gx = (synthetic.truth(field, p + [h, 0]) - synthetic.truth(field, p - [h, 0])) / (2 * h)
    gy = (synthetic.truth(field, p + [0, h]) - synthetic.truth(field, p - [0, h])) / (2 * h)
    true_grad = np.stack([gx, gy], axis=-1)  # [i, j] = du_i / dX_j
    assert f.gradient.shape == (len(f.u), 2, 2)
    np.testing.assert_allclose(np.median(f.gradient[f.valid], axis=0), true_grad[0], atol=2e-4)
    assert np.sqrt(np.mean((f.gradient[f.valid] - true_grad) ** 2)) < 2e-3


def test_quadratic_shape():
    field = synthetic.rotation(2.0, center=(255.5, 255.5))
    f, e = errors(field, size=(512, 512), seed=5, search=8, shape="quadratic")
    assert f.valid.mean() > 0.7
    assert rms(e) <= 0.014  # measured 0.012: 12 parameters fit more noise than 6
    assert f.settings["shape"] == "quadratic"


def test_default_refines_and_the_paper_preset_does_not():
    ref, cur = synthetic.pair((192, 192), field=synthetic.Translation(0.3, 0.1), noise=1.0, seed=4)
    f = optistrain.match(ref, cur, Settings.paper(), block=32, step=16, search=4)
    assert f.gradient is None and f.iterations is None and f.zncc is None
    d = optistrain.match(ref, cur, block=32, step=16, search=4)
    assert d.settings["refine"] == "icgn" and d.iterations is not None
    assert rms(d.u[d.valid] - [0.3, 0.1]) < rms(f.u[f.valid] - [0.3, 0.1]) / 2
    with pytest.raises(ValueError, match="refine"):
        optistrain.match(ref, cur, block=32, step=16, search=4, refine="lk")
    with pytest.raises(ValueError, match="shape"):
        optistrain.match(ref, cur, block=32, step=16, search=4, refine="icgn", shape="cubic")


def test_thread_count_invariance():
    field = synthetic.uniaxial(0.01, 0.3, center=(150.0, 150.0), translation=(1.3, -0.7))
    ref, cur = synthetic.pair((320, 320), field=field, noise=1.0, seed=7)
    one = optistrain.match(ref, cur, search=4, threads=1, **RAW)
    two = optistrain.match(ref, cur, search=4, threads=2, **RAW)
    np.testing.assert_array_equal(one.u, two.u)
    np.testing.assert_array_equal(one.gradient, two.gradient)
    np.testing.assert_array_equal(one.status, two.status)
    np.testing.assert_array_equal(one.iterations, two.iterations)


def _fail_case():
    ref, cur = synthetic.pair((256, 256), field=synthetic.Translation(0.3, 0.2), noise=1.0, seed=3)
    ref, cur = ref.astype(np.float32), cur.astype(np.float32)
    cur[100:160, 100:160] = 128.0  # texture lost in the current image only
    centres = np.array([[128.0, 128.0], [20.5, 60.5], [200.5, 200.5]])
    u = np.array([[0.3, 0.2], [-18.0, 0.2], [0.3, 0.2]])  # the second subset is pushed off the image
    status = np.zeros(3, np.uint8)
    return ref, cur, centres, u, status


def test_fails_safe_and_keeps_the_csm_estimate():
    ref, cur, centres, u, status = _fail_case()
    seed = u.copy()
    grad, iterations, zncc, params = refine_icgn(ref, cur, centres, u, status, refine_settings(32, min_std=0.5))
    spline = _core.BSplineImage(cur)
    seeds = np.zeros((3, 12))
    seeds[:, :2] = seed
    outcome = _core.refine_points(ref, spline, centres, seeds, None, refine_settings(32, min_std=0.5))[3]
    assert list(outcome) == [int(_core.RefineOutcome.low_texture), int(_core.RefineOutcome.outside),
                             int(_core.RefineOutcome.converged)]
    assert list(status) == [int(optistrain.Status.refine_failed)] * 2 + [int(optistrain.Status.ok)]
    np.testing.assert_array_equal(u[:2], seed[:2])
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(grad)) and np.all(np.isfinite(zncc))
    assert np.hypot(*(u[2] - [0.3, 0.2])) < 0.03


def test_textureless_reference_patch_in_match():
    field = synthetic.Translation(0.4, 0.1)
    ref, cur = synthetic.pair((256, 256), field=field, noise=0.0, seed=2)
    ref = ref.astype(np.float32)
    ref[96:160, 96:160] = 100.0
    f = optistrain.match(ref, cur, search=4, **RAW)
    assert np.all(np.isfinite(f.u)) and np.all(np.isfinite(f.gradient))
    flat = np.all(np.abs(f.points - 128) < 16, axis=1)
    assert flat.any() and not f.valid[flat].any()
    # Blocks straddling the patch's edge really see different content in the two images; away
    # from it the refinement is unaffected.
    away = f.valid & np.any(np.abs(f.points - 128) >= 48, axis=1)
    assert away.sum() > 100
    assert rms(f.u[away] - synthetic.truth(field, f.points[away])) < 0.01


def test_bspline_interpolates_the_samples_and_their_slope():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (40, 50)).astype(np.float32)
    b = _core.BSplineImage(img)
    for x, y in ((3, 4), (10, 20), (47, 37)):
        assert b.value_gradient(float(x), float(y))[0] == pytest.approx(img[y, x], abs=2e-3)
    yy, xx = np.mgrid[0:40, 0:50]
    ramp = (2.0 * xx - 0.5 * yy + 7).astype(np.float32)
    v, gx, gy = _core.BSplineImage(ramp).value_gradient(20.3, 11.7)
    assert (v, gx, gy) == pytest.approx((2 * 20.3 - 0.5 * 11.7 + 7, 2.0, -0.5), abs=1e-3)


@pytest.mark.parametrize("shape", ["affine", "quadratic"])
def test_refinement_on_crops_equals_the_whole_images(shape):
    """A rectangle of the coefficients (what one cluster task gets) samples the whole image's values:
    every point it can refine gets the whole images' result bit for bit, the others end outside."""
    field = synthetic.uniaxial(0.01, 0.3, center=(200, 160), translation=(3.3, -2.1))
    ref, cur = (a.astype(np.float32) for a in synthetic.pair((320, 400), field=field, noise=1.0, seed=2))
    whole_spline = _core.BSplineImage(cur, 1)
    ys, xs = np.mgrid[20:300:9, 20:380:9]
    centres = np.c_[xs.ravel(), ys.ravel()].astype(float) + 0.5
    seeds = np.zeros((len(centres), 12))
    seeds[:, :2] = synthetic.truth(field, centres) + 0.3
    s = refine_settings(21, shape=shape, threads=1)
    whole = _core.refine_points(ref, whole_spline, centres, seeds, None, s)
    x0, y0, x1, y1 = 90, 70, 260, 230
    spline = _core.BSplineImage.from_coefficients(np.ascontiguousarray(whole_spline.coefficients[y0:y1, x0:x1]),
                                                 whole_spline.scale, (x0, y0))
    assert (spline.origin, spline.width, spline.height) == ((x0, y0), x1 - x0, y1 - y0)
    assert spline.value_gradient(150.25, 100.75) == whole_spline.value_gradient(150.25, 100.75)
    part = _core.refine_points(np.ascontiguousarray(ref[y0:y1, x0:x1]), spline, centres, seeds, None, s)
    outside = part[3] == int(_core.RefineOutcome.outside)
    # subsets of 21 px (+2 px of gradient stencil) whose centre is well inside the rectangle are refined
    inner = ((centres[:, 0] > x0 + 16) & (centres[:, 0] < x1 - 16) & (centres[:, 1] > y0 + 16)
             & (centres[:, 1] < y1 - 16))
    assert inner.sum() > 100 and not outside[inner].any()
    assert outside[(centres[:, 0] < x0) | (centres[:, 1] > y1)].all()
    for a, b in zip(whole, part):
        assert np.array_equal(a[~outside], b[~outside])
    assert (whole[3][~outside] == int(_core.RefineOutcome.converged)).all()


@pytest.mark.parametrize("kwargs, message", [
    (dict(coefficients=np.zeros((3, 8), np.float32)), "at least 4 x 4"),
    (dict(scale=0.3), "positive power of two"),
    (dict(scale=float("nan")), "positive power of two"),
    (dict(origin=(-1, 0)), "origin must be >= 0"),
])
def test_bspline_from_coefficients_refuses_bad_input(kwargs, message):
    args = dict(coefficients=np.zeros((8, 8), np.float32), scale=1.0, origin=(0, 0), **{})
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        _core.BSplineImage.from_coefficients(args["coefficients"], args["scale"], args["origin"])
    with pytest.raises(TypeError):
        _core.BSplineImage.from_coefficients(np.zeros((8, 8)), 1.0)  # float64: no silent copy


def test_prefilter_on_noisy_low_contrast_images():
    """A dark, low-contrast pair (40 GL speckle contrast, noise 4 GL in both images, like DIC
    Challenge Sample 2): raw IC-GN needs ~20 iterations and scatters more than the CSM seed, because
    the noise dominates the reference gradients; a sigma = 1 px prefilter makes it converge in ~5
    and cuts the error (measured 0.169 -> 0.108 px RMS, CSM 0.133; the noise floor is ~0.1 px)."""
    field = synthetic.Translation(0.35, -0.2)
    ref, cur = synthetic.pair((320, 320), field=field, noise=4.0, seed=4, background=5, contrast=40)
    runs = {}
    from optistrain.analysis.refinement import RefinementWarning

    with pytest.warns(RefinementWarning):
        raw = optistrain.match(ref, cur, search=4, prefilter=0.0, **RAW)
    pre = optistrain.match(ref, cur, search=4, prefilter=1.0, **RAW)
    for pf, f in ((0.0, raw), (1.0, pre)):
        runs[pf] = (f, rms(f.u[f.valid] - synthetic.truth(field, f.points[f.valid])))
    (raw, e_raw), (pre, e_pre) = runs[0.0], runs[1.0]
    assert pre.valid.all() and pre.settings["prefilter"] == 1.0
    assert np.median(pre.iterations) <= 8 < np.median(raw.iterations)
    assert e_pre < 0.75 * e_raw and e_pre < 0.13
    # prefilter = None (the default) measures the noise from IC-GN's ZNCC and chooses the prefilter
    # here: the noise dominates the gradients (ratio > 1), and the result is the prefiltered one.
    auto = optistrain.match(ref, cur, search=4, **RAW)
    assert auto.settings["prefilter"] == 1.0 and auto.settings["noise_ratio"] > 1.0
    assert 3.0 < auto.settings["noise_sigma"] < 5.0   # the 4 GL rendered
    np.testing.assert_array_equal(auto.u, pre.u)


def test_auto_settings_on_a_clean_pair():
    """On a clean pair (noise 1 GL, 180 GL contrast) the defaults measure a noise near the 1 GL
    rendered, keep the images unfiltered, do not smooth everywhere (smooth 0) but smooth where the
    field is flat, which a uniform shift is at every point."""
    field = synthetic.Translation(0.35, -0.2)
    ref, cur = synthetic.pair((256, 256), field=field, noise=1.0, seed=4)
    f = optistrain.match(ref, cur, block=32, step=16, search=4)
    st = f.settings
    assert st["prefilter"] == 0.0 and st["smooth"] == 0.0 and st["noise_ratio"] < 0.05
    assert 0.7 < st["noise_sigma"] < 1.4 and st["noise_displacement"] < 0.01
    assert st["smooth_flat"] == 1.0
    assert rms(f.u - synthetic.truth(field, f.points)) < 0.0077 and f.valid.all()   # README: 0.0051 px (sweep)


@pytest.mark.parametrize("bad", [-0.5, float("nan"), float("inf")])
def test_prefilter_rejects_impossible_sigmas(bad):
    ref, cur = synthetic.pair((96, 96), noise=1.0, seed=1)
    with pytest.raises(ValueError, match="prefilter"):
        optistrain.match(ref, cur, block=32, step=16, search=2, prefilter=bad)
    with pytest.raises(ValueError, match="prefilter"):
        optistrain.track([ref, cur], block=32, step=16, search=2, prefilter=bad, progress=False)


def test_one_gauss_newton_step_equals_a_literal_implementation():
    """One IC-GN step of the affine kernel (moment sums, single-precision taps) against the textbook
    formulas in numpy: J = grad f . dW/dp, H = J^T J, dp = -H^-1 J^T (f~ - |f~|/|g~| g~),
    W <- W o W(dp)^-1, the current image sampled by scipy's cubic B-spline. A wrong Hessian entry or
    parameter order shows up here even where converged results would still agree."""
    from scipy import ndimage

    G = np.array([[0.012, -0.006], [0.004, -0.009]])
    field = synthetic.Affine(G, translation=(3.3, -1.7), center=(128, 128))
    ref, cur = (a.astype(np.float32) for a in synthetic.pair((256, 256), field, noise=1.0, seed=3))
    coef = ndimage.spline_filter(cur.astype(np.float64), order=3, mode="mirror")
    centres = np.array([[x, y] for y in (80.0, 128.0, 170.5) for x in (90.0, 131.0, 160.5)])
    seed_u = synthetic.truth(field, centres) + 0.3
    seed_g = np.array([[0.01, -0.004], [0.003, -0.006]])
    R = ref.astype(np.float64)
    for N in (21, 20):
        u, status = seed_u.copy(), np.zeros(len(centres), np.uint8)
        s = refine_settings(N, tolerance=100.0, max_iterations=1, threads=1)
        _, _, _, params = refine_icgn(ref, cur, centres, u, status, s, gradient=np.repeat(seed_g[None], 9, axis=0))
        for k, (cx, cy) in enumerate(centres):
            x0, y0 = int(np.floor(cx - 0.5 * (N - 1) + 0.5)), int(np.floor(cy - 0.5 * (N - 1) + 0.5))
            jj, ii = np.meshgrid(np.arange(N), np.arange(N))
            X, Y = (x0 + jj).ravel(), (y0 + ii).ravel()
            dx, dy = X - cx, Y - cy
            gx = (R[Y, X - 2] - 8 * R[Y, X - 1] + 8 * R[Y, X + 1] - R[Y, X + 2]) / 12
            gy = (R[Y - 2, X] - 8 * R[Y - 1, X] + 8 * R[Y + 1, X] - R[Y + 2, X]) / 12
            J = np.stack([gx, gx * dx, gx * dy, gy, gy * dx, gy * dy], axis=1)
            ft = R[Y, X] - R[Y, X].mean()
            W = np.array([[1 + seed_g[0, 0], seed_g[0, 1], seed_u[k, 0]],
                          [seed_g[1, 0], 1 + seed_g[1, 1], seed_u[k, 1]], [0, 0, 1]])
            xs = cx + W[0, 0] * dx + W[0, 1] * dy + W[0, 2]
            ys = cy + W[1, 0] * dx + W[1, 1] * dy + W[1, 2]
            g = ndimage.map_coordinates(coef, [ys, xs], order=3, prefilter=False)
            gt = g - g.mean()
            dq = -np.linalg.solve(J.T @ J, J.T @ (ft - np.linalg.norm(ft) / np.linalg.norm(gt) * gt))
            W = W @ np.linalg.inv(np.array([[1 + dq[1], dq[2], dq[0]], [dq[4], 1 + dq[5], dq[3]], [0, 0, 1]]))
            want = [W[0, 2], W[1, 2], W[0, 0] - 1, W[0, 1], W[1, 0], W[1, 1] - 1]
            np.testing.assert_allclose(params[k, :6], want, atol=1e-6, err_msg=f"N={N}, point {k}")


def test_refine_settings_refuse_impossible_values():
    ref, cur = synthetic.pair((128, 128), noise=1.0, seed=1)
    with pytest.raises(ValueError, match="refine_tolerance"):
        optistrain.match(ref, cur, block=32, step=16, search=2, refine="icgn", refine_tolerance=1e-9)
    with pytest.raises(ValueError, match="only applies with refine"):
        optistrain.match(ref, cur, block=32, step=16, search=2, refine=None, shape="quadratic")
    with pytest.raises(ValueError, match="only applies with refine"):
        optistrain.track([ref, cur], block=32, step=16, search=2, refine=None, shape="quadratic", progress=False)


def test_noisy_images_warn_towards_prefilter():
    from optistrain.analysis.refinement import RefinementWarning

    field = synthetic.Translation(0.35, -0.2)
    ref, cur = synthetic.pair((320, 320), field=field, noise=4.0, seed=4, background=5, contrast=40)
    with pytest.warns(RefinementWarning, match="prefilter"):
        optistrain.match(ref, cur, search=4, prefilter=0.0, **RAW)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RefinementWarning)
        optistrain.match(ref, cur, search=4, prefilter=1.0, **RAW)          # the remedy: no warning
        optistrain.match(ref, cur, search=4, **RAW)          # prefilter = None chooses the remedy itself
        clean = synthetic.pair((320, 320), field=field, noise=1.0, seed=4)
        optistrain.match(*clean, search=4, **RAW)                          # clean images: no warning


@pytest.mark.skipif(bool(__import__("os").environ.get("OPTISTRAIN_PORTABLE_KERNELS")),
                    reason="already running the portable kernels")
def test_portable_kernels_pass_the_same_tests():
    """Where the CPU has AVX-512 the affine and quadratic passes run cpp/src/refine/*_avx512.cpp; the
    portable loops (other CPUs) are checked by running the literal-step, sweep, lighting,
    deformation, thread-count and quadratic tests again with OPTISTRAIN_PORTABLE_KERNELS=1 (read
    once, when the core loads)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "OPTISTRAIN_PORTABLE_KERNELS": "1"}
    keys = "literal or sweep or brightness or deformation or thread_count or quadratic"
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", __file__, "-k", keys],
                         env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert " passed" in run.stdout and "skipped" not in run.stdout.split("\n")[-2], run.stdout[-500:]


_QUADRATIC_RUN = """
import sys
import numpy as np
from optistrain import synthetic
from optistrain.analysis.refinement import refine_icgn, refine_settings
field = synthetic.Sinusoid(1.5, 120.0, axis="x", component="y")
ref, cur = (a.astype(np.float32) for a in synthetic.pair((320, 320), field, noise=1.0, seed=8))
c = np.arange(24.0, 300.0, 16.0)
centres = np.stack(np.meshgrid(c, c), -1).reshape(-1, 2)
u, status = synthetic.truth(field, centres) + 0.2, np.zeros(len(centres), np.uint8)
for block in (32, 21):
    s = refine_settings(block, shape="quadratic", threads=2)
    _, it, zncc, params = refine_icgn(ref, cur, centres, u.copy(), status.copy(), s)
    np.save(sys.argv[1] + f"_{block}.npy", np.column_stack([params, it, zncc]))
"""


@pytest.mark.skipif(bool(__import__("os").environ.get("OPTISTRAIN_PORTABLE_KERNELS")),
                    reason="compares against the portable kernels itself")
def test_avx512_second_order_pass_equals_the_portable_one(tmp_path):
    """The AVX-512 quadratic passes (moment sums, single-precision taps) against the portable
    generic 12-parameter loops (OPTISTRAIN_PORTABLE_KERNELS=1), on a curved (sinusoidal) field: the same
    outcomes and iteration counts, parameters within 1e-5 px (measured 4.3e-7 px). On a CPU without
    AVX-512 both runs take the portable loops and agree exactly."""
    import os
    import subprocess
    import sys

    for name, env in (("avx", {}), ("portable", {"OPTISTRAIN_PORTABLE_KERNELS": "1"})):
        run = subprocess.run([sys.executable, "-c", _QUADRATIC_RUN, str(tmp_path / name)],
                             env={**os.environ, **env}, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
    avx512 = _cpu_has_avx512()
    for block in (32, 21):
        a, b = (np.load(tmp_path / f"{name}_{block}.npy") for name in ("avx", "portable"))
        assert (a[:, 12] > 0).mean() > 0.9                     # refined (iterations)
        np.testing.assert_array_equal(a[:, 12], b[:, 12])      # the same iterations
        np.testing.assert_allclose(a[:, :2], b[:, :2], atol=1e-5, rtol=0)
        np.testing.assert_allclose(a[:, 2:6], b[:, 2:6], atol=1e-6, rtol=0)
        np.testing.assert_allclose(a[:, 6:12], b[:, 6:12], atol=1e-7, rtol=0)
        if avx512:   # the variable did select the other path (single- against double-precision taps)
            assert not np.array_equal(a[:, :12], b[:, :12])


def _cpu_has_avx512() -> bool:
    """What the core's dispatch asks for (affine_avx512.cpp: have_avx512), from /proc/cpuinfo."""
    try:
        with open("/proc/cpuinfo") as info:
            flags = next(line for line in info if line.startswith("flags")).split()
    except (OSError, StopIteration):
        return False
    return all(f in flags for f in ("avx512f", "avx512dq", "avx512bw", "avx512vl", "avx2", "fma"))
