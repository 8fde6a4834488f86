cmake_minimum_required(VERSION 3.18...3.31)
project(optistrain LANGUAGES CXX)

option(OPTISTRAIN_BUILD_PYTHON "Build the Python extension module" ON)
option(OPTISTRAIN_BUILD_TESTS "Build the C++ tests (GoogleTest)" OFF)
option(OPTISTRAIN_BUILD_BENCH "Build the C++ benchmarks (Google Benchmark)" OFF)
# Portable by default: the hot kernels carry their own target_clones (AVX-512/AVX2/baseline).
set(OPTISTRAIN_ARCH "" CACHE STRING "Value for -march= (empty: x86-64 baseline, the portable build)")

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)   # the static core is linked into the Python module
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED COMPONENTS CXX)
# Only Ceres' header-only TinySolver is used (per-point 5-parameter fits): no libceres link,
# so the module depends on libgomp alone (see ../shared/docs/toolchain.md, pitfall 1).
find_path(CERES_INCLUDE_DIR ceres/tiny_solver.h REQUIRED)

add_subdirectory(cpp)

if(OPTISTRAIN_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests/cpp)
endif()
if(OPTISTRAIN_BUILD_BENCH)
  add_subdirectory(bench)
endif()
