#!/usr/bin/env bash
# Builds the C++ core and its GoogleTest suite in build/cpp-tests (Release, Ninja, no Python
# module) and runs it with ctest. Works from any directory; exits non-zero on any failure.
# Extra arguments are passed to ctest (e.g. -R Csm, -V).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${root}/build/cpp-tests"
jobs="$(nproc 2>/dev/null || echo 2)"

cmake -S "${root}" -B "${build}" -G Ninja \
  -DCMAKE_BUILD_TYPE=Release \
  -DOPTISTRAIN_BUILD_PYTHON=OFF \
  -DOPTISTRAIN_BUILD_TESTS=ON
cmake --build "${build}" --parallel "${jobs}"
cd "${build}"
ctest --output-on-failure --parallel "${jobs}" "$@"
