#!/usr/bin/env bash
# Regenerates python/optistrain/_core.pyi, the typed interface of the C++ extension, from the built
# module (pybind11-stubgen). Run it after changing a binding; tests/test_settings.py fails while
# the stub and the module disagree.
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python -m pip install -q pybind11-stubgen
tmp="$(mktemp -d)"
.venv/bin/pybind11-stubgen optistrain._core -o "$tmp"
cp "$tmp/optistrain/_core.pyi" python/optistrain/_core.pyi
rm -rf "$tmp"
echo "python/optistrain/_core.pyi regenerated"
