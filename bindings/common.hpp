#pragma once
// Shared helpers of the bindings: argument checks that name the bad argument, and the
// conversion of the Python configuration dictionary. No algorithm lives here.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include "keypose/label.hpp"

#include <cstring>
#include <string>
#include <vector>

namespace keypose_bindings {

namespace py = pybind11;

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;

//! Checks that `a` is 2-D with `cols` columns (any columns when cols < 0); `what` names it.
void require_matrix(const Array& a, py::ssize_t cols, const std::string& what);
//! Checks that `a` is 1-D; `what` names it.
void require_vector(const Array& a, const std::string& what);

//! The configuration from a dict holding the fields of keypose.LabelConfig; unknown or missing
//! keys are an error naming them.
keypose::LabelConfig label_config_from_dict(const py::dict& config);
//! The C++ configuration's defaults by Python field name (enums as their names).
py::dict label_config_defaults();
//! The names of the enum fields' values (rules, matching), in enum order.
py::dict label_config_choices();

//! A row-major Eigen matrix copied into a new numpy array (one memcpy).
template <typename Matrix>
py::array_t<typename Matrix::Scalar> to_numpy(const Matrix& m) {
  static_assert(Matrix::IsRowMajor || Matrix::ColsAtCompileTime == 1, "row-major matrices only");
  using Scalar = typename Matrix::Scalar;
  py::array_t<Scalar> out({static_cast<py::ssize_t>(m.rows()), static_cast<py::ssize_t>(m.cols())});
  if (m.size() > 0) std::memcpy(out.mutable_data(), m.data(), sizeof(Scalar) * m.size());
  return out;
}

//! A std::vector copied into a new 1-D numpy array of type T.
template <typename T, typename Source>
py::array_t<T> vector_to_numpy(const std::vector<Source>& v) {
  py::array_t<T> out(static_cast<py::ssize_t>(v.size()));
  T* data = out.mutable_data();
  for (std::size_t i = 0; i < v.size(); ++i) data[i] = static_cast<T>(v[i]);
  return out;
}

//! Motion intervals as (N, 2) int64 bounds and (N, 3) int8 signatures.
py::tuple intervals_to_numpy(const std::vector<keypose::MotionInterval>& intervals);

//! Names of the arrays of a motion timeline, keyed as in docs/labelling.md and the oracle.
const std::vector<std::string>& motion_array_names();
//! One array of a motion timeline, copied; the name is one of motion_array_names().
py::object motion_array(const keypose::MotionTimeline& motion, const std::string& name);
//! Names of the arrays of a gripper timeline.
const std::vector<std::string>& gripper_array_names();
//! One array of a gripper timeline, copied; the name is one of gripper_array_names().
py::object gripper_array(const keypose::GripperTimeline& gripper, const std::string& name);

}  // namespace keypose_bindings
