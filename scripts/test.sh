#!/usr/bin/env bash
# Installs everything (see install.sh --dev), then runs the whole test suite: the C++ tests
# (GoogleTest through ctest), the same tests and a small Python workload under ASan + UBSan
# (scripts/sanitize.sh), a brief run of the C++ search benchmark, the documentation build
# (warnings are errors), the Python tests, and the wheel check (build, repair, install and test
# the wheel of every declared CPython in a fresh venv: scripts/wheels.sh). Prints each step's time.
set -euo pipefail
cd "$(dirname "$0")/.."
timings=()
step() {
  local name=$1 start=$SECONDS
  shift
  echo "== $name"
  "$@"
  timings+=("$(printf '%-28s %5d s' "$name" $(( SECONDS - start )))")
}
step "install (install.sh --dev)" bash scripts/install.sh --dev
step "C++ tests" bash scripts/cpp_tests.sh
step "sanitizers (sanitize.sh)" bash scripts/sanitize.sh
if [[ -x bench/run_cpp_bench.sh ]]; then
  step "C++ benchmark (brief)" bash bench/run_cpp_bench.sh --benchmark_min_time=0.01
fi
step "docs (scripts/docs.sh)" bash scripts/docs.sh build/docs/html
# tests/test_docs.py checks the site just built instead of building it again.
step "Python tests" env OPTISTRAIN_DOCS_HTML="$PWD/build/docs/html" .venv/bin/python -m pytest -q
step "wheels (scripts/wheels.sh)" bash scripts/wheels.sh
echo
echo "== step times"
printf '%s\n' "${timings[@]}"
echo "total                        $SECONDS s"
