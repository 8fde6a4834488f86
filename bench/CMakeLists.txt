# C++ micro-benchmarks (Google Benchmark): configured by the top-level CMakeLists with
# -DOPTISTRAIN_BUILD_BENCH=ON; see bench/run_cpp_bench.sh and bench/README.md.
find_package(benchmark REQUIRED)

add_executable(bench_search bench_search.cpp)
target_link_libraries(bench_search PRIVATE optistrain_core benchmark::benchmark)
target_compile_options(bench_search PRIVATE -Wall -Wextra)
# run_cpp_bench.sh reads this to spell --benchmark_min_time for the installed version.
file(WRITE "${CMAKE_CURRENT_BINARY_DIR}/benchmark_version.txt" "${benchmark_VERSION}\n")
