// Helpers shared by the binding files: array types and the checks that keep memory access safe.
#pragma once

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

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
  return ImageView(img.data(), static_cast<int>(img.shape(1)), static_cast<int>(img.shape(0)));
}

// Registration functions, one per topic file, called from module.cpp.
void register_match(py::module_& m);
void register_filter(py::module_& m);
void register_strain(py::module_& m);
void register_refine(py::module_& m);

}  // namespace optistrain::bindings
