#!/usr/bin/env python3
"""Runs a bench script against another build of optistrain, for before/after comparisons on the same
machine in the same session: ``python bench/with_package.py PKG bench/bench_refine.py --speed``
imports ``PKG/optistrain`` (a copy of ``python/optistrain`` of that version with its built
``_core*.so`` beside it) instead of the installed package. The script itself is this version's, so
it must use only what both versions have (bench_refine's ``--speed`` uses the public ``match`` and
``refine_icgn``).

A build of commit C, for example::

    git archive C | tar -x -C /tmp/old
    cmake -S /tmp/old -B /tmp/old/build -G Ninja -DCMAKE_BUILD_TYPE=Release \\
        -Dpybind11_DIR=$(python -m pybind11 --cmakedir) -DPython_EXECUTABLE=$(which python)
    cmake --build /tmp/old/build
    mkdir /tmp/oldpkg && cp -r /tmp/old/python/optistrain /tmp/oldpkg/ && cp /tmp/old/build/cpp/_core*.so /tmp/oldpkg/optistrain/
"""

from __future__ import annotations

import runpy
import sys

if __name__ == "__main__":
    if len(sys.argv) < 3:
        raise SystemExit("usage: python bench/with_package.py PKG SCRIPT [ARGS...]  (PKG/optistrain is imported)")
    pkg = sys.argv[1]
    # The editable install's import hook would serve the installed package before sys.path.
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__]
    sys.path.insert(0, pkg)
    import optistrain

    if not optistrain.__file__.startswith(pkg):
        raise SystemExit(f"optistrain came from {optistrain.__file__}, not from {pkg}")
    print(f"optistrain from {optistrain.__file__}")
    sys.argv = sys.argv[2:]
    runpy.run_path(sys.argv[0], run_name="__main__")
