#!/usr/bin/env bash
# Installs everything (see install.sh --dev), then runs the whole test suite: the C++ tests
# (GoogleTest through ctest), the same tests and a small Python workload under ASan + UBSan
# (scripts/sanitize.sh), a brief run of the C++ search benchmark, and the Python tests.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --dev
bash scripts/cpp_tests.sh
bash scripts/sanitize.sh
if [[ -x bench/run_cpp_bench.sh ]]; then
  bash bench/run_cpp_bench.sh --benchmark_min_time=0.01
fi
.venv/bin/python -m pytest -q
