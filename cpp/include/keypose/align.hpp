#pragma once
//! Time-aware alignment of a workflow's grasps and releases to a demo's gripper intervals
//! (docs/labelling.md, section 3a): a least-cost, order-preserving choice that copes with extra
//! gripper cycles (missed grasps, re-grasps, brief re-grips) where ordinal matching does not.

#include "keypose/events.hpp"
#include "keypose/gripper.hpp"

#include <cstdint>
#include <string>
#include <vector>

namespace keypose {

//! How grasps and releases find their gripper intervals.
enum class Matching : std::int8_t {
  Ordinal = 0,  //!< the authors' mode: the k-th grasp takes the k-th closing
  Aligned = 1,  //!< least-cost alignment of the workflow's timing (section 3a)
};

struct AlignConfig {
  double time_constant = 20.0;  //!< frames added to both durations of a stretch ratio
  double anchor_weight = 0.25;  //!< weight of the stretches from the start and to the end
  double state_cost = 5.0;      //!< per share of the demo where the gripper state disagrees
  double miss_cost = 3.0;       //!< per grasp or release given no interval
  double skip_cost = 0.25;      //!< per interval given to no event
  double empty_width = 0.01;    //!< width after a closing below which it closed on nothing (m)
  double empty_cost = 1.0;      //!< per grasp given an empty closing
  double max_stretch = 3.0;     //!< duration ratio between matched events that is flagged
};

//! The alignment's choice for one demo.
struct GripperAssignment {
  std::vector<int> interval_of;    //!< per workflow event: gripper interval index, or -1
  double cost = 0.0;               //!< the least cost (section 3a)
  std::vector<std::string> notes;  //!< intervals given to no event, in time order
};

//! Which interval each grasp and release takes by the alignment of section 3a; other
//! primitives get -1. `n` is the number of frames of the demo. Problems (events given nothing,
//! timing conflicts) are appended to `problems`.
GripperAssignment align_gripper_events(const Workflow& workflow, const GripperTimeline& gripper, int n,
                                       const AlignConfig& config, std::vector<std::string>& problems);

}  // namespace keypose
