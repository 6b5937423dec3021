#pragma once
//! Keypose vectors: 11-D [position (3, m, world frame), 6-D rotation, finger joints (2, m)],
//! the 6-D rotation of Zhou et al. 2019, per-step stage and neighbouring keyposes, and
//! min-max normalisation (docs/labelling.md, section 4). Quaternions are xyzw.

#include "keypose/gripper.hpp"
#include "keypose/minmax.hpp"
#include "keypose/rotation.hpp"
#include "keypose/segment.hpp"

#include <Eigen/Core>

#include <cmath>
#include <utility>
#include <vector>

namespace keypose {

constexpr int kKeyposeDim = 11;
using KeyposeMatrix = Eigen::Matrix<double, Eigen::Dynamic, kKeyposeDim, Eigen::RowMajor>;
using QuatMatrix = Eigen::Matrix<double, Eigen::Dynamic, 4, Eigen::RowMajor>;
using R6dMatrix = Eigen::Matrix<double, Eigen::Dynamic, 6, Eigen::RowMajor>;
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
//! Read-only views: an owned matrix or a map over a caller's memory, without a copy.
using QuatView = Eigen::Ref<const QuatMatrix>;
using RowMatrixView = Eigen::Ref<const RowMatrix>;

//! 6-D rotation [R[:,0]; R[:,1]].
Eigen::Matrix<double, 6, 1> matrix_to_r6d(const Eigen::Matrix3d& rotation);
//! Rotation matrix from a 6-D rotation by Gram-Schmidt; the columns need not be unit or
//! orthogonal, only independent.
Eigen::Matrix3d r6d_to_matrix(const Eigen::Matrix<double, 6, 1>& r6d);

//! Batched conversions, one row per rotation.
R6dMatrix quats_to_r6d(const QuatMatrix& quats);
QuatMatrix r6d_to_quats(const R6dMatrix& r6d);

//! Keyposes of one demo and the per-step stage.
struct Keyposes {
  KeyposeMatrix poses;                            //!< (K, 11)
  QuatMatrix quats;                               //!< (K, 4) xyzw
  RowMatrix joint_pos;                            //!< (K, J); J = 0 without joint positions
  std::vector<int> stage;                         //!< (T,) index of the next keypose, clipped to K - 1
  Eigen::Matrix<double, 1, kKeyposeDim> initial;  //!< pose of frame 0: stage 0's previous one
};

//! (T, 11) per step: the next keypose (poses[stage[t]]), or with previous = true the one
//! before it (the initial pose for stage 0); the initial pose everywhere when K = 0. Made on
//! request: most callers never read them.
KeyposeMatrix neighbour_keyposes(const Keyposes& keyposes, bool previous);

//! The 11-D pose of frame t: [eef_pos (m), 6-D rotation of eef_quat (xyzw), gripper_qpos (m)].
Eigen::Matrix<double, 1, kKeyposeDim> pose_vector(const Trajectory3View& eef_pos, const QuatView& eef_quat,
                                                  const GripperQposView& gripper_qpos, Eigen::Index t);

//! Keyposes at the given frames (non-decreasing, inside the demo; equal frames occur only
//! when clipped events pile up on the last frame), with the per-step stage and neighbours.
//! Pose vectors are made only where they are needed: at the frames and at frame 0 (the
//! previous keypose of stage 0). joint_pos may have zero columns.
Keyposes extract_keyposes(const std::vector<int>& frames, const Trajectory3View& eef_pos,
                          const QuatView& eef_quat, const GripperQposView& gripper_qpos,
                          const RowMatrixView& joint_pos);

//! True when every component of the xyzw quaternion is below 1e-12 in magnitude: no usable
//! rotation (the orientation bins divide by the largest component). Every quaternion check of
//! the core and the bindings uses it; inline because batched queries call it once per pose.
inline bool is_zero_quaternion(const double* q_xyzw) {
  constexpr double kMin = 1e-12;
  return std::fabs(q_xyzw[0]) < kMin && std::fabs(q_xyzw[1]) < kMin && std::fabs(q_xyzw[2]) < kMin &&
         std::fabs(q_xyzw[3]) < kMin;
}

//! Statistics over the stacked keyposes of all demos; at least one row.
MinMax fit_normaliser(const KeyposeMatrix& keyposes, double min_range = 1e-6);
//! Keyposes normalised, and back, with a normaliser of kKeyposeDim channels.
KeyposeMatrix normalise(const MinMax& normaliser, const KeyposeMatrix& x);
KeyposeMatrix denormalise(const MinMax& normaliser, const KeyposeMatrix& x);

}  // namespace keypose
