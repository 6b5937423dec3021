#include "keypose/label.hpp"

#include "keypose/authors.hpp"

#include <omp.h>

#include <cmath>
#include <charconv>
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

namespace {

//! A value as Python's repr prints a float (the shortest round trip, "1.0" for 1), so that the
//! messages read the same from C++ and from Python.
std::string number(double v) {
  char buffer[64];
  const auto end = std::to_chars(buffer, buffer + sizeof(buffer), v).ptr;
  std::string out(buffer, end);
  if (out.find_first_of(".eni") == std::string::npos) out += ".0";
  return out;
}

}  // namespace

std::string label_config_problem(const LabelConfig& c) {
  const SegmentConfig& s = c.segment;
  const GripperConfig& g = c.gripper;
  const AlignConfig& a = c.align;
  const EventConfig& e = c.events;
  const bool authors = c.rules == Rules::Authors;
  if (s.window < 1) return "window must be >= 1 frame, got " + std::to_string(s.window);
  // The Savitzky-Golay window is used as given (shorter only on short demos); the authors'
  // labeller lengthens an even one by a frame, so reference mode accepts it.
  if (s.window % 2 == 0 && !authors) {
    return "window must be odd (a Savitzky-Golay window), got " + std::to_string(s.window);
  }
  if (s.polyorder < 0 || s.polyorder >= 10)
    return "polyorder must be in [0, 10), got " + std::to_string(s.polyorder);
  // A window below 3 frames turns the smoothing off (docs/labelling.md, step 1).
  if (s.window >= 3 && s.polyorder >= s.window) {
    return "polyorder must be below the window, got " + std::to_string(s.polyorder) + " for window " +
           std::to_string(s.window);
  }
  for (double t : s.theta) {
    if (!(t >= 0)) {
      return "theta must be 3 non-negative velocities, got (" + number(s.theta[0]) + ", " +
             number(s.theta[1]) + ", " + number(s.theta[2]) + ")";
    }
  }
  if (!(s.velocity_interval > 0))
    return "velocity_interval must be > 0 s, got " + number(s.velocity_interval);
  if (s.onset_window < 1) return "onset_window must be >= 1 frame, got " + std::to_string(s.onset_window);
  if (!(s.frame_interval > 0)) return "frame_interval must be > 0 s, got " + number(s.frame_interval);
  const std::pair<const char*, int> counts[] = {
      {"min_segment", s.min_segment},
      {"min_boundary_gap", s.min_boundary_gap},
      {"subtle_half_window", s.subtle_half_window},
      {"fill_gap", g.fill_gap},
      {"min_closing", g.min_closing},
      {"correction_window", g.correction_window},
      {"correction_min_moving", g.correction_min_moving},
      {"hiccup_max_open", g.hiccup_max_open},
      {"idle_gap_max", g.idle_gap_max},
      {"object_rise_frames", e.object_rise_frames},
  };
  for (const auto& [name, value] : counts) {
    if (value < 0) return std::string(name) + " must be >= 0, got " + std::to_string(value);
  }
  if (!(s.stable_fraction >= 0.0 && s.stable_fraction <= 1.0)) {
    return "stable_fraction must be in [0, 1], got " + number(s.stable_fraction);
  }
  const std::pair<const char*, double> amounts[] = {
      {"subtle_range_fraction", s.subtle_range_fraction},
      {"change_threshold", g.change_threshold},
      {"moving_speed", g.moving_speed},
      {"onset_speed", e.onset_speed},
      {"closed_width", g.closed_width},
      {"idle_reversal_max", g.idle_reversal_max},
      {"large_short_min_travel", g.large_short_min_travel},
      {"min_travel", g.min_travel},
      {"object_lift", e.object_lift},
      {"object_rise", e.object_rise},
      {"object_rest_tolerance", e.object_rest_tolerance},
      {"goal_height", e.goal_height},
      {"goal_radius", e.goal_radius},
      {"object_half_x", e.object_half_x},
      {"object_half_y", e.object_half_y},
      {"object_half_z", e.object_half_z},
      {"align_anchor_weight", a.anchor_weight},
      {"align_state_cost", a.state_cost},
      {"align_miss_cost", a.miss_cost},
      {"align_skip_cost", a.skip_cost},
      {"align_empty_width", a.empty_width},
      {"align_empty_cost", a.empty_cost},
  };
  for (const auto& [name, value] : amounts) {
    if (!(value >= 0)) return std::string(name) + " must be >= 0, got " + number(value);
  }
  if (!(a.time_constant > 0)) return "align_time_constant must be > 0 frames, got " + number(a.time_constant);
  if (!(a.max_stretch >= 1)) return "align_max_stretch must be >= 1, got " + number(a.max_stretch);
  return {};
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
