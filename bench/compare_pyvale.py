#!/usr/bin/env python3
"""Side-by-side accuracy and time of optistrain's IC-GN refinement and pyvale's 2D DIC on
identical synthetic image pairs with exact ground truth.

The cases are those of ``bench/bench_refine.py`` (``accuracy()``): the project generator
(``optistrain.synthetic.pair``), noise sigma = 1 GL added to both images, 8-bit; a sub-pixel sweep
(11 shifts s = 0, 0.1, ..., 1 px along (1, 0.3), 320 x 320 px), a lighting change (gain 0.7 /
offset 25, shift (0.4, 0.12), 2 pairs), 1 % uniaxial strain (Poisson 0.3) and a 2 degree rotation
(512 x 512 px, both about (255.5, 255.5)), plus an integer-shift pair (3, -2) that checks the
coordinate and sign conventions of both tools first.

Every pair is written to a temporary folder as uncompressed 8-bit TIFF. optistrain runs in this
process on the same arrays (``optistrain.match(..., refine="icgn", outliers=None, smooth=0)``);
pyvale runs on the TIFF files in a separate interpreter (its own virtual environment, because it
pulls vtk, PyQt6 and opencv-python) through this same file in ``--worker`` mode, which needs only
numpy and pyvale and writes the result points and displacements to .npz files.

Both tools are scored with the same metric against the exact field evaluated at each tool's own
points: the error vector ``u_measured - u_true(X)`` (Lagrangian, X = the reference subset centre),
vector RMS over the valid points (per component = RMS / sqrt(2)), mean error (bias) and count.
Two point sets are reported: each tool's own valid points, and the "interior" ones, whose 33 x 33
reference subset mapped by the true field stays at least 2 px inside the image (pyvale's grid starts
at the image border, optistrain's keeps a margin, so the own-valid sets differ near the edges).

Run ``python bench/compare_pyvale.py`` (``--pyvale-python`` defaults to /tmp/pvenv/bin/python);
results are copied to bench/results/pyvale.md by hand.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

# pyvale settings. pyvale only allows odd subset sizes for its iterative (non FFT-only) methods,
# so 31 and 33 px bracket optistrain's 32 px block. "defaults" keeps every library default except
# max_displacement (default 64; 16 here, the same as optistrain's default search of +-16 px; it only
# sizes the FFT windows of the initial guess).
PYVALE_COMMON = dict(subset_step=16, correlation_criteria="ZNSSD", shape_function="AFFINE",
                     interpolation_routine="BSPLINE", method="MULTIWINDOW_RG", max_displacement=16,
                     max_iterations=40, precision=0.001)
PYVALE_CONFIGS = {
    # library defaults: Gaussian image prefilter kernel 5, sigma 1 on both images; ZNCC >= 0.9
    "pyvale 31 (defaults: prefilter k5 s1)": dict(subset_size=31, threshold=0.9,
                                                  image_filter_kernel=5, image_filter_sigma=1.0),
    "pyvale 33 (defaults: prefilter k5 s1)": dict(subset_size=33, threshold=0.9,
                                                  image_filter_kernel=5, image_filter_sigma=1.0),
    # matched to optistrain: no image prefilter, acceptance ZNCC >= 0.5 (optistrain min_zncc)
    "pyvale 31 (no prefilter)": dict(subset_size=31, threshold=0.5, image_filter_kernel=1),
    "pyvale 33 (no prefilter)": dict(subset_size=33, threshold=0.5, image_filter_kernel=1),
}

INTERIOR_HALF = 16.5   # half side of a 33 px subset, px
INTERIOR_MARGIN = 2.0  # px


# --------------------------------------------------------------------------------------------
# worker (runs in the pyvale interpreter: numpy + pyvale only)
# --------------------------------------------------------------------------------------------

def worker(manifest_path: str) -> int:
    from pyvale import dic

    jobs = json.loads(Path(manifest_path).read_text())
    for job in jobs:
        out = Path(job["outdir"])
        out.mkdir(parents=True, exist_ok=True)
        shape = tuple(job["shape"])
        roi = np.ones(shape, dtype=bool)
        walls = []
        for _ in range(job["repeats"]):  # same output file each time; the run is deterministic
            t0 = time.perf_counter()
            dic.calculate_2d(reference=Path(job["ref"]), deformed=[Path(job["cur"])], roi_mask=roi,
                             seed=[shape[1] // 2, shape[0] // 2], output_basepath=str(out),
                             output_binary=False, output_below_threshold=False, print_level=0,
                             **job["settings"])
            walls.append(time.perf_counter() - t0)
        wall = min(walls)
        csvs = sorted(out.glob("*.csv"))
        if len(csvs) != 1:
            raise RuntimeError(f"expected one result file in {out}, found {csvs}")
        d = np.genfromtxt(csvs[0], delimiter=",", skip_header=1)
        # columns: subset_x, subset_y, disp_u, disp_v, disp_mag, converged, cost_zncc, ftol, xtol, num_iter
        np.savez(job["result"], x=d[:, 0], y=d[:, 1], u=d[:, 2], v=d[:, 3], converged=d[:, 5],
                 cost=d[:, 6], niter=d[:, 9], wall=wall)
        print(f"{job['result']}: {len(d)} points, {wall:.3f} s", flush=True)
    return 0


# --------------------------------------------------------------------------------------------
# main (system python, optistrain)
# --------------------------------------------------------------------------------------------

def pyvale_prefilter(img: np.ndarray, kernel: int = 5, sigma: float = 1.0) -> np.ndarray:
    """pyvale's image prefilter (dic/cpp/dicfilter.cpp): separable Gaussian, float32, clamped edges."""
    r = kernel // 2
    k = np.exp(-(np.arange(-r, r + 1) ** 2) / np.float32(2 * sigma * sigma)).astype(np.float32)
    k /= k.sum()
    a = img.astype(np.float32)
    p = np.pad(a, ((0, 0), (r, r)), mode="edge")
    a = sum(k[i] * p[:, i:i + a.shape[1]] for i in range(kernel))
    p = np.pad(a, ((r, r), (0, 0)), mode="edge")
    return sum(k[i] * p[i:i + a.shape[0], :] for i in range(kernel)).astype(np.float32)


def build_cases(quick: bool):
    """(name, [(shape, field, seed, gain, offset, search)]) as in bench_refine.accuracy()."""
    from optistrain import synthetic

    shifts = np.linspace(0.0, 1.0, 6 if quick else 11)
    c = (255.5, 255.5)
    return [
        ("integer shift (3, -2) [convention check]", [((320, 320), synthetic.Translation(3.0, -2.0), 1, 1.0, 0.0, 4)]),
        ("sub-pixel sweep s=0..1 px along (1, 0.3)",
         [((320, 320), synthetic.Translation(s, 0.3 * s), 100 + i, 1.0, 0.0, 4) for i, s in enumerate(shifts)]),
        # bench_refine.case_errors pops gain/offset inside its seed loop, so there only seed 1 gets
        # gain 0.7/offset 25 and seed 2 gets 1/0; here both pairs get the lighting change.
        ("gain 0.7 / offset 25, shift (0.4, 0.12)",
         [((320, 320), synthetic.Translation(0.4, 0.12), s, 0.7, 25.0, 4) for s in (1, 2)]),
        ("1 % uniaxial strain (nu 0.3)", [((512, 512), synthetic.uniaxial(0.01, 0.3, center=c), 5, 1.0, 0.0, 8)]),
        ("2 deg rotation", [((512, 512), synthetic.rotation(2.0, center=c), 5, 1.0, 0.0, 8)]),
    ]


def interior(field, points, shape) -> np.ndarray:
    """Points whose 33 x 33 reference subset, mapped by the true field, stays 2 px inside the image."""
    from optistrain import synthetic

    h, w = shape
    ok = np.ones(len(points), bool)
    for dx in (-INTERIOR_HALF, INTERIOR_HALF):
        for dy in (-INTERIOR_HALF, INTERIOR_HALF):
            corner = points + [dx, dy]
            for q in (corner, corner + synthetic.truth(field, corner)):  # reference and current
                ok &= (q[:, 0] >= INTERIOR_MARGIN - 0.5) & (q[:, 0] <= w - 0.5 - INTERIOR_MARGIN)
                ok &= (q[:, 1] >= INTERIOR_MARGIN - 0.5) & (q[:, 1] <= h - 0.5 - INTERIOR_MARGIN)
    return ok


class Tally:
    """Errors, interior flags, per-pair mean errors and time of one tool on one case."""

    def __init__(self):
        self.err, self.inner, self.pair_bias, self.wall, self.total = [], [], [], 0.0, 0

    def add(self, err, inner, wall, total):
        self.err.append(err)
        self.inner.append(inner)
        self.pair_bias.append(err[inner].mean(axis=0) if inner.any() else np.full(2, np.nan))
        self.wall += wall
        self.total += total

    def stats(self, which: str):
        e = np.concatenate(self.err)
        if which == "interior":
            e = e[np.concatenate(self.inner)]
        if len(e) == 0:
            return dict(n=0, rms=np.nan, comp=np.nan, rx=np.nan, ry=np.nan, bx=np.nan, by=np.nan, maxbias=np.nan)
        r = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
        return dict(n=len(e), rms=r, comp=r / np.sqrt(2), rx=float(np.sqrt(np.mean(e[:, 0] ** 2))),
                    ry=float(np.sqrt(np.mean(e[:, 1] ** 2))), bx=float(e[:, 0].mean()), by=float(e[:, 1].mean()),
                    maxbias=float(np.nanmax(np.abs(np.array(self.pair_bias)))))


def check_pyvale(python: str) -> tuple[bool, str]:
    """(True, pyvale version) or (False, why not)."""
    if not Path(python).exists():
        return False, f"interpreter {python} does not exist"
    r = subprocess.run([python, "-c", "import importlib.metadata as m, pyvale.dic; print(m.version('pyvale'))"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        return False, f"{python} cannot import pyvale.dic:\n{r.stderr.strip()[-2000:]}"
    return True, r.stdout.strip().splitlines()[-1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pyvale-python", default="/tmp/pvenv/bin/python",
                    help="interpreter of a virtual environment with pyvale installed")
    ap.add_argument("--quick", action="store_true", help="6 sweep shifts instead of 11")
    ap.add_argument("--keep", action="store_true", help="keep the temporary image/result folder")
    ap.add_argument("--threads", type=int, default=None,
                    help="threads for both tools (optistrain threads=, pyvale num_threads=); default all CPUs")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per pair and tool; the minimum is reported")
    ap.add_argument("--worker", metavar="MANIFEST", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args.worker)

    found, version = check_pyvale(args.pyvale_python)
    if not found:
        print(f"compare_pyvale: pyvale is not available: {version}\n"
              f"Install it in a separate venv: python -m venv /tmp/pvenv && /tmp/pvenv/bin/pip install pyvale,\n"
              f"or pass --pyvale-python PATH.", file=sys.stderr)
        return 2

    import tifffile

    import optistrain
    from optistrain import synthetic
    sys.path.insert(0, str(HERE))
    from bench_refine import rms  # noqa: F401  (same metric: vector RMS over valid points)

    cases = build_cases(args.quick)
    tmp = Path(tempfile.mkdtemp(prefix="compare_pyvale_"))
    opt_variants = {
        "optistrain 32 (IC-GN affine)": dict(block=32, prefilter=False),
        "optistrain 31": dict(block=31, prefilter=False),
        "optistrain 33": dict(block=33, prefilter=False),
        "optistrain 32 on pyvale-prefiltered images": dict(block=32, prefilter=True),
    }
    tallies = {ci: {k: Tally() for k in list(opt_variants) + list(PYVALE_CONFIGS)} for ci in range(len(cases))}
    jobs, pairs = [], []
    for ci, (name, specs) in enumerate(cases):
        for pi, (shape, field, seed, gain, offset, search) in enumerate(specs):
            ref, cur = synthetic.pair(shape, field=field, noise=1.0, seed=seed, gain=gain, offset=offset)
            assert ref.dtype == np.uint8 and cur.dtype == np.uint8
            rp, cp = tmp / f"c{ci}p{pi}_ref.tif", tmp / f"c{ci}p{pi}_cur.tif"
            tifffile.imwrite(rp, ref)  # uncompressed, lossless
            tifffile.imwrite(cp, cur)
            assert np.array_equal(tifffile.imread(rp), ref) and np.array_equal(tifffile.imread(cp), cur)
            pairs.append((ci, pi, shape, field))
            for k, v in opt_variants.items():
                a, b = (pyvale_prefilter(ref), pyvale_prefilter(cur)) if v["prefilter"] else (ref, cur)
                walls = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    f = optistrain.match(a, b, block=v["block"], step=16, search=search, refine="icgn",
                                         outliers=None, smooth=0, threads=args.threads)
                    walls.append(time.perf_counter() - t0)
                wall = min(walls)
                pts = f.points[f.valid]
                tallies[ci][k].add(f.u[f.valid] - synthetic.truth(field, pts), interior(field, pts, shape),
                                   wall, len(f.points))
            for k, s in PYVALE_CONFIGS.items():
                jobs.append(dict(ref=str(rp), cur=str(cp), shape=list(shape), settings={**PYVALE_COMMON, **s, "num_threads": args.threads},
                                 outdir=str(tmp / f"out_c{ci}p{pi}_{len(jobs)}"), repeats=args.repeats,
                                 result=str(tmp / f"res_c{ci}p{pi}_{len(jobs)}.npz"), key=k, ci=ci, pi=pi))
    manifest = tmp / "manifest.json"
    manifest.write_text(json.dumps(jobs))
    t0 = time.perf_counter()
    r = subprocess.run([args.pyvale_python, str(Path(__file__).resolve()), "--worker", str(manifest)],
                       capture_output=True, text=True)
    worker_wall = time.perf_counter() - t0
    (tmp / "worker.log").write_text(r.stdout + r.stderr)
    if r.returncode != 0:
        print(f"compare_pyvale: the pyvale worker failed (rc {r.returncode}); log in {tmp / 'worker.log'}:\n"
              f"{(r.stdout + r.stderr)[-3000:]}", file=sys.stderr)
        return 3
    fields = {(ci, pi): (shape, field) for ci, pi, shape, field in pairs}
    for job in jobs:
        shape, field = fields[(job["ci"], job["pi"])]
        d = np.load(job["result"])
        pts = np.column_stack([d["x"], d["y"]])
        ok = np.isfinite(d["u"]) & np.isfinite(d["v"])  # pyvale writes NaN below its ZNCC threshold
        u = np.column_stack([d["u"], d["v"]])[ok]
        tallies[job["ci"]][job["key"]].add(u - synthetic.truth(field, pts[ok]), interior(field, pts[ok], shape),
                                           float(d["wall"]), len(pts))

    # convention check on the integer shift: both tools must be right to well under 0.05 px
    conv_ok = True
    for k, t in tallies[0].items():
        s = t.stats("interior")
        if not (s["n"] > 0 and s["rms"] < 0.05):
            conv_ok = False
            print(f"WARNING: convention check failed for {k}: {s}")

    print(f"# compare_pyvale ({datetime.datetime.now().isoformat(timespec='seconds')})")
    print(f"command: {' '.join([Path(sys.executable).name] + sys.argv)}")
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, load average "
          f"{tuple(round(x, 2) for x in os.getloadavg())}; optistrain {getattr(optistrain, '__version__', '?')}, "
          f"pyvale {version} ({args.pyvale_python}); convention check {'passed' if conv_ok else 'FAILED'}")
    print(f"pyvale common settings: {PYVALE_COMMON}")
    for k, s in PYVALE_CONFIGS.items():
        print(f"  {k}: {s}")
    print(f"wall (s): sum over the case's pairs of the fastest of {args.repeats} runs per pair (optistrain.match "
          f"in-process incl. CSM seed + IC-GN; pyvale dic.calculate_2d incl. reading the TIFFs and writing its CSV); "
          f"threads per tool: {args.threads or f'all {os.cpu_count()} CPUs'}")
    print(f"pyvale worker process wall time (interpreter start + import + all cases): {worker_wall:.1f} s")
    for which in ("interior", "own"):
        print()
        print(f"## {'interior points (33 px subset, mapped by the true field, >= 2 px inside the image)' if which == 'interior' else 'all points each tool reports valid'}")
        print()
        print("| case | tool | valid / grid points | vector RMS (px) | per comp. RMS/sqrt2 | RMS x | RMS y | "
              "bias x | bias y | max abs pair bias | wall (s) |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for ci, (name, _) in enumerate(cases):
            for k, t in tallies[ci].items():
                s = t.stats(which)
                print(f"| {name} | {k} | {s['n']} / {t.total} | {s['rms']:.4f} | {s['comp']:.4f} | {s['rx']:.4f} | "
                      f"{s['ry']:.4f} | {s['bx']:+.4f} | {s['by']:+.4f} | {s['maxbias']:.4f} | {t.wall:.3f} |")
    if args.keep:
        print(f"\nimages and pyvale results kept in {tmp}")
    else:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if conv_ok else 1


if __name__ == "__main__":
    sys.exit(main())
