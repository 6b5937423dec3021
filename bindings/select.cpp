// Bindings of the candidate filter (keypose/select.hpp): shapes checked here, the work runs
// without the GIL.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include "keypose/select.hpp"

#include <stdexcept>
#include <string>

namespace py = pybind11;
namespace ks = keypose::select;

namespace {

using F64 = py::array_t<double, py::array::c_style | py::array::forcecast>;
using U8 = py::array_t<std::uint8_t, py::array::c_style | py::array::forcecast>;

std::string shape_of(const py::array& a) {
  std::string s = "(";
  for (py::ssize_t d = 0; d < a.ndim(); ++d) s += (d ? ", " : "") + std::to_string(a.shape(d));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

}  // namespace

void register_select(py::module_& m) {
  const ks::FilterOptions defaults;  // the filter's thresholds are written once, in select.hpp
  py::dict filter_defaults;
  filter_defaults["max_modes"] = defaults.max_modes;
  filter_defaults["angle_threshold"] = defaults.angle_threshold;
  filter_defaults["distance_threshold"] = defaults.distance_threshold;
  m.attr("FILTER_DEFAULTS") = filter_defaults;
  m.def(
      "filter_candidates",
      [](const F64& positions, const F64& r6d, const F64& confidence, const U8& reachable, int max_modes,
         double angle_threshold, double distance_threshold, int threads) {
        if (positions.ndim() != 3 || positions.shape(2) != 3) {
          throw py::value_error("positions must have shape (B, N, 3), got " + shape_of(positions));
        }
        const py::ssize_t b = positions.shape(0), n = positions.shape(1);
        if (n < 1) throw py::value_error("positions holds no candidate");
        if (r6d.ndim() != 3 || r6d.shape(0) != b || r6d.shape(1) != n || r6d.shape(2) != 6) {
          throw py::value_error("r6d must have shape (" + std::to_string(b) + ", " + std::to_string(n) +
                                ", 6), got " + shape_of(r6d));
        }
        for (const auto& [arr, name] : {std::pair<const py::array*, const char*>{&confidence, "confidence"},
                                        {&reachable, "reachable"}}) {
          if (arr->ndim() != 2 || arr->shape(0) != b || arr->shape(1) != n) {
            throw py::value_error(std::string(name) + " must have shape (" + std::to_string(b) + ", " +
                                  std::to_string(n) + "), got " + shape_of(*arr));
          }
        }
        ks::FilterOptions o;
        o.max_modes = max_modes;
        o.angle_threshold = angle_threshold;
        o.distance_threshold = distance_threshold;
        o.threads = threads;
        py::array_t<int> chosen(b), n_modes(b), mode({b, n});
        py::array_t<std::uint8_t> fallback(b);
        py::array_t<double> score({b, static_cast<py::ssize_t>(std::max(max_modes, 1))});
        ks::FilterOutputs out{chosen.mutable_data(), fallback.mutable_data(), mode.mutable_data(),
                              n_modes.mutable_data(), score.mutable_data()};
        try {
          py::gil_scoped_release release;
          ks::filter_candidates(positions.data(), r6d.data(), confidence.data(), reachable.data(),
                                static_cast<int>(b), static_cast<int>(n), o, out);
        } catch (const std::invalid_argument& e) {
          throw py::value_error(e.what());
        }
        py::dict d;
        d["chosen"] = chosen;
        d["fallback"] = fallback.attr("astype")("bool");
        d["mode"] = mode;
        d["n_modes"] = n_modes;
        d["score"] = score;
        return d;
      },
      py::arg("positions"), py::arg("r6d"), py::arg("confidence"), py::arg("reachable"),
      py::arg("max_modes") = defaults.max_modes, py::arg("angle_threshold") = defaults.angle_threshold,
      py::arg("distance_threshold") = defaults.distance_threshold, py::arg("threads") = defaults.threads,
      "The propose-filter-generate filter over B states of N candidates (keypose/select.hpp).");
}
