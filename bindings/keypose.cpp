// Bindings of the keypose vectors, the 6-D rotation and the normaliser (keypose/keypose.hpp).
#include "common.hpp"

#include <pybind11/eigen.h>

using namespace keypose_bindings;

void register_keypose(py::module_& m) {
  m.attr("KEYPOSE_DIM") = keypose::kKeyposeDim;  // position (3), 6-D rotation (6), fingers (2)
  m.def(
      "quats_to_r6d",
      [](const Array& quats) {
        require_matrix(quats, 4, "quats");
        const keypose::QuatMatrix q = Eigen::Map<const keypose::QuatMatrix>(quats.data(), quats.shape(0), 4);
        for (Eigen::Index i = 0; i < q.rows(); ++i) {
          const Eigen::Vector4d row = q.row(i).transpose();
          if (!row.allFinite() || keypose::is_zero_quaternion(row.data())) {
            throw py::value_error("quats row " + std::to_string(i) + " is zero or not finite");
          }
        }
        keypose::R6dMatrix r;
        {
          py::gil_scoped_release release;
          r = keypose::quats_to_r6d(q);
        }
        return to_numpy(r);
      },
      py::arg("quats"), "6-D rotations [R[:,0]; R[:,1]] of (N, 4) xyzw quaternions.");

  m.def(
      "r6d_to_quats",
      [](const Array& r6d) {
        require_matrix(r6d, 6, "r6d");
        const keypose::R6dMatrix r = Eigen::Map<const keypose::R6dMatrix>(r6d.data(), r6d.shape(0), 6);
        if (!r.allFinite()) throw py::value_error("r6d holds non-finite values");
        keypose::QuatMatrix q;
        {
          py::gil_scoped_release release;
          q = keypose::r6d_to_quats(r);
        }
        return to_numpy(q);
      },
      py::arg("r6d"), "xyzw quaternions (w >= 0) of (N, 6) 6-D rotations, by Gram-Schmidt.");

  m.def(
      "fit_normaliser",
      [](const Array& keyposes, double min_range) {
        require_matrix(keyposes, keypose::kKeyposeDim, "keyposes");
        if (keyposes.shape(0) < 1) throw py::value_error("keyposes is empty: nothing to fit");
        const keypose::KeyposeMatrix k = Eigen::Map<const keypose::KeyposeMatrix>(
            keyposes.data(), keyposes.shape(0), keypose::kKeyposeDim);
        const keypose::MinMax n = keypose::fit_normaliser(k, min_range);
        py::array_t<double> low({1, keypose::kKeyposeDim}), high({1, keypose::kKeyposeDim});
        std::copy(n.low.begin(), n.low.end(), low.mutable_data());
        std::copy(n.high.begin(), n.high.end(), high.mutable_data());
        return py::make_tuple(low, high);
      },
      py::arg("keyposes"), py::arg("min_range") = 1e-6,
      "Per-dimension (low, high), each (1, 11), over stacked keyposes.");

  m.def(
      "minmax_scale",
      [](const std::vector<double>& low, const std::vector<double>& high, double min_range) {
        if (low.size() != high.size()) {
          throw py::value_error("low and high differ in length (" + std::to_string(low.size()) + " and " +
                                std::to_string(high.size()) + ")");
        }
        const keypose::MinMax n{low, high, min_range};
        std::vector<double> centre(low.size()), half(low.size());
        for (int d = 0; d < n.dim(); ++d) {
          centre[d] = n.centre(d);
          half[d] = n.half_range(d);
        }
        return py::make_tuple(py::array_t<double>(centre.size(), centre.data()),
                              py::array_t<double>(half.size(), half.data()));
      },
      py::arg("low"), py::arg("high"), py::arg("min_range") = 1e-6,
      "(centre, half range) per channel of a min-max normaliser to [-1, 1]; a channel whose "
      "range is below min_range keeps half range 1.");
}
