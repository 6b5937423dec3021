#pragma once
//! Gripper timeline: closing and opening intervals from the finger joint positions and the
//! gripper command (docs/labelling.md, section 2).

#include <Eigen/Core>

#include <cstdint>
#include <string>
#include <vector>

namespace keypose {

//! (T, 2) finger joint positions (m), one row per frame.
using GripperQpos = Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>;

//! A read-only view of (T, 2) finger joint positions.
using GripperQposView = Eigen::Ref<const GripperQpos>;

//! Per-frame gripper motion and interval kinds.
enum class GripperMotion : std::int8_t { None = 0, Closing = 1, Opening = 2 };

struct GripperConfig {
  double change_threshold = 1e-4;  //!< width change per frame that counts as motion (m)
  int fill_gap = 5;                //!< longest gap of still frames filled inside a run (frames)
  int min_closing = 4;             //!< shortest kept closing (frames)
  double min_travel = 0.001;       //!< least width change of a kept interval (m): less is jitter
  int correction_window = 30;      //!< close-to-open distance below which a pair may be a correction (frames)
  int correction_min_moving = 10;  //!< moving frames between them that make it a real grasp
  double moving_speed = 0.05;      //!< end-effector speed of a moving frame (m/s)
  double closed_width = 0.02;      //!< final width below which a still gripper is closed (m)
  // Real-robot options.
  bool merge_hiccups = false;             //!< close / brief open / close becomes one closing
  int hiccup_max_open = 5;                //!< longest brief opening of a hiccup (frames)
  bool merge_idle_gaps = false;           //!< same-kind intervals across an idle gap merge
  int idle_gap_max = 60;                  //!< longest idle gap (frames)
  double idle_reversal_max = 0.001;       //!< largest width reversal inside an idle gap (m)
  bool keep_large_short = false;          //!< keep a short closing that moves the fingers far
  double large_short_min_travel = 0.005;  //!< width change that keeps a short closing (m)
  bool mask_setpoint_frames = false;      //!< mask per frame against a continuous set-point
  bool snap_to_command = true;            //!< start intervals where the binary command switched
                                          //!< (false: the first finger motion, as the authors)
};

struct GripperInterval {
  int start = 0;
  int end = 0;
  GripperMotion kind = GripperMotion::None;
  bool sentinel = false;  //!< appended 1-frame opening at the last frame
};

struct GripperTimeline {
  std::vector<double> width;                //!< (T,) finger opening q[:,0] - q[:,1] (m)
  std::vector<GripperMotion> frame_labels;  //!< (T,) after the command mask and the gap fill
  std::vector<GripperInterval> intervals;   //!< closings and openings in time order
  bool final_closed = false;                //!< closed at the last frame (command, else width)
  // What the filters removed, for the reason of a demo left with no interval.
  int raw_intervals = 0;        //!< closings and openings before the filters
  int dropped_short = 0;        //!< closings shorter than min_closing
  int dropped_corrections = 0;  //!< close-open pairs taken for corrections
  int dropped_leading = 0;      //!< openings before the first closing
  int dropped_jitter = 0;       //!< later intervals of the same kind in one command run,
                                //!< and intervals that move the fingers less than min_travel
};

//! Maximal runs of equal closing or opening labels, in time order.
std::vector<GripperInterval> runs_of(const std::vector<GripperMotion>& labels);

//! Why a demo has no gripper interval, for its flag: a constant gripper, or what the filters
//! dropped.
std::string no_interval_reason(const GripperTimeline& gripper);

//! The timeline of one demo. gripper_qpos is (T, 2); command has T values or is empty (no
//! mask); speed has T values (end-effector speed, m/s) used by the correction rule.
GripperTimeline gripper_timeline(const GripperQposView& gripper_qpos, const std::vector<double>& command,
                                 const std::vector<double>& speed, const GripperConfig& config);

}  // namespace keypose
