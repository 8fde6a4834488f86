# The core: a static library with no Python in it, linked by the extension, the C++ tests and benchmarks.
add_library(optistrain_core STATIC
  src/match/correlate.cpp
  src/match/settings.cpp
  src/match/csm.cpp
  src/match/csm_at.cpp
  src/match/subpixel.cpp
  src/match/match_points.cpp
  src/match/match_grid.cpp
  src/match/cell_sums.cpp
  src/match/neighbourhood_sums.cpp
  src/match/strip_correlate.cpp
  src/match/propagate.cpp
  src/filter/outliers.cpp
  src/filter/smooth.cpp
  src/filter/fill.cpp
  src/strain/gradient.cpp
  src/strain/measures.cpp
  src/strain/nearest_point.cpp
  src/refine/bspline.cpp
  src/refine/icgn.cpp
  src/refine/affine_avx512.cpp
  src/refine/quadratic_avx512.cpp
)
target_include_directories(optistrain_core PUBLIC include PRIVATE src)
target_include_directories(optistrain_core SYSTEM PRIVATE ${CERES_INCLUDE_DIR})
target_link_libraries(optistrain_core PUBLIC Eigen3::Eigen OpenMP::OpenMP_CXX)
# No errno from sqrt and co., and no FP traps (never enabled here): lets GCC vectorise loops that call
# them or select on a float comparison (csm_from_sums); neither reorders any arithmetic, so results are
# unchanged bit for bit.
target_compile_options(optistrain_core PRIVATE -Wall -Wextra -fno-math-errno -fno-trapping-math)
# GCC notes that 64-byte vector arguments changed ABI in GCC 4.6 wherever a helper taking one is not
# inlined (the -O0 sanitizer build); they never cross this library's interface, and the note cannot
# be silenced by a pragma for inline functions in a header (cpp/src/vectors.hpp).
target_compile_options(optistrain_core PRIVATE -Wno-psabi)
# The image-shift resampling runs in AVX clones but rounds as the baseline code does (no fused
# multiply-adds), so vectorising it changed no sample: the results stayed those of before, bit for bit.
set_source_files_properties(src/match/match_points.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
# The nine-shift sums round alike in every clone (neighbourhood_sums.hpp).
set_source_files_properties(src/match/neighbourhood_sums.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
if(OPTISTRAIN_ARCH)
  target_compile_options(optistrain_core PRIVATE -march=${OPTISTRAIN_ARCH})
endif()

if(OPTISTRAIN_BUILD_PYTHON)
  find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
  find_package(pybind11 CONFIG REQUIRED)
  pybind11_add_module(_core MODULE bindings/module.cpp bindings/bind_match.cpp bindings/bind_filter.cpp
    bindings/bind_strain.cpp bindings/bind_refine.cpp)
  target_link_libraries(_core PRIVATE optistrain_core)
  install(TARGETS _core LIBRARY DESTINATION optistrain)
endif()
