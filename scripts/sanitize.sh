#!/usr/bin/env bash
# Builds the C++ core, its GoogleTest suite and the Python extension with AddressSanitizer and
# UndefinedBehaviorSanitizer (build/sanitize: -O1, every report fatal), runs the GoogleTest suite,
# then a small Python workload over the sanitized extension (scripts/sanitize_workload.py: match,
# propagate, track, IC-GN, strain, and the hostile inputs that once crashed or overflowed).
# Exits non-zero on any sanitizer report or failure. Needs the .venv of scripts/install.sh --dev.
# Extra arguments go to ctest (e.g. -R Csm).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${root}/build/sanitize"
python="${root}/.venv/bin/python"
jobs="$(nproc 2>/dev/null || echo 2)"

# float-cast-overflow is not part of GCC's "undefined" group; a double -> int conversion out of
# range (a huge centre, a NaN) is exactly the kind of fault this build exists to catch. The kernels
# are built once (OPTISTRAIN_NO_CLONES: the AVX-512/AVX2 clones are the same source) and at -O1,
# which keeps the build to ~4 CPU minutes (-O0 builds no faster and runs the tests 6x slower).
flags="-fsanitize=address,undefined,float-cast-overflow -fno-sanitize-recover=all -fno-omit-frame-pointer -DOPTISTRAIN_NO_CLONES"
cmake -S "${root}" -B "${build}" -G Ninja \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1" \
  -DCMAKE_CXX_FLAGS="${flags}" \
  -DCMAKE_EXE_LINKER_FLAGS="-fsanitize=address,undefined,float-cast-overflow" \
  -DCMAKE_MODULE_LINKER_FLAGS="-fsanitize=address,undefined,float-cast-overflow" \
  -DOPTISTRAIN_BUILD_TESTS=ON -DOPTISTRAIN_BUILD_PYTHON=ON \
  -DPython_EXECUTABLE="${python}" -Dpybind11_DIR="$("${python}" -m pybind11 --cmakedir)" >/dev/null
cmake --build "${build}" --parallel "${jobs}"

# (detect_stack_use_after_return stays off: its fake stack frames break the 32-byte alignment of the
# correlation kernel's vector locals, a false SEGV.)
export ASAN_OPTIONS="halt_on_error=1"
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1"
(cd "${build}" && ctest --output-on-failure --parallel "${jobs}" "$@")

# The Python workload: the package's sources with the sanitized extension beside them. CPython
# keeps much of its memory until exit by design, so leak detection is off there; the ASan runtime
# must be loaded before the interpreter, and libstdc++ with it (python does not link it, and ASan's
# __cxa_throw interceptor needs the real one at start-up).
site="${build}/site/optistrain"
rm -rf "${site}" && mkdir -p "${site}"
cp -r "${root}"/python/optistrain/. "${site}/"   # the whole package, its layers included
cp "${build}"/cpp/_core*.so "${site}/"
ASAN_OPTIONS="${ASAN_OPTIONS}:detect_leaks=0" LD_PRELOAD="$(g++ -print-file-name=libasan.so):$(g++ -print-file-name=libstdc++.so)" \
  OMP_NUM_THREADS=2 "${python}" "${root}/scripts/sanitize_workload.py" "${build}/site"
