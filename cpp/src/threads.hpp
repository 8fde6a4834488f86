// The thread count of an OpenMP region: the caller's `threads` setting, or OpenMP's default for 0.
// Every parallel loop of the core takes it, so a `threads` option reaches all of them.
#pragma once

#include <omp.h>

namespace optistrain {

inline int thread_count(int threads) { return threads > 0 ? threads : omp_get_max_threads(); }

}  // namespace optistrain
