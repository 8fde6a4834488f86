// Sums of cells (cell_sums.hpp): only conversions and additions, vectorised per CPU, in the same
// order on every clone (no reassociation), so the same sums on every path.
#include "match/cell_sums.hpp"

#include <algorithm>

#include "clones.hpp"

namespace optistrain::match {

OPTISTRAIN_CLONES
void add_cell(const float* cell, std::size_t count, double* sums) {
  for (std::size_t v = 0; v < count; ++v) sums[v] += cell[v];
}

OPTISTRAIN_CLONES
void add_sums(const double* part, std::size_t count, double* sums) {
  for (std::size_t v = 0; v < count; ++v) sums[v] += part[v];
}

void block_sum_direct(const float* const* cells, int m, std::size_t count, double* out) {
  std::fill(out, out + count, 0.0);
  for (int k = 0; k < m * m; ++k) add_cell(cells[k], count, out);
}

void strip_sum(const float* const* column, int m, std::size_t count, double* out) {
  std::fill(out, out + count, 0.0);
  for (int p = 0; p < m; ++p) add_cell(column[p], count, out);
}

void block_sum_from_strips(const double* const* strips, int m, std::size_t count, double* out) {
  std::fill(out, out + count, 0.0);
  for (int q = 0; q < m; ++q) add_sums(strips[q], count, out);
}

}  // namespace optistrain::match
