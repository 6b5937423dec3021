#include "keypose/label.hpp"

#include "keypose/authors.hpp"

#include <omp.h>

#include <cmath>
#include <exception>
#include <string>
#include <utility>

namespace keypose {

namespace {

// The first problem of the input, or an empty string when it can be labelled.
template <typename Matrix>
std::string first_non_finite(const char* name, const Matrix& m) {
  // x * 0 is NaN for NaN and +-inf: one vectorised sum; the frame is searched only on failure.
  if (m.size() == 0 || std::isfinite((m.array() * 0.0).sum())) return {};
  for (Eigen::Index t = 0; t < m.rows(); ++t) {
    for (Eigen::Index c = 0; c < m.cols(); ++c) {
      if (!std::isfinite(m(t, c))) {
        return std::string("non-finite ") + name + " at frame " + std::to_string(t);
      }
    }
  }
  return {};
}

// Largest coordinate (m) of a position the labeller accepts.
constexpr double kMaxPosition = 1e3;

// The first index whose value is below the threshold, -1 when there is none.
template <typename Vector>
Eigen::Index first_row_below(const Vector& values, double threshold) {
  for (Eigen::Index t = 0; t < values.size(); ++t) {
    if (values[t] < threshold) return t;
  }
  return -1;
}

std::string input_problem(const DemoInput& demo) {
  const Eigen::Index n = demo.eef_pos.rows();
  if (n == 0) return "empty demo (0 frames)";
  auto length = [n](const char* name, Eigen::Index rows) {
    return rows == n ? std::string()
                     : std::string(name) + " has " + std::to_string(rows) + " frames, eef_pos has " +
                           std::to_string(n);
  };
  for (const std::string& p :
       {length("eef_quat", demo.eef_quat.rows()), length("gripper_qpos", demo.gripper_qpos.rows()),
        demo.gripper_command.empty()
            ? std::string()
            : length("gripper_command", static_cast<Eigen::Index>(demo.gripper_command.size())),
        demo.joint_pos.cols() == 0 ? std::string() : length("joint_pos", demo.joint_pos.rows()),
        demo.object_pos.rows() == 0 ? std::string() : length("object_pos", demo.object_pos.rows()),
        first_non_finite("object_pos", demo.object_pos),
        demo.object_quat.rows() == 0 ? std::string() : length("object_quat", demo.object_quat.rows()),
        first_non_finite("object_quat", demo.object_quat), first_non_finite("eef_pos", demo.eef_pos),
        first_non_finite("eef_quat", demo.eef_quat), first_non_finite("gripper_qpos", demo.gripper_qpos),
        first_non_finite("joint_pos", demo.joint_pos)}) {
    if (!p.empty()) return p;
  }
  for (std::size_t t = 0; t < demo.gripper_command.size(); ++t) {
    if (!std::isfinite(demo.gripper_command[t])) {
      return "non-finite gripper_command at frame " + std::to_string(t);
    }
  }
  const Eigen::Index zero_quat = first_row_below(demo.eef_quat.rowwise().squaredNorm(), 1e-18);
  if (zero_quat >= 0) return "zero eef_quat at frame " + std::to_string(zero_quat);
  // Values no robot produces: positions beyond a kilometre, quaternions far from unit length
  // (normalising one of norm 1e300 overflows to a meaningless rotation).
  for (Eigen::Index t = 0; t < n; ++t) {
    const double q = demo.eef_quat.row(t).norm();
    if (!(q < 1e3 && q > 1e-3)) {
      return "eef_quat at frame " + std::to_string(t) + " has norm " + std::to_string(q) +
             ": not a rotation quaternion";
    }
    if (!(demo.eef_pos.row(t).cwiseAbs().maxCoeff() < kMaxPosition)) {
      return "eef_pos at frame " + std::to_string(t) + " is beyond 1 km: not a position in metres";
    }
  }
  return {};
}

}  // namespace

DemoInput demo_input(const Trajectory3& eef_pos, const QuatMatrix& eef_quat, const GripperQpos& gripper_qpos,
                     std::vector<double> gripper_command, const RowMatrix& joint_pos) {
  // Eigen maps are re-pointed by constructing them in place.
  DemoInput d;
  new (&d.eef_pos) Eigen::Map<const Trajectory3>(eef_pos.data(), eef_pos.rows(), 3);
  new (&d.eef_quat) Eigen::Map<const QuatMatrix>(eef_quat.data(), eef_quat.rows(), 4);
  new (&d.gripper_qpos) Eigen::Map<const GripperQpos>(gripper_qpos.data(), gripper_qpos.rows(), 2);
  new (&d.joint_pos) Eigen::Map<const RowMatrix>(joint_pos.data(), joint_pos.rows(), joint_pos.cols());
  d.gripper_command = std::move(gripper_command);
  return d;
}

DemoLabels label_demo(const DemoInput& demo, const Workflow* workflow, const LabelConfig& config) {
  DemoLabels out;
  const std::string problem = input_problem(demo);
  if (!problem.empty()) {
    out.problems.push_back(problem);
    return out;
  }
  const int n = static_cast<int>(demo.eef_pos.rows());
  if (config.rules == Rules::Authors) {
    out.motion = authors::segment_motion(demo.eef_pos, config.segment);
    out.gripper =
        authors::gripper_timeline(demo.gripper_qpos, demo.gripper_command, out.motion, config.gripper);
    out.events = authors::correct_events(workflow, out.motion, out.gripper, n, out.problems);
    out.keypose_events = authors::keypose_events(workflow, out.events, n);
  } else {
    out.motion = segment_motion(demo.eef_pos, config.segment);
    // The speed the correction rule reads is the 3-D norm of the labelling velocity.
    const Trajectory3 velocity = velocities(out.motion.smoothed, out.motion.velocity_interval);
    std::vector<double> speed(n);
    for (int t = 0; t < n; ++t) speed[t] = velocity.row(t).norm();
    out.gripper = gripper_timeline(demo.gripper_qpos, demo.gripper_command, speed, config.gripper);
    ObjectTrack object;
    if (demo.object_pos.rows() == n) {
      object.pos = demo.object_pos;
      if (demo.object_quat.rows() == n) object.quat = demo.object_quat;
    }
    if (workflow != nullptr && config.matching == Matching::Aligned) {
      const GripperAssignment assignment =
          align_gripper_events(*workflow, out.gripper, n, config.align, out.problems);
      out.notes = assignment.notes;
      out.events = resolve_events(*workflow, out.motion, out.gripper, assignment.interval_of, config.events,
                                  out.problems, object);
    } else if (workflow != nullptr) {
      out.events = match_events(*workflow, out.motion, out.gripper, config.events, out.problems, object);
    } else {
      out.events = gripper_events(out.gripper);
    }
    // One keypose per event, so keypose k is the pose at event k.
    for (std::size_t i = 0; i < out.events.size(); ++i) {
      out.keypose_events.push_back(static_cast<int>(i));
    }
  }
  if (out.gripper.intervals.empty()) out.problems.push_back(no_interval_reason(out.gripper));
  std::vector<int> frames;
  for (int i : out.keypose_events) frames.push_back(out.events[i].frame);
  out.keyposes = extract_keyposes(frames, demo.eef_pos, demo.eef_quat, demo.gripper_qpos, demo.joint_pos);
  out.labelled = true;
  return out;
}

std::vector<DemoLabels> label_demos(const std::vector<DemoInput>& demos, const Workflow* workflow,
                                    const LabelConfig& config, int threads) {
  const int count = static_cast<int>(demos.size());
  std::vector<DemoLabels> out(count);
  if (threads <= 0) threads = omp_get_max_threads();
  if (threads == 1) {  // no parallel region: its start-up and spinning cost more than a demo
    for (int i = 0; i < count; ++i) {
      try {
        out[i] = label_demo(demos[i], workflow, config);
      } catch (const std::exception& e) {
        throw std::runtime_error("demo index " + std::to_string(i) + ": " + e.what());
      }
    }
    return out;
  }
  // Exceptions must not cross the OpenMP region; the first message is rethrown after it.
  std::string error;
#pragma omp parallel for schedule(dynamic, 4) num_threads(threads)
  for (int i = 0; i < count; ++i) {
    try {
      out[i] = label_demo(demos[i], workflow, config);
    } catch (const std::exception& e) {
#pragma omp critical
      if (error.empty()) error = "demo index " + std::to_string(i) + ": " + e.what();
    }
  }
  if (!error.empty()) throw std::runtime_error(error);
  return out;
}

}  // namespace keypose
