#!/usr/bin/env bash
# Configure (Release, Ninja), build and run the C++ micro-benchmarks of the search kernel.
#   bench/run_cpp_bench.sh                               # full run
#   bench/run_cpp_bench.sh --benchmark_min_time=0.05     # brief run (CI)
#   bench/run_cpp_bench.sh --benchmark_filter=Csm --benchmark_format=json
# Extra arguments go to the benchmark binary. libbenchmark 1.7.x takes --benchmark_min_time as a
# plain number of seconds; 1.8+ also accepts "0.05s" (and "100x" iterations). A trailing "s" is
# stripped here when the installed library is older than 1.8, so either spelling works.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${OPTISTRAIN_BENCH_BUILD_DIR:-$root/build/bench}"

cmake -S "$root" -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
  -DOPTISTRAIN_BUILD_PYTHON=OFF -DOPTISTRAIN_BUILD_TESTS=OFF -DOPTISTRAIN_BUILD_BENCH=ON >/dev/null
cmake --build "$build" --target bench_search

version="$(cat "$build/bench/benchmark_version.txt" 2>/dev/null || true)"  # written by bench/CMakeLists.txt
older_than_1_8() { [[ -n "$version" && "$(printf '%s\n1.8\n' "$version" | sort -V | head -1)" != "1.8" ]]; }
args=()
for a in "$@"; do
  if [[ "$a" =~ ^--benchmark_min_time=([0-9.]+)s$ ]] && older_than_1_8; then
    a="--benchmark_min_time=${BASH_REMATCH[1]}"
  fi
  args+=("$a")
done

exec "$build/bench/bench_search" "${args[@]+"${args[@]}"}"
