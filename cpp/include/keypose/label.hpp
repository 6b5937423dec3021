#pragma once
//! The whole labelling of a demo: motion segmentation, gripper timeline, correspondence rules
//! and keyposes; and a batch over demos in parallel.

#include "keypose/align.hpp"
#include "keypose/events.hpp"
#include "keypose/gripper.hpp"
#include "keypose/keypose.hpp"
#include "keypose/segment.hpp"

#include <string>
#include <vector>

namespace keypose {

//! Arrays of one demo (docs/labelling.md, "Inputs per demo"): views of the caller's memory,
//! which must outlive the labelling (the Python binding maps numpy arrays without copying).
struct DemoInput {
  Eigen::Map<const Trajectory3> eef_pos{nullptr, 0, 3};       //!< (T, 3) m
  Eigen::Map<const QuatMatrix> eef_quat{nullptr, 0, 4};       //!< (T, 4) xyzw
  Eigen::Map<const GripperQpos> gripper_qpos{nullptr, 0, 2};  //!< (T, 2) m
  std::vector<double> gripper_command;                        //!< (T,) or empty
  Eigen::Map<const RowMatrix> joint_pos{nullptr, 0, 0};       //!< (T, J), J may be 0
  Eigen::Map<const Trajectory3> object_pos{nullptr, 0, 3};    //!< (T, 3) m, or 0 rows: none
  Eigen::Map<const QuatMatrix> object_quat{nullptr, 0, 4};    //!< (T, 4) xyzw, or 0 rows: none
};

//! Which rules label a demo: the project's, or the authors' labeller exactly (authors.hpp).
enum class Rules : std::int8_t { Keypose = 0, Authors = 1 };

//! A DemoInput viewing matrices the caller owns (they must outlive it); joint_pos may be empty.
DemoInput demo_input(const Trajectory3& eef_pos, const QuatMatrix& eef_quat, const GripperQpos& gripper_qpos,
                     std::vector<double> gripper_command = {}, const RowMatrix& joint_pos = RowMatrix());

struct LabelConfig {
  Rules rules = Rules::Keypose;  //!< Authors: matching, align and events are not used
  SegmentConfig segment;
  GripperConfig gripper;
  Matching matching = Matching::Aligned;  //!< how grasps and releases find their intervals
  AlignConfig align;                      //!< parameters of Matching::Aligned
  EventConfig events;                     //!< options of the correspondence rules
};

struct DemoLabels {
  MotionTimeline motion;
  GripperTimeline gripper;
  std::vector<Event> events;
  Keyposes keyposes;
  std::vector<int> keypose_events;    //!< the event each keypose is the pose of
  std::vector<std::string> problems;  //!< why the demo is flagged; empty when it is fine
  std::vector<std::string> notes;     //!< what the alignment skipped; does not flag the demo
  bool labelled = false;              //!< false: the input was unusable, nothing else is set
};

//! The first range problem of a configuration, by the parameters' API names (keypose.LabelConfig's
//! fields), e.g. "window must be odd (a Savitzky-Golay window), got 40"; empty when it is valid.
//! label_demo assumes a valid configuration: callers check it first (Python does, on every
//! LabelConfig).
std::string label_config_problem(const LabelConfig& config);

//! Labels one demo. workflow == nullptr is auto mode. Never throws for bad data: unusable
//! input (empty, non-finite, mismatched lengths) gives labelled == false and a problem.
DemoLabels label_demo(const DemoInput& demo, const Workflow* workflow, const LabelConfig& config);

//! label_demo over all demos, in parallel over demos with `threads` OpenMP threads
//! (0: the OpenMP default).
std::vector<DemoLabels> label_demos(const std::vector<DemoInput>& demos, const Workflow* workflow,
                                    const LabelConfig& config, int threads = 0);

}  // namespace keypose
