// Helpers shared by the binding files: array types and the checks that keep memory access safe.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>

#include "optistrain/image_view.hpp"

namespace optistrain::bindings {

namespace py = pybind11;

template <typename T>
using carray = py::array_t<T, py::array::c_style>;

// Thrown while the GIL is held; pybind11 turns std::invalid_argument into ValueError.
inline void require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

inline ImageView view_of(const carray<float>& img, const char* name) {
  require(img.ndim() == 2, std::string(name) + " must be a 2-D float32 array");
  require(img.shape(0) < (py::ssize_t(1) << 31) && img.shape(1) < (py::ssize_t(1) << 31),
          std::string(name) + " must have fewer than 2^31 rows and columns");
  return ImageView(img.data(), static_cast<int>(img.shape(1)), static_cast<int>(img.shape(0)));
}

// An optional mask argument: None, or anything numpy converts to a C-contiguous uint8 array of
// n values (a bool mask is converted). The handle owns that array, possibly a converted copy:
// keep it alive for as long as its data() is used (a pointer into a local copy would dangle).
inline std::optional<carray<std::uint8_t>> optional_mask(const py::object& obj, std::size_t n, const char* name) {
  if (obj.is_none()) return std::nullopt;
  auto a = obj.cast<carray<std::uint8_t>>();
  require(a.ndim() == 1 && static_cast<std::size_t>(a.shape(0)) == n,
          std::string(name) + " must be None or a (" + std::to_string(n) + ",) uint8 array");
  return a;
}

inline const std::uint8_t* data_or_null(const std::optional<carray<std::uint8_t>>& a) {
  return a ? a->data() : nullptr;
}

// Registration functions, one per topic file, called from module.cpp.
void register_match(py::module_& m);
void register_filter(py::module_& m);
void register_strain(py::module_& m);
void register_refine(py::module_& m);

}  // namespace optistrain::bindings
