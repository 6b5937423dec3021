#include "keypose/events.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace keypose {

const char* primitive_name(Primitive p) {
  switch (p) {
    case Primitive::Grasp:
      return "grasp";
    case Primitive::Release:
      return "release";
    case Primitive::Detach:
      return "detach";
    case Primitive::Interact:
      return "interact";
    case Primitive::Land:
      return "land";
  }
  return "unknown";
}

int source_frame(int vlm_frame, int reference_length, int n) {
  double frame = vlm_frame;
  if (reference_length > 1 && n > 1) {
    frame = std::round(vlm_frame * static_cast<double>(n - 1) / (reference_length - 1));
  }
  return static_cast<int>(std::clamp(frame, 0.0, static_cast<double>(n - 1)));
}

namespace {

constexpr int kNone = -1;

std::vector<int> intervals_of_kind(const GripperTimeline& gripper, GripperMotion kind) {
  std::vector<int> indices;
  for (std::size_t i = 0; i < gripper.intervals.size(); ++i) {
    if (gripper.intervals[i].kind == kind) indices.push_back(static_cast<int>(i));
  }
  return indices;
}

// The first frame in [from, limit) whose onset speed exceeds the threshold; kNone when there
// is none or the motion carries no onset speed.
int lift_onset(const MotionTimeline& motion, int from, int limit, const EventConfig& config) {
  if (motion.onset_speed.size() != motion.moving.size()) return kNone;
  for (int t = from; t < limit; ++t) {
    if (motion.onset_speed[t] > config.onset_speed) return t;
  }
  return kNone;
}

// True for an interval of the subtle-motion layer: slow on some axis (+-2), fast on none.
bool is_slow(const Signature& s) {
  bool slow = false;
  for (int axis = 0; axis < 3; ++axis) {
    if (s[axis] == 1 || s[axis] == -1) return false;
    slow = slow || s[axis] != 0;
  }
  return slow;
}

// The height of the object's lowest point at frame t, the object a box of half-extents
// object_half_{x,y,z} along its axes: z - sum_i half_i |R(2, i)|; the centre's height without
// orientation.
double lowest_point(const ObjectTrack& object, int t, const EventConfig& config) {
  const double half[3] = {config.object_half_x, config.object_half_y, config.object_half_z};
  if (object.quat.rows() != object.pos.rows() || (half[0] == 0 && half[1] == 0 && half[2] == 0)) {
    return object.pos(t, 2);
  }
  const Eigen::Vector4d raw = object.quat.row(t).transpose();
  if (is_zero_quaternion(raw.data())) return object.pos(t, 2);  // a frame with no orientation
  const Eigen::Matrix3d R = quat_to_matrix(raw);
  double drop = 0;
  for (int i = 0; i < 3; ++i) drop += half[i] * std::fabs(R(2, i));
  return object.pos(t, 2) - drop;
}

// The first frame t in [from, limit) at which the object's lowest point is more than
// object_lift above its height at `from` and still rising by object_rise over the next
// object_rise_frames frames.
int object_lift(const ObjectTrack& object, int from, int limit, const EventConfig& config) {
  const int n = static_cast<int>(object.pos.rows());
  const int k = config.object_rise_frames;
  const double start = lowest_point(object, from, config);
  for (int t = from; t < std::min(limit, n - k); ++t) {
    const double low = lowest_point(object, t, config);
    if (low - start > config.object_lift && lowest_point(object, t + k, config) - low > config.object_rise) {
      return t;
    }
  }
  return kNone;
}

// The first frame from `from` at which the object is within object_rest_tolerance of its
// final height.
int object_rest(const Trajectory3& object, int from, const EventConfig& config) {
  const int n = static_cast<int>(object.rows());
  for (int t = std::max(from, 0); t < n; ++t) {
    if (object(t, 2) - object(n - 1, 2) <= config.object_rest_tolerance) return t;
  }
  return kNone;
}

// The first frame in [from, limit) at which the object is within goal_radius of its final
// place horizontally and its lowest point less than goal_height above the final one.
int object_at_goal(const ObjectTrack& object, int from, int limit, const EventConfig& config) {
  const Trajectory3& pos = object.pos;
  const int n = static_cast<int>(pos.rows());
  const double final_low = lowest_point(object, n - 1, config);
  for (int t = std::max(from, 0); t < std::min(limit, n); ++t) {
    const double dx = pos(t, 0) - pos(n - 1, 0), dy = pos(t, 1) - pos(n - 1, 1);
    if (std::hypot(dx, dy) < config.goal_radius &&
        lowest_point(object, t, config) - final_low < config.goal_height) {
      return t;
    }
  }
  return kNone;
}

}  // namespace

std::string event_label(const Workflow& workflow, std::size_t index) {
  const Primitive type = workflow.events[index].type;
  int number = 0;
  for (std::size_t i = 0; i <= index; ++i) number += workflow.events[i].type == type;
  return std::string(primitive_name(type)) + " #" + std::to_string(number);
}

std::vector<int> ordinal_assignment(const Workflow& workflow, const GripperTimeline& gripper,
                                    std::vector<std::string>& problems) {
  // The k-th grasp takes the k-th closing, the k-th release the k-th opening.
  const std::size_t count = workflow.events.size();
  std::vector<int> interval_of(count, kNone);
  const std::vector<int> closings = intervals_of_kind(gripper, GripperMotion::Closing);
  const std::vector<int> openings = intervals_of_kind(gripper, GripperMotion::Opening);
  std::size_t next_closing = 0, next_opening = 0;
  for (std::size_t i = 0; i < count; ++i) {
    const Primitive type = workflow.events[i].type;
    if (type == Primitive::Grasp) {
      if (next_closing < closings.size()) {
        interval_of[i] = closings[next_closing++];
      } else {
        problems.push_back(event_label(workflow, i) + ": no closing interval left");
      }
    } else if (type == Primitive::Release) {
      if (next_opening < openings.size()) {
        interval_of[i] = openings[next_opening++];
      } else {
        problems.push_back(event_label(workflow, i) + ": no opening interval left");
      }
    }
  }
  return interval_of;
}

std::vector<Event> match_events(const Workflow& workflow, const MotionTimeline& motion,
                                const GripperTimeline& gripper, const EventConfig& config,
                                std::vector<std::string>& problems, const ObjectTrack& object) {
  const std::vector<int> interval_of = ordinal_assignment(workflow, gripper, problems);
  return resolve_events(workflow, motion, gripper, interval_of, config, problems, object);
}

std::vector<Event> resolve_events(const Workflow& workflow, const MotionTimeline& motion,
                                  const GripperTimeline& gripper, const std::vector<int>& interval_of,
                                  const EventConfig& config, std::vector<std::string>& problems,
                                  const ObjectTrack& object) {
  const int n = static_cast<int>(motion.moving.size());
  const Trajectory3& object_pos = object.pos;
  const bool with_object = config.object_events && object_pos.rows() == n && n > 0;
  const std::size_t count = workflow.events.size();
  if (interval_of.size() != count) {
    throw std::invalid_argument("resolve_events: " + std::to_string(interval_of.size()) +
                                " interval choices for " + std::to_string(count) + " events");
  }
  std::vector<Event> events(count);
  for (std::size_t i = 0; i < count; ++i) {
    const WorkflowEvent& w = workflow.events[i];
    events[i].type = w.type;
    events[i].subtask = w.subtask;
    events[i].frame = events[i].source_frame = source_frame(w.vlm_frame, workflow.reference_length, n);
  }
  auto fail = [&](std::size_t i, const std::string& why) {
    problems.push_back(event_label(workflow, i) + ": " + why);
  };
  auto match = [&](std::size_t i, int frame) {
    events[i].frame = frame;
    events[i].matched = true;
  };

  // Pass 1: grasps and releases at the start of their chosen interval.
  for (std::size_t i = 0; i < count; ++i) {
    const Primitive type = events[i].type;
    if (type != Primitive::Grasp && type != Primitive::Release) continue;
    const int k = interval_of[i];
    if (k == kNone) continue;
    const GripperMotion want = type == Primitive::Grasp ? GripperMotion::Closing : GripperMotion::Opening;
    if (k < 0 || k >= static_cast<int>(gripper.intervals.size()) || gripper.intervals[k].kind != want) {
      throw std::invalid_argument("resolve_events: event " + std::to_string(i) + " given interval " +
                                  std::to_string(k) + " of the wrong kind");
    }
    match(i, gripper.intervals[k].start);
  }

  // The frame of the first matched release after event i, n when there is none.
  auto next_release_frame = [&](std::size_t i) {
    for (std::size_t j = i + 1; j < count; ++j) {
      if (events[j].type == Primitive::Release && events[j].matched) return events[j].frame;
    }
    return n;
  };

  // Pass 2: the motion-dependent events, from the grasps and releases around them.
  int latest_grasp = kNone, latest_release = kNone;  // workflow indices of matched events
  for (std::size_t i = 0; i < count; ++i) {
    const Primitive type = events[i].type;
    if (type == Primitive::Grasp && events[i].matched) latest_grasp = static_cast<int>(i);
    if (type == Primitive::Release && events[i].matched) latest_release = static_cast<int>(i);
    if (type == Primitive::Detach) {
      if (latest_grasp == kNone) {
        fail(i, "no matched grasp before it");
        continue;
      }
      const GripperInterval& closing = gripper.intervals[interval_of[latest_grasp]];
      const int lift = with_object
                           ? object_lift(object, events[latest_grasp].frame, next_release_frame(i), config)
                           : kNone;
      if (lift != kNone) {
        match(i, lift);
        continue;
      }
      const int end = std::min(closing.end, n - 1);
      const int onset =
          config.detach_at_onset ? lift_onset(motion, end, next_release_frame(i), config) : kNone;
      if (onset != kNone) {
        match(i, onset);
        continue;
      }
      int frame = end;
      if (!motion.moving[end]) {
        for (int t = closing.start + 1; t < n; ++t) {
          if (motion.moving[t]) {
            frame = std::max(end, t);
            break;
          }
        }
      }
      match(i, frame);
    } else if (type == Primitive::Interact) {
      std::size_t release = i + 1;
      while (release < count && events[release].type != Primitive::Release) ++release;
      if (release == count || !events[release].matched) {
        fail(i, "no matched release after it");
        continue;
      }
      const int r = events[release].frame;
      const int at_goal = with_object && config.goal_height > 0 && latest_grasp != kNone
                              ? object_at_goal(object, events[latest_grasp].frame, r, config)
                              : kNone;
      if (at_goal != kNone) {
        match(i, at_goal);
        continue;
      }
      int holder = 0;
      while (motion.timeline[holder].end <= r) ++holder;
      while (holder >= 0 && is_stable(motion.timeline[holder].signature)) --holder;
      if (holder < 0) {
        fail(i, "no moving phase before the release at frame " + std::to_string(r));
        continue;
      }
      if (config.interact_at_slow_alignment) {
        int slow = holder;
        while (slow > 0 && is_slow(motion.timeline[slow - 1].signature)) --slow;
        holder = slow;
      }
      match(i, motion.timeline[holder].start);
    } else if (type == Primitive::Land) {
      if (latest_release == kNone) {
        fail(i, "no matched release before it");
        continue;
      }
      // The subtask ends before the first matched grasp of the next subtask, if it has one.
      int subtask_end = n - 1;
      std::size_t j = i + 1;
      while (j < count && events[j].subtask == events[i].subtask) ++j;
      for (const int next_subtask = j < count ? events[j].subtask : -1;
           j < count && events[j].subtask == next_subtask; ++j) {
        if (events[j].type == Primitive::Grasp && events[j].matched) {
          subtask_end = events[j].frame - 1;
          break;
        }
      }
      const GripperInterval& opening = gripper.intervals[interval_of[latest_release]];
      const int rest = with_object ? object_rest(object_pos, events[latest_release].frame, config) : kNone;
      const int landed = rest != kNone ? rest : opening.end;
      match(i, std::max(0, std::min({landed, subtask_end, n - 1})));
    }
  }

  // Frames strictly increasing in workflow order.
  for (std::size_t i = 1; i < count; ++i) {
    if (events[i].frame > events[i - 1].frame) continue;
    const int pushed = events[i - 1].frame + 1;
    if (pushed > n - 1) {
      fail(i, "pushed past the last frame by the events before it");
      events[i].frame = n - 1;
    } else {
      events[i].frame = pushed;
    }
  }
  return events;
}

std::vector<Event> gripper_events(const GripperTimeline& gripper) {
  std::vector<Event> events;
  for (const GripperInterval& interval : gripper.intervals) {
    Event e;
    e.type = interval.kind == GripperMotion::Closing ? Primitive::Grasp : Primitive::Release;
    e.frame = e.source_frame = interval.start;
    e.matched = true;
    events.push_back(e);
  }
  return events;
}

}  // namespace keypose
