// Sums of a block's parts (cell_sums.hpp): only conversions and additions, vectorised per CPU, in
// the same order on every clone (no reassociation), so the same sums on every path.
#include "match/cell_sums.hpp"

#include <algorithm>

#include "clones.hpp"

namespace optistrain::match {

OPTISTRAIN_CLONES
void add_cell(const float* part, std::size_t count, double* sums) {
  for (std::size_t v = 0; v < count; ++v) sums[v] += part[v];
}

void sum_parts(const float* const* parts, int k, std::size_t count, double* out) {
  std::fill(out, out + count, 0.0);
  for (int i = 0; i < k; ++i) add_cell(parts[i], count, out);
}

}  // namespace optistrain::match
