// Bindings of the motion segmentation (keypose/segment.hpp).
#include "common.hpp"

#include <pybind11/eigen.h>

using namespace keypose_bindings;

namespace {

using LabelArray = py::array_t<std::int8_t, py::array::c_style | py::array::forcecast>;

keypose::AxisLabels axis_labels_from(const LabelArray& labels) {
  if (labels.ndim() != 2 || labels.shape(1) != 3) throw py::value_error("labels must have shape (T, 3)");
  return Eigen::Map<const keypose::AxisLabels>(labels.data(), labels.shape(0), 3);
}

}  // namespace

void register_segment(py::module_& m) {
  m.def(
      "savgol_filter",
      [](const Array& x, int window, int polyorder) {
        require_vector(x, "x");
        if (x.shape(0) < window) {
          throw py::value_error("x has " + std::to_string(x.shape(0)) + " samples, fewer than the window " +
                                std::to_string(window));
        }
        const keypose::SavgolFilter filter(window, polyorder);
        Array out(x.shape(0));
        const double* in = x.data();
        double* result = out.mutable_data();
        const int n = static_cast<int>(x.shape(0));
        {
          py::gil_scoped_release release;
          filter.apply(in, n, 1, result);
        }
        return out;
      },
      py::arg("x"), py::arg("window"), py::arg("polyorder"),
      "Savitzky-Golay filter of a 1-D signal, scipy mode 'interp'.");

  m.def(
      "moving_average_same",
      [](const Array& v, int width) {
        require_matrix(v, 3, "v");
        const keypose::Trajectory3 in = Eigen::Map<const keypose::Trajectory3>(v.data(), v.shape(0), 3);
        return to_numpy(keypose::moving_average_same(in, width));
      },
      py::arg("v"), py::arg("width"), "Step 1.3: numpy.convolve(mode='same') moving average per axis.");

  m.def(
      "label_axes",
      [](const Array& averaged, const std::array<double, 3>& theta) {
        require_matrix(averaged, 3, "averaged");
        const keypose::Trajectory3 a =
            Eigen::Map<const keypose::Trajectory3>(averaged.data(), averaged.shape(0), 3);
        return to_numpy(keypose::label_axes(a, theta));
      },
      py::arg("averaged"), py::arg("theta"), "Step 1.4: per-axis labels in {-1, 0, 1}.");

  m.def(
      "merge_boundaries",
      [](const LabelArray& labels, int min_segment, int min_gap) {
        return vector_to_numpy<std::int64_t>(
            keypose::merge_boundaries(axis_labels_from(labels), min_segment, min_gap));
      },
      py::arg("labels"), py::arg("min_segment"), py::arg("min_gap"),
      "Steps 1.5-1.6: merged boundaries 0 ... T of (T, 3) axis labels.");

  m.def(
      "segment_signatures",
      [](const LabelArray& labels, const std::vector<int>& boundaries, double stable_fraction) {
        return intervals_to_numpy(
            keypose::segment_signatures(axis_labels_from(labels), boundaries, stable_fraction));
      },
      py::arg("labels"), py::arg("boundaries"), py::arg("stable_fraction"),
      "Step 1.7: (bounds (S, 2), signatures (S, 3)) of the segments.");

  m.def(
      "combine_phases",
      [](const py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>& bounds,
         const LabelArray& signatures) {
        if (bounds.ndim() != 2 || bounds.shape(1) != 2)
          throw py::value_error("bounds must have shape (S, 2)");
        if (signatures.ndim() != 2 || signatures.shape(1) != 3 || signatures.shape(0) != bounds.shape(0)) {
          throw py::value_error("signatures must have shape (S, 3), one row per bound");
        }
        std::vector<keypose::MotionInterval> segments(bounds.shape(0));
        for (py::ssize_t i = 0; i < bounds.shape(0); ++i) {
          segments[i].start = static_cast<int>(bounds.at(i, 0));
          segments[i].end = static_cast<int>(bounds.at(i, 1));
          for (int axis = 0; axis < 3; ++axis) segments[i].signature[axis] = signatures.at(i, axis);
        }
        return intervals_to_numpy(keypose::combine_phases(segments));
      },
      py::arg("bounds"), py::arg("signatures"), "Step 1.8: (bounds, signatures) of the phases.");
}
