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

//! Names of the enum values of the configuration, in enum order (the Python strings).
const std::vector<std::string> kRuleNames{"keypose", "authors"};
const std::vector<std::string> kMatchingNames{"ordinal", "aligned"};

//! Every field of the C++ labelling configuration under its Python name (keypose.LabelConfig):
//! the one list both directions use, so a field is added in one place.
template <typename Visit>
void visit_label_config(keypose::LabelConfig& c, Visit&& v) {
  v("rules", c.rules, kRuleNames);
  keypose::SegmentConfig& s = c.segment;
  v("window", s.window);
  v("polyorder", s.polyorder);
  v("theta", s.theta);
  v("velocity_interval", s.velocity_interval);
  v("min_segment", s.min_segment);
  v("min_boundary_gap", s.min_boundary_gap);
  v("stable_fraction", s.stable_fraction);
  v("subtle_half_window", s.subtle_half_window);
  v("subtle_range_fraction", s.subtle_range_fraction);
  v("onset_window", s.onset_window);
  v("frame_interval", s.frame_interval);
  keypose::GripperConfig& g = c.gripper;
  v("change_threshold", g.change_threshold);
  v("fill_gap", g.fill_gap);
  v("min_closing", g.min_closing);
  v("min_travel", g.min_travel);
  v("correction_window", g.correction_window);
  v("correction_min_moving", g.correction_min_moving);
  v("moving_speed", g.moving_speed);
  v("closed_width", g.closed_width);
  v("merge_hiccups", g.merge_hiccups);
  v("hiccup_max_open", g.hiccup_max_open);
  v("merge_idle_gaps", g.merge_idle_gaps);
  v("idle_gap_max", g.idle_gap_max);
  v("idle_reversal_max", g.idle_reversal_max);
  v("keep_large_short", g.keep_large_short);
  v("large_short_min_travel", g.large_short_min_travel);
  v("mask_setpoint_frames", g.mask_setpoint_frames);
  v("snap_to_command", g.snap_to_command);
  v("matching", c.matching, kMatchingNames);
  keypose::AlignConfig& a = c.align;
  v("align_time_constant", a.time_constant);
  v("align_anchor_weight", a.anchor_weight);
  v("align_state_cost", a.state_cost);
  v("align_miss_cost", a.miss_cost);
  v("align_skip_cost", a.skip_cost);
  v("align_empty_width", a.empty_width);
  v("align_empty_cost", a.empty_cost);
  v("align_max_stretch", a.max_stretch);
  keypose::EventConfig& e = c.events;
  v("detach_at_onset", e.detach_at_onset);
  v("onset_speed", e.onset_speed);
  v("object_events", e.object_events);
  v("interact_at_slow_alignment", e.interact_at_slow_alignment);
  v("object_lift", e.object_lift);
  v("object_rise_frames", e.object_rise_frames);
  v("object_rise", e.object_rise);
  v("object_rest_tolerance", e.object_rest_tolerance);
  v("goal_height", e.goal_height);
  v("goal_radius", e.goal_radius);
  v("object_half_x", e.object_half_x);
  v("object_half_y", e.object_half_y);
  v("object_half_z", e.object_half_z);
}

// Reads every field from a dict (the checked values of keypose.LabelConfig.to_dict()); a
// missing or unknown key is an error.
struct DictReader {
  const py::dict& dict;
  std::set<std::string> seen;

  py::handle at(const char* key) {
    seen.insert(key);
    if (!dict.contains(key)) throw py::key_error(std::string("label config: missing '") + key + "'");
    return dict[key];
  }
  template <typename T>
  void operator()(const char* key, T& field) {
    field = at(key).cast<T>();
  }
  void operator()(const char* key, std::array<double, 3>& field) {
    const auto values = at(key).cast<std::vector<double>>();
    if (values.size() != 3)
      throw py::value_error(std::string("label config: ") + key + " must have 3 values");
    field = {values[0], values[1], values[2]};
  }
  template <typename Enum>
  void operator()(const char* key, Enum& field, const std::vector<std::string>& names) {
    const auto name = at(key).cast<std::string>();
    for (std::size_t i = 0; i < names.size(); ++i) {
      if (names[i] == name) {
        field = static_cast<Enum>(i);
        return;
      }
    }
    throw py::value_error(std::string("label config: ") + key + " must be one of the names " +
                          py::str(py::cast(names)).cast<std::string>() + ", got '" + name + "'");
  }
  void finish() const {
    for (const auto& item : dict) {
      const std::string key = py::str(item.first);
      if (!seen.count(key) && key != "preset")
        throw py::key_error("label config: unknown parameter '" + key + "'");
    }
  }
};

// Writes every field, with its enum values' names, to a dict.
struct DictWriter {
  py::dict& dict;
  template <typename T>
  void operator()(const char* key, const T& field) {
    dict[key] = field;
  }
  void operator()(const char* key, const std::array<double, 3>& field) {
    dict[key] = py::make_tuple(field[0], field[1], field[2]);
  }
  template <typename Enum>
  void operator()(const char* key, const Enum& field, const std::vector<std::string>& names) {
    dict[key] = names.at(static_cast<std::size_t>(field));
  }
};

}  // namespace

keypose::LabelConfig label_config_from_dict(const py::dict& config) {
  keypose::LabelConfig c;
  DictReader reader{config, {}};
  visit_label_config(c, reader);
  reader.finish();
  return c;
}

py::dict label_config_defaults() {
  keypose::LabelConfig c;
  py::dict out;
  visit_label_config(c, DictWriter{out});
  return out;
}

py::dict label_config_choices() {
  py::dict out;
  out["rules"] = py::tuple(py::cast(kRuleNames));
  out["matching"] = py::tuple(py::cast(kMatchingNames));
  return out;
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
      "smoothed",         "velocity", "averaged_velocity",   "axis_labels",
      "boundaries",       "segments", "segment_signatures",  "phases",
      "phase_signatures", "timeline", "timeline_signatures", "timeline_phase",
      "timeline_speed",   "moving",   "onset_speed"};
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
  static const std::vector<std::string> names = {"gripper_width", "gripper_frame_labels", "gripper_intervals",
                                                 "gripper_kinds", "gripper_sentinel",     "final_closed"};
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
