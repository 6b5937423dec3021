#pragma once
//! Correspondence rules: the workflow's events snapped to exact frames from the motion and
//! gripper timelines (docs/labelling.md, section 3).

#include "keypose/gripper.hpp"
#include "keypose/keypose.hpp"
#include "keypose/segment.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace keypose {

enum class Primitive : std::int8_t { Grasp = 0, Release = 1, Detach = 2, Interact = 3, Land = 4 };
//! Number of primitives (the codes 0 .. kPrimitiveCount - 1).
constexpr int kPrimitiveCount = 5;

//! Lower-case name of a primitive ("grasp", ...).
const char* primitive_name(Primitive p);

//! One event of a workflow, as the VLM placed it on the reference demo.
struct WorkflowEvent {
  Primitive type = Primitive::Grasp;
  int subtask = 0;    //!< 0-based subtask index, non-decreasing along the workflow
  int vlm_frame = 0;  //!< trajectory frame on the reference demo
  //! The authors' labeller makes a keypose of it: grasps, releases, interacts written as
  //! "attach_hang" (reference mode only; the project makes a keypose of every event).
  bool authors_keypose = false;
};

struct Workflow {
  std::vector<WorkflowEvent> events;  //!< in workflow order
  int reference_length = 0;           //!< frames of the reference demo; 0: no scaling
};

//! A matched (or unmatched) event of one demo.
struct Event {
  Primitive type = Primitive::Grasp;
  int subtask = 0;
  int frame = 0;         //!< final frame
  int source_frame = 0;  //!< the workflow frame scaled to this demo
  bool matched = false;  //!< false: the frame is the source frame (see problems)
};

//! Options of the correspondence rules beyond the authors' labeller.
struct EventConfig {
  //! Detach at the first frame from the end of the closing whose onset speed exceeds
  //! onset_speed, before the next release; false (or no onset speed): the authors' rule.
  bool detach_at_onset = true;
  double onset_speed = 0.015;  //!< speed at which the held object starts to move (m/s)
  //! When the object-at-goal rule gives no frame (no object state, no goal height, or the
  //! object never comes within reach of its goal): interact at the start
  //! of the run of slow-motion intervals (the subtle-motion layer, signature values +-2) just
  //! before the moving phase that holds the release, when there is one: a person's slow
  //! alignment over the peg. Off by default: scripted experts approach slowly too, and it put
  //! their interact a median 46 frames early (docs/label_accuracy.md, "Human demonstrations").
  bool interact_at_slow_alignment = false;
  //! With the object's position (its state in the dataset): detach where the object rises,
  //! land where it comes down to its final height and, with goal_height > 0, interact where
  //! it first comes within reach of its goal; the hand-only rules otherwise.
  bool object_events = true;
  double object_lift = 0.0002;           //!< rise of the lowest point above its height at the grasp (m)
  int object_rise_frames = 5;            //!< frames over which the rise must continue
  double object_rise = 0.001;            //!< further rise within those frames (m)
  double object_rest_tolerance = 0.003;  //!< height above its final one of a landed object (m)
  double goal_height = 0.0;              //!< height above its final place at which the object meets its
                                         //!< goal (m; Square: 0.13, the peg top over the resting nut); 0: off
  double goal_radius = 0.04;             //!< horizontal distance from its final place within which (m)
  //! The object as a box of these half-extents along its own axes, about its centre (m;
  //! Square: 0.04375, 0.04375, 0.01, the nut's ring): its lowest point is
  //! z - sum_i half_i |R(2, i)|, which detach and interact follow (a tilting object's centre
  //! rises while its rim stays down). All 0: the centre.
  double object_half_x = 0.0;
  double object_half_y = 0.0;
  double object_half_z = 0.0;
};

//! The object's track in the dataset: position (T, 3) m and orientation (T, 4) xyzw, or 0 rows.
struct ObjectTrack {
  Trajectory3 pos;
  QuatMatrix quat;
};

//! The workflow frame scaled to a demo of n frames.
int source_frame(int vlm_frame, int reference_length, int n);

//! Ordinal matching as the authors do it. Reasons for unmatched or clipped events are appended
//! to problems. Equivalent to resolve_events(..., ordinal_assignment(...), ...).
//! object: the object's track (0 rows without object state; quat may have 0 rows).
std::vector<Event> match_events(const Workflow& workflow, const MotionTimeline& motion,
                                const GripperTimeline& gripper, const EventConfig& config,
                                std::vector<std::string>& problems,
                                const ObjectTrack& object = ObjectTrack());

//! The authors' choice of gripper interval per grasp and release (the k-th grasp takes the
//! k-th closing, the k-th release the k-th opening); -1 for other primitives and for events
//! with no interval left, whose reasons are appended to problems.
std::vector<int> ordinal_assignment(const Workflow& workflow, const GripperTimeline& gripper,
                                    std::vector<std::string>& problems);

//! The correspondence rules of section 3 given which gripper interval each grasp and release
//! takes (interval_of, one entry per workflow event, -1: none; such events stay unmatched
//! without a further problem). Pass 2 and the strictly-increasing pass append their problems.
std::vector<Event> resolve_events(const Workflow& workflow, const MotionTimeline& motion,
                                  const GripperTimeline& gripper, const std::vector<int>& interval_of,
                                  const EventConfig& config, std::vector<std::string>& problems,
                                  const ObjectTrack& object = ObjectTrack());

//! "grasp #2": the primitive and its 1-based number among the workflow's events of that
//! primitive, as problems name events.
std::string event_label(const Workflow& workflow, std::size_t index);

//! Auto mode: a grasp per closing and a release per opening, in time order.
std::vector<Event> gripper_events(const GripperTimeline& gripper);

}  // namespace keypose
