#include "keypose/keypose.hpp"

#include <Eigen/Geometry>

#include <stdexcept>
#include <string>

namespace keypose {

Eigen::Matrix<double, 6, 1> matrix_to_r6d(const Eigen::Matrix3d& rotation) {
  Eigen::Matrix<double, 6, 1> r6d;
  r6d << rotation.col(0), rotation.col(1);
  return r6d;
}

Eigen::Matrix3d r6d_to_matrix(const Eigen::Matrix<double, 6, 1>& r6d) {
  const Eigen::Vector3d a = r6d.head<3>();
  const Eigen::Vector3d b = r6d.tail<3>();
  const Eigen::Vector3d x = a.normalized();
  const Eigen::Vector3d y = (b - x.dot(b) * x).normalized();
  Eigen::Matrix3d rotation;
  rotation << x, y, x.cross(y);
  return rotation;
}

R6dMatrix quats_to_r6d(const QuatMatrix& quats) {
  R6dMatrix out(quats.rows(), 6);
  for (Eigen::Index i = 0; i < quats.rows(); ++i) {
    out.row(i) = matrix_to_r6d(quat_to_matrix(quats.row(i).transpose())).transpose();
  }
  return out;
}

QuatMatrix r6d_to_quats(const R6dMatrix& r6d) {
  QuatMatrix out(r6d.rows(), 4);
  for (Eigen::Index i = 0; i < r6d.rows(); ++i) {
    out.row(i) = matrix_to_quat(r6d_to_matrix(r6d.row(i).transpose())).transpose();
  }
  return out;
}

Eigen::Matrix<double, 1, kKeyposeDim> pose_vector(const Trajectory3View& eef_pos, const QuatView& eef_quat,
                                                  const GripperQposView& gripper_qpos, Eigen::Index t) {
  Eigen::Matrix<double, 1, kKeyposeDim> pose;
  pose << eef_pos.row(t), matrix_to_r6d(quat_to_matrix(eef_quat.row(t).transpose())).transpose(),
      gripper_qpos.row(t);
  return pose;
}

Keyposes extract_keyposes(const std::vector<int>& frames, const Trajectory3View& eef_pos,
                          const QuatView& eef_quat, const GripperQposView& gripper_qpos,
                          const RowMatrixView& joint_pos) {
  const int n = static_cast<int>(eef_pos.rows());
  const int k = static_cast<int>(frames.size());
  Keyposes out;
  out.poses.resize(k, kKeyposeDim);
  out.quats.resize(k, 4);
  out.joint_pos.resize(k, joint_pos.cols());
  for (int i = 0; i < k; ++i) {
    const int f = frames[i];
    if (f < 0 || f >= n || (i > 0 && f < frames[i - 1])) {
      throw std::invalid_argument("extract_keyposes: frames must be non-decreasing in [0, " +
                                  std::to_string(n) + "), got " + std::to_string(f) + " at index " +
                                  std::to_string(i));
    }
    out.poses.row(i) = pose_vector(eef_pos, eef_quat, gripper_qpos, f);
    out.quats.row(i) = eef_quat.row(f);
    if (joint_pos.cols() > 0) out.joint_pos.row(i) = joint_pos.row(f);
  }
  out.stage.assign(n, 0);
  if (n == 0) return out;
  out.initial = pose_vector(eef_pos, eef_quat, gripper_qpos, 0);
  int next = 0;
  for (int t = 0; t < n && k > 0; ++t) {
    while (next < k && frames[next] <= t) ++next;
    out.stage[t] = std::min(next, k - 1);
  }
  return out;
}

KeyposeMatrix neighbour_keyposes(const Keyposes& keyposes, bool previous) {
  const int n = static_cast<int>(keyposes.stage.size());
  KeyposeMatrix out(n, kKeyposeDim);
  for (int t = 0; t < n; ++t) {
    const int target = keyposes.stage[t] - (previous ? 1 : 0);
    if (keyposes.poses.rows() == 0 || target < 0) {
      out.row(t) = keyposes.initial;
    } else {
      out.row(t) = keyposes.poses.row(target);
    }
  }
  return out;
}

KeyposeMatrix normalise(const MinMax& normaliser, const KeyposeMatrix& x) {
  KeyposeMatrix out(x.rows(), kKeyposeDim);
  for (int d = 0; d < kKeyposeDim; ++d)
    out.col(d) = (x.col(d).array() - normaliser.centre(d)) / normaliser.half_range(d);
  return out;
}

KeyposeMatrix denormalise(const MinMax& normaliser, const KeyposeMatrix& x) {
  KeyposeMatrix out(x.rows(), kKeyposeDim);
  for (int d = 0; d < kKeyposeDim; ++d)
    out.col(d) = x.col(d).array() * normaliser.half_range(d) + normaliser.centre(d);
  return out;
}

MinMax fit_normaliser(const KeyposeMatrix& keyposes, double min_range) {
  if (keyposes.rows() < 1) throw std::invalid_argument("fit_normaliser: no keyposes");
  MinMax n;
  for (int d = 0; d < kKeyposeDim; ++d) {
    n.low.push_back(keyposes.col(d).minCoeff());
    n.high.push_back(keyposes.col(d).maxCoeff());
  }
  n.min_range = min_range;
  return n;
}

}  // namespace keypose
