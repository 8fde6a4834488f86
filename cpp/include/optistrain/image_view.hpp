// A non-owning view of a 2-D single-channel float32 image in row-major memory.
// Coordinates follow ../shared/docs/method.md: x = column, y = row, origin at the
// centre of the top-left pixel.
#pragma once

#include <cstddef>
#include <cstdint>

namespace optistrain {

struct ImageView {
  const float* data = nullptr;
  int width = 0;             // columns
  int height = 0;            // rows
  std::ptrdiff_t stride = 0; // elements (not bytes) between the starts of two rows

  ImageView() = default;
  ImageView(const float* d, int w, int h, std::ptrdiff_t s) : data(d), width(w), height(h), stride(s) {}
  ImageView(const float* d, int w, int h) : ImageView(d, w, h, w) {}

  const float* row(int y) const { return data + static_cast<std::ptrdiff_t>(y) * stride; }
  float at(int x, int y) const { return row(y)[x]; }
  // In 64 bits, so that no corner of any int rectangle overflows.
  bool contains_rect(std::int64_t x0, std::int64_t y0, std::int64_t w, std::int64_t h) const {
    return x0 >= 0 && y0 >= 0 && w >= 0 && h >= 0 && x0 + w <= width && y0 + h <= height;
  }
};

}  // namespace optistrain
