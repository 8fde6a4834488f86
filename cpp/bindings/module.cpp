// The one pybind11 module over the C++ core: numpy views in and out without copies
// (`noconvert` refuses anything that would need one), the GIL released around every long call,
// C++ exceptions turned into Python errors (std::invalid_argument -> ValueError). Each topic
// registers its functions from its own file; validation of user input and defaults live in
// python/optistrain, these files only check what keeps memory access safe.
#include "common.hpp"
#include "optistrain/status.hpp"

namespace py = pybind11;
using namespace optistrain;

PYBIND11_MODULE(_core, m) {
  m.doc() = "optistrain C++ core (private: use the optistrain package)";

  py::enum_<Status>(m, "Status", "Per-point status codes (optistrain/status.hpp).")
      .value("ok", Status::ok)
      .value("low_texture", Status::low_texture)
      .value("search_edge", Status::search_edge)
      .value("fit_failed", Status::fit_failed)
      .value("replaced", Status::replaced)
      .value("outside", Status::outside)
      .value("low_score", Status::low_score)
      .value("refine_failed", Status::refine_failed);

  bindings::register_match(m);
  bindings::register_filter(m);
  bindings::register_strain(m);
  bindings::register_refine(m);
}
