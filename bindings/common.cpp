#include "common.hpp"

#include <set>

namespace keypose_bindings {

void require_matrix(const Array& a, py::ssize_t cols, const std::string& what) {
  if (a.ndim() != 2 || (cols >= 0 && a.shape(1) != cols)) {
    std::string shape = "(";
    for (py::ssize_t d = 0; d < a.ndim(); ++d) {
      shape += (d ? ", " : "") + std::to_string(a.shape(d));
    }
    shape += a.ndim() == 1 ? ",)" : ")";
    throw py::value_error(what + " must have shape (T, " +
                          (cols >= 0 ? std::to_string(cols) : std::string("J")) + "), got " + shape);
  }
}

void require_vector(const Array& a, const std::string& what) {
  if (a.ndim() != 1) {
    throw py::value_error(what + " must be 1-D, got " + std::to_string(a.ndim()) + " dimensions");
  }
}

namespace {

// Reads every field once, then checks that nothing was left over or missing.
class ConfigReader {
 public:
  explicit ConfigReader(const py::dict& d) : dict_(d) {}

  template <typename T>
  void read(const char* key, T& field) {
    seen_.insert(key);
    if (!dict_.contains(key)) throw py::key_error(std::string("label config: missing '") + key + "'");
    field = dict_[key].cast<T>();
  }

  void finish() const {
    for (const auto& item : dict_) {
      const std::string key = py::str(item.first);
      if (!seen_.count(key) && key != "preset") {
        throw py::key_error("label config: unknown parameter '" + key + "'");
      }
    }
  }

 private:
  const py::dict& dict_;
  std::set<std::string> seen_;
};

}  // namespace

keypose::LabelConfig label_config_from_dict(const py::dict& config) {
  keypose::LabelConfig c;
  ConfigReader r(config);
  std::string rules;
  r.read("rules", rules);
  if (rules == "keypose") {
    c.rules = keypose::Rules::Keypose;
  } else if (rules == "authors") {
    c.rules = keypose::Rules::Authors;
  } else {
    throw py::value_error("label config: rules must be 'keypose' or 'authors', got '" + rules + "'");
  }
  keypose::SegmentConfig& s = c.segment;
  r.read("window", s.window);
  r.read("polyorder", s.polyorder);
  std::vector<double> theta;
  r.read("theta", theta);
  if (theta.size() != 3) throw py::value_error("label config: theta must have 3 values");
  s.theta = {theta[0], theta[1], theta[2]};
  r.read("velocity_interval", s.velocity_interval);
  r.read("min_segment", s.min_segment);
  r.read("min_boundary_gap", s.min_boundary_gap);
  r.read("stable_fraction", s.stable_fraction);
  r.read("subtle_half_window", s.subtle_half_window);
  r.read("subtle_range_fraction", s.subtle_range_fraction);
  r.read("onset_window", s.onset_window);
  r.read("frame_interval", s.frame_interval);
  keypose::GripperConfig& g = c.gripper;
  r.read("change_threshold", g.change_threshold);
  r.read("fill_gap", g.fill_gap);
  r.read("min_closing", g.min_closing);
  r.read("min_travel", g.min_travel);
  r.read("correction_window", g.correction_window);
  r.read("correction_min_moving", g.correction_min_moving);
  r.read("moving_speed", g.moving_speed);
  r.read("closed_width", g.closed_width);
  r.read("merge_hiccups", g.merge_hiccups);
  r.read("hiccup_max_open", g.hiccup_max_open);
  r.read("merge_idle_gaps", g.merge_idle_gaps);
  r.read("idle_gap_max", g.idle_gap_max);
  r.read("idle_reversal_max", g.idle_reversal_max);
  r.read("keep_large_short", g.keep_large_short);
  r.read("large_short_min_travel", g.large_short_min_travel);
  r.read("mask_setpoint_frames", g.mask_setpoint_frames);
  r.read("snap_to_command", g.snap_to_command);
  std::string matching;
  r.read("matching", matching);
  if (matching == "ordinal") {
    c.matching = keypose::Matching::Ordinal;
  } else if (matching == "aligned") {
    c.matching = keypose::Matching::Aligned;
  } else {
    throw py::value_error("label config: matching must be 'ordinal' or 'aligned', got '" +
                          matching + "'");
  }
  keypose::AlignConfig& a = c.align;
  r.read("align_time_constant", a.time_constant);
  r.read("align_anchor_weight", a.anchor_weight);
  r.read("align_state_cost", a.state_cost);
  r.read("align_miss_cost", a.miss_cost);
  r.read("align_skip_cost", a.skip_cost);
  r.read("align_empty_width", a.empty_width);
  r.read("align_empty_cost", a.empty_cost);
  r.read("align_max_stretch", a.max_stretch);
  keypose::EventConfig& e = c.events;
  r.read("detach_at_onset", e.detach_at_onset);
  r.read("onset_speed", e.onset_speed);
  r.read("object_events", e.object_events);
  r.read("object_lift", e.object_lift);
  r.read("object_rise_frames", e.object_rise_frames);
  r.read("object_rise", e.object_rise);
  r.read("object_rest_tolerance", e.object_rest_tolerance);
  r.read("goal_height", e.goal_height);
  r.read("goal_radius", e.goal_radius);
  r.read("goal_object_radius", e.goal_object_radius);
  r.finish();
  if (a.time_constant <= 0) throw py::value_error("label config: align_time_constant must be > 0");
  if (a.max_stretch < 1) throw py::value_error("label config: align_max_stretch must be >= 1");
  if (s.velocity_interval <= 0) throw py::value_error("label config: velocity_interval must be > 0");
  if (s.frame_interval <= 0) throw py::value_error("label config: frame_interval must be > 0");
  return c;
}

py::tuple intervals_to_numpy(const std::vector<keypose::MotionInterval>& intervals) {
  py::array_t<std::int64_t> bounds({static_cast<py::ssize_t>(intervals.size()), py::ssize_t{2}});
  py::array_t<std::int8_t> signatures({static_cast<py::ssize_t>(intervals.size()), py::ssize_t{3}});
  auto b = bounds.mutable_unchecked<2>();
  auto s = signatures.mutable_unchecked<2>();
  for (std::size_t i = 0; i < intervals.size(); ++i) {
    b(i, 0) = intervals[i].start;
    b(i, 1) = intervals[i].end;
    for (int axis = 0; axis < 3; ++axis) s(i, axis) = intervals[i].signature[axis];
  }
  return py::make_tuple(bounds, signatures);
}

const std::vector<std::string>& motion_array_names() {
  static const std::vector<std::string> names = {
      "smoothed", "velocity", "averaged_velocity", "axis_labels", "boundaries", "segments",
      "segment_signatures", "phases", "phase_signatures", "timeline", "timeline_signatures",
      "timeline_phase", "timeline_speed", "moving", "onset_speed"};
  return names;
}

py::object motion_array(const keypose::MotionTimeline& motion, const std::string& name) {
  if (name == "smoothed") return to_numpy(motion.smoothed);
  if (name == "velocity") return to_numpy(keypose::velocities(motion.smoothed, motion.velocity_interval));
  if (name == "averaged_velocity") {
    return to_numpy(keypose::moving_average_same(
        keypose::velocities(motion.smoothed, motion.velocity_interval), motion.average_width));
  }
  if (name == "axis_labels") return to_numpy(motion.axis_labels);
  if (name == "boundaries") return vector_to_numpy<std::int64_t>(motion.boundaries);
  if (name == "segments") return intervals_to_numpy(motion.segments)[0];
  if (name == "segment_signatures") return intervals_to_numpy(motion.segments)[1];
  if (name == "phases") return intervals_to_numpy(motion.phases)[0];
  if (name == "phase_signatures") return intervals_to_numpy(motion.phases)[1];
  if (name == "timeline") return intervals_to_numpy(motion.timeline)[0];
  if (name == "timeline_signatures") return intervals_to_numpy(motion.timeline)[1];
  if (name == "timeline_phase") return vector_to_numpy<std::int64_t>(motion.timeline_phase);
  if (name == "timeline_speed") return vector_to_numpy<double>(motion.timeline_speed);
  if (name == "moving") return vector_to_numpy<bool>(motion.moving);
  if (name == "onset_speed") return vector_to_numpy<double>(motion.onset_speed);
  throw py::key_error("no motion array '" + name + "'");
}

const std::vector<std::string>& gripper_array_names() {
  static const std::vector<std::string> names = {
      "gripper_width", "gripper_frame_labels", "gripper_intervals", "gripper_kinds",
      "gripper_sentinel", "final_closed"};
  return names;
}

py::object gripper_array(const keypose::GripperTimeline& gripper, const std::string& name) {
  const auto& intervals = gripper.intervals;
  if (name == "gripper_width") return vector_to_numpy<double>(gripper.width);
  if (name == "gripper_frame_labels") return vector_to_numpy<std::int8_t>(gripper.frame_labels);
  if (name == "gripper_intervals") {
    py::array_t<std::int64_t> bounds({static_cast<py::ssize_t>(intervals.size()), py::ssize_t{2}});
    auto b = bounds.mutable_unchecked<2>();
    for (std::size_t i = 0; i < intervals.size(); ++i) {
      b(i, 0) = intervals[i].start;
      b(i, 1) = intervals[i].end;
    }
    return bounds;
  }
  if (name == "gripper_kinds") {
    std::vector<std::int8_t> kinds;
    for (const auto& iv : intervals) kinds.push_back(static_cast<std::int8_t>(iv.kind));
    return vector_to_numpy<std::int8_t>(kinds);
  }
  if (name == "gripper_sentinel") {
    std::vector<bool> sentinel;
    for (const auto& iv : intervals) sentinel.push_back(iv.sentinel);
    return vector_to_numpy<bool>(sentinel);
  }
  if (name == "final_closed") return py::bool_(gripper.final_closed);
  throw py::key_error("no gripper array '" + name + "'");
}

}  // namespace keypose_bindings
