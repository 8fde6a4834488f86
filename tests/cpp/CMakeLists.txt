# C++ unit tests of the core (GoogleTest). Added by the top-level CMakeLists when
# -DOPTISTRAIN_BUILD_TESTS=ON (which also calls enable_testing()). Run with scripts/cpp_tests.sh.
find_package(GTest REQUIRED)
include(GoogleTest)

# One executable per topic, so a failure points at its area and topics build in parallel.
set(OPTISTRAIN_CPP_TESTS
  test_correlate_csm
  test_subpixel
  test_match
  test_match_grid
  test_filters
  test_refine
  test_affine_avx512
  test_quadratic_avx512
)
foreach(name IN LISTS OPTISTRAIN_CPP_TESTS)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE optistrain_core GTest::gtest_main)
  target_compile_options(${name} PRIVATE -Wall -Wextra)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60)
endforeach()
# The AVX-512 kernels' tests call the core's internal headers (cpp/src/refine/*_avx512.hpp), the
# grid search's test the cell sums' (cpp/src/match/cell_sums.hpp).
target_include_directories(test_affine_avx512 PRIVATE ${PROJECT_SOURCE_DIR}/cpp/src)
target_include_directories(test_quadratic_avx512 PRIVATE ${PROJECT_SOURCE_DIR}/cpp/src)
target_include_directories(test_match_grid PRIVATE ${PROJECT_SOURCE_DIR}/cpp/src)
