// keypose._core: the compiled core, private to the keypose package.
#include <pybind11/pybind11.h>

namespace py = pybind11;

void register_segment(py::module_& m);
void register_keypose(py::module_& m);
void register_label(py::module_& m);
void register_select(py::module_& m);
#ifdef KEYPOSE_WITH_REACH
void register_reach(py::module_& m);
#endif
void register_nn(py::module_& m);

PYBIND11_MODULE(_core, m) {
  m.doc() = "keypose C++ core (private: use the keypose package)";
#ifdef KEYPOSE_WITH_REACH
  m.attr("with_reach") = true;
#else
  m.attr("with_reach") = false;
#endif
  register_segment(m);
  register_keypose(m);
  register_label(m);
  register_select(m);
#ifdef KEYPOSE_WITH_REACH
  register_reach(m);
#endif
  register_nn(m);
}
