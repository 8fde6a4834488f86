// The OpenMP team size of every parallel loop in the core. Results never depend on it, so a
// request beyond what can help is capped instead of refused: asking for 2^30 threads must not
// try to start them.
#pragma once

#include <omp.h>

#include <algorithm>

namespace optistrain {

constexpr int kMaxThreads = 256;

// requested <= 0: the OpenMP default (OMP_NUM_THREADS or the number of cores).
inline int thread_count(int requested) {
  return requested > 0 ? std::min(requested, kMaxThreads) : omp_get_max_threads();
}

}  // namespace optistrain
