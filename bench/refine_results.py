#!/usr/bin/env python3
"""How much a change moves IC-GN's results: ``python bench/refine_results.py save A.npz`` with one build
(``bench/with_package.py PKG bench/refine_results.py save A.npz`` for another), then ``save B.npz`` with
the other and ``compare A.npz B.npz``. Cases: ``match(block=32, step=16, refine="icgn", outliers=None,
smooth=0)`` with each shape (affine, auto, quadratic) on a 2048² translation, a 2° rotation and a
sinusoidal field (512²), noise sigma 1 GL; ``save`` prints each case's valid fraction and RMS error
against the exact field, ``compare`` the status changes, the largest displacement change (px) over the
points valid in both, how many points moved by more than 1e-6 px and whether the arrays are bit-identical.
"""

from __future__ import annotations

import sys

import numpy as np

import optistrain
from optistrain import synthetic

CASES = {"translation2048": (synthetic.Translation(5.3, -2.7), (2048, 2048), 16),
         "rotation512": (synthetic.rotation(2.0, center=(255.5, 255.5)), (512, 512), 8),
         "sinusoid512": (synthetic.Sinusoid(2.0, 60.0, axis="x", component="y"), (512, 512), 8)}
SHAPES = ("affine", "auto", "quadratic")


def save(path: str) -> None:
    out = {}
    for name, (field, size, search) in CASES.items():
        ref, cur = synthetic.pair(size, field=field, noise=1.0, seed=5)
        for shape in SHAPES:
            f = optistrain.match(ref, cur, block=32, step=16, search=search, outliers=None, smooth=0, refine="icgn",
                                 shape=shape)
            key = f"{name}_{shape}"
            out[key + "_u"], out[key + "_status"], out[key + "_iterations"] = f.u, f.status, f.iterations
            ok = f.status == 0
            err = f.u[ok] - synthetic.truth(field, f.points[ok])
            print(f"{key}: valid {ok.mean():.4f}, RMS {np.sqrt(np.mean(np.sum(err ** 2, axis=1))):.5f} px")
    np.savez(path, **out)


def compare(path_a: str, path_b: str) -> None:
    a, b = np.load(path_a), np.load(path_b)
    for key in (k[:-2] for k in a.files if k.endswith("_u")):
        sa, sb = a[key + "_status"], b[key + "_status"]
        both = (sa == 0) & (sb == 0)
        d = np.max(np.abs(a[key + "_u"] - b[key + "_u"]), axis=1)[both]
        print(f"{key}: status differs at {int(np.sum(sa != sb))} of {len(sa)}, max |du| {d.max() if d.size else 0:.2g} px, "
              f"{int(np.sum(d > 1e-6))} points beyond 1e-6 px, iterations differ at "
              f"{int(np.sum(a[key + '_iterations'] != b[key + '_iterations']))}, bit-identical "
              f"{np.array_equal(a[key + '_u'], b[key + '_u'])}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "save":
        save(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit("usage: refine_results.py save PATH | compare A.npz B.npz")
