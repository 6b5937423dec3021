#pragma once
//! The authors' labeller (CQU-finnalweapon/Keyframe_detection, `gen_dataset.py` with
//! `trajectory_segmentation_v3.py` and `event_corrector_v3.py`), rule for rule: the reference
//! mode of the labeller (docs/labelling.md, "Reference mode"). It reuses the shared steps
//! (smoothing, velocities, moving average, axis labels, phase combination) and replaces the
//! ones where the authors' code differs from the project's rules.
//!
//! Frame convention: the authors label a gripper or motion change between frames i and i+1 on
//! frame i, so every interval here is [first frame before the change, ...) and an event sits
//! on its interval's start. Their own 1-based step numbers are these frames plus one.

#include "keypose/events.hpp"
#include "keypose/gripper.hpp"
#include "keypose/segment.hpp"

#include <string>
#include <vector>

namespace keypose::authors {

//! Motion timeline: per-axis runs shorter than min_segment are dropped (their frames count as
//! stable), boundaries come from the starts and ends of the kept runs, a tie between up and
//! down is +1, slow-motion runs are absorbed by the previous run only, and adjacent moving
//! slow-motion sub-phases combine unless an axis reverses. Demos of fewer than 2 frames get
//! no intervals. timeline_speed is each interval's net displacement over its duration.
MotionTimeline segment_motion(const Trajectory3View& positions, const SegmentConfig& config);

//! Gripper timeline: a command run is masked from its first contradicting frame to its end,
//! gaps of up to fill_gap + 1 frames are filled (none within fill_gap frames of the end), a
//! 1-frame sentinel of the opposite kind is appended before filtering, then short closings and
//! corrections (opening within correction_window frames of the closing's end with fewer than
//! correction_min_moving frames of fast timeline intervals between) are dropped. Openings
//! before the first closing are dropped, unless there is no closing at all.
GripperTimeline gripper_timeline(const GripperQposView& gripper_qpos, const std::vector<double>& command,
                                 const MotionTimeline& motion, const GripperConfig& config);

//! The authors' event correction. workflow == nullptr is auto mode (a grasp per closing and a
//! release per opening); otherwise the workflow's events, already sorted by frame, keep their
//! frames unscaled. Frames are made non-decreasing as the authors do (an earlier frame becomes
//! the previous one plus one), which may leave an event past the last frame; that and every
//! unmatched event is appended to problems.
std::vector<Event> correct_events(const Workflow* workflow, const MotionTimeline& motion,
                                  const GripperTimeline& gripper, int num_frames,
                                  std::vector<std::string>& problems);

//! Indices of the events that become keyposes: those inside the demo that are grasps or
//! releases (auto mode) or marked authors_keypose in the workflow.
std::vector<int> keypose_events(const Workflow* workflow, const std::vector<Event>& events, int num_frames);

}  // namespace keypose::authors
