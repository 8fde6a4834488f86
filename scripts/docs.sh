#!/usr/bin/env bash
# Builds the documentation site (Sphinx: docs/, API reference from the installed package's
# docstrings) with every warning an error. Reads every page afresh (-E), so a warning is never
# hidden by a cached page. Needs .venv with the [docs] extra (scripts/install.sh --dev).
# Usage: bash scripts/docs.sh [OUTDIR]    (default build/docs/html; PYTHON=... picks the interpreter)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-build/docs/html}
start=$(date +%s)
"${PYTHON:-.venv/bin/python}" -m sphinx -b html -E -W --keep-going -q -d "$out/../doctrees" docs "$out"
echo "documentation built in $(( $(date +%s) - start )) s: $out/index.html"
