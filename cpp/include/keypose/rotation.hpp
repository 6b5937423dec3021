#pragma once
//! The rotation helpers of the core, in one place: xyzw quaternions (robosuite's order, every
//! file and API of the project) to rotation matrices and back, and MuJoCo's wxyz. The 6-D
//! rotation lives beside the keypose vector (keypose/keypose.hpp).

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace keypose {

//! Rotation matrix of an xyzw quaternion of any non-zero norm (normalised first).
inline Eigen::Matrix3d quat_to_matrix(const double* xyzw) {
  return Eigen::Quaterniond(xyzw[3], xyzw[0], xyzw[1], xyzw[2]).normalized().toRotationMatrix();
}
inline Eigen::Matrix3d quat_to_matrix(const Eigen::Vector4d& xyzw) {
  return quat_to_matrix(xyzw.data());
}

//! Rotation matrix of a MuJoCo (wxyz) quaternion of any non-zero norm.
inline Eigen::Matrix3d quat_wxyz_to_matrix(const double* wxyz) {
  return Eigen::Quaterniond(wxyz[0], wxyz[1], wxyz[2], wxyz[3]).normalized().toRotationMatrix();
}

//! The unit xyzw quaternion with w >= 0 of a rotation matrix.
inline Eigen::Vector4d matrix_to_quat(const Eigen::Matrix3d& rotation) {
  Eigen::Quaterniond q(rotation);
  q.normalize();
  if (q.w() < 0) q.coeffs() *= -1.0;
  return {q.x(), q.y(), q.z(), q.w()};
}
inline void matrix_to_quat(const Eigen::Matrix3d& rotation, double* xyzw) {
  const Eigen::Vector4d q = matrix_to_quat(rotation);
  for (int i = 0; i < 4; ++i) xyzw[i] = q[i];
}

}  // namespace keypose
