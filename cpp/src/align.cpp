#include "keypose/align.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace keypose {

namespace {

// Costs closer than this are ties (docs/labelling.md, section 3a).
constexpr double kTie = 1e-9;

// The least-cost alignment by dynamic programming over (next event, last anchor). The cost of
// section 3a is rewritten as skip_cost * n plus, per event given an interval, its empty cost,
// the weighted stretch from the previous anchor, the gripper-state disagreement since that
// anchor and -skip_cost; per event given nothing, miss_cost; and the weighted stretch and the
// disagreement from the last anchor to the end.
class Aligner {
 public:
  Aligner(const Workflow& workflow, const GripperTimeline& gripper, int n, const AlignConfig& config)
      : gripper_(gripper), config_(config), last_(n - 1) {
    for (std::size_t i = 0; i < workflow.events.size(); ++i) {
      const Primitive type = workflow.events[i].type;
      if (type != Primitive::Grasp && type != Primitive::Release) continue;
      index_.push_back(i);
      want_.push_back(type == Primitive::Grasp ? GripperMotion::Closing : GripperMotion::Opening);
      source_.push_back(source_frame(workflow.events[i].vlm_frame, workflow.reference_length, n));
    }
    m_ = static_cast<int>(index_.size());
    n_ = static_cast<int>(gripper.intervals.size());
    for (const GripperInterval& interval : gripper.intervals) {
      const int after = std::min(interval.end, last_);
      empty_.push_back(interval.kind == GripperMotion::Closing && !gripper.width.empty() &&
                       gripper.width[after] < config.empty_width);
    }
    // Prefix counts of the frames in which the demo's gripper is closed (section 3a).
    closed_before_.assign(static_cast<std::size_t>(last_) + 2, 0);
    bool closed = false;
    std::size_t next = 0;
    for (int frame = 0; frame <= last_; ++frame) {
      while (next < gripper.intervals.size() && gripper.intervals[next].start <= frame) {
        closed = gripper.intervals[next++].kind == GripperMotion::Closing;
      }
      closed_before_[frame + 1] = closed_before_[frame] + (closed ? 1 : 0);
    }
    memo_.assign(static_cast<std::size_t>(m_ + 1) * (m_ + 1) * (n_ + 1),
                 std::numeric_limits<double>::quiet_NaN());
  }

  GripperAssignment solve(std::size_t event_count) {
    GripperAssignment out;
    out.interval_of.assign(event_count, -1);
    const double base = config_.skip_cost * n_;
    out.cost = base + best(0, -1, -1);
    // Forward pass: at each event the smallest choice that still reaches the least cost.
    const double target = out.cost + kTie;
    double prefix = base;
    int p = -1, k = -1;
    chosen_.assign(m_, -1);
    for (int j = 0; j < m_; ++j) {
      bool assigned = false;
      for (int next = k + 1; next < n_; ++next) {
        if (gripper_.intervals[next].kind != want_[j]) continue;
        const double step = assign_cost(j, p, k, next);
        if (prefix + step + best(j + 1, j, next) <= target) {
          prefix += step;
          p = j;
          k = next;
          chosen_[j] = next;
          assigned = true;
          break;
        }
      }
      if (!assigned) prefix += config_.miss_cost;
    }
    for (int j = 0; j < m_; ++j) out.interval_of[index_[j]] = chosen_[j];
    return out;
  }

  // Problems in the order of section 3a: events given nothing, then timing conflicts.
  void report(const Workflow& workflow, GripperAssignment& out, std::vector<std::string>& problems) const {
    for (int j = 0; j < m_; ++j) {
      if (chosen_[j] >= 0) continue;
      problems.push_back(event_label(workflow, index_[j]) + (want_[j] == GripperMotion::Closing
                                                                 ? ": no closing interval fits it"
                                                                 : ": no opening interval fits it"));
    }
    const double limit = std::log(config_.max_stretch);
    int p = -1;
    for (int q = 0; q < m_; ++q) {
      if (chosen_[q] < 0) continue;
      if (p >= 0) {
        const int frames = gripper_.intervals[chosen_[q]].start - gripper_.intervals[chosen_[p]].start;
        const int expected = source_[q] - source_[p];
        if (stretch(frames, expected) > limit) {
          problems.push_back(event_label(workflow, index_[q]) + ": " + std::to_string(frames) +
                             " frames after " + event_label(workflow, index_[p]) +
                             " where the workflow expects about " + std::to_string(expected));
        }
      }
      p = q;
    }
    std::vector<bool> used(n_, false);
    for (int j = 0; j < m_; ++j) {
      if (chosen_[j] >= 0) used[chosen_[j]] = true;
    }
    for (int k = 0; k < n_; ++k) {
      if (used[k]) continue;
      const GripperInterval& interval = gripper_.intervals[k];
      std::string note = std::string("extra ") +
                         (interval.kind == GripperMotion::Closing ? "closing" : "opening") + " [" +
                         std::to_string(interval.start) + ", " + std::to_string(interval.end) + ") skipped";
      if (empty_[k]) note += " (closed on nothing)";
      if (interval.sentinel) note += " (sentinel)";
      out.notes.push_back(note);
      // The fingers opened fully, then closed on something no grasp of the workflow takes (a
      // re-grip of what they hold does not open fully first).
      const std::vector<double>& width = gripper_.width;
      const bool opened_fully =
          !width.empty() && width[std::max(interval.start - 1, 0)] >=
                                *std::max_element(width.begin(), width.end()) - config_.empty_width;
      if (interval.kind == GripperMotion::Closing && !empty_[k] && !interval.sentinel && opened_fully) {
        problems.push_back("more objects handled than the workflow describes: the closing [" +
                           std::to_string(interval.start) + ", " + std::to_string(interval.end) +
                           ") holds something and no grasp takes it");
      }
    }
  }

 private:
  double stretch(double frames, double expected) const {
    const double c = config_.time_constant;
    return std::fabs(std::log((frames + c) / (expected + c)));
  }

  // Frames of [from, to) where the demo's gripper state differs from `closed`, per frame of
  // the demo, times state_cost.
  double disagreement(int from, int to, bool closed) const {
    from = std::clamp(from, 0, last_ + 1);
    to = std::clamp(to, from, last_ + 1);
    const int shut = closed_before_[to] - closed_before_[from];
    const int frames = closed ? (to - from) - shut : shut;
    return config_.state_cost * frames / (last_ + 1);
  }

  // The candidate's gripper state after the anchor of event p (open at the start).
  bool closed_after(int p) const { return p >= 0 && want_[p] == GripperMotion::Closing; }

  int anchor_start(int k) const { return k < 0 ? 0 : gripper_.intervals[k].start; }
  double anchor_frame(int k) const { return k < 0 ? 0.0 : gripper_.intervals[k].start; }
  double anchor_source(int p) const { return p < 0 ? 0.0 : source_[p]; }

  // Cost of giving event j interval `next` after the anchor (p, k).
  double assign_cost(int j, int p, int k, int next) const {
    double cost = -config_.skip_cost;
    if (want_[j] == GripperMotion::Closing && empty_[next]) cost += config_.empty_cost;
    const double weight = p < 0 ? config_.anchor_weight : 1.0;
    cost += weight * stretch(gripper_.intervals[next].start - anchor_frame(k), source_[j] - anchor_source(p));
    cost += disagreement(anchor_start(k), gripper_.intervals[next].start, closed_after(p));
    return cost;
  }

  // Least cost of events j.. given the last anchor (event p, interval k); -1, -1: the start.
  double best(int j, int p, int k) {
    const std::size_t key = (static_cast<std::size_t>(j) * (m_ + 1) + (p + 1)) * (n_ + 1) + (k + 1);
    if (!std::isnan(memo_[key])) return memo_[key];
    double value;
    if (j == m_) {
      value = config_.anchor_weight * stretch(last_ - anchor_frame(k), last_ - anchor_source(p)) +
              disagreement(anchor_start(k), last_ + 1, closed_after(p));
    } else {
      value = config_.miss_cost + best(j + 1, p, k);
      for (int next = k + 1; next < n_; ++next) {
        if (gripper_.intervals[next].kind != want_[j]) continue;
        value = std::min(value, assign_cost(j, p, k, next) + best(j + 1, j, next));
      }
    }
    memo_[key] = value;
    return value;
  }

  const GripperTimeline& gripper_;
  const AlignConfig& config_;
  int last_;                         // T - 1
  int m_ = 0, n_ = 0;                // gripper events, intervals
  std::vector<std::size_t> index_;   // workflow index of each gripper event
  std::vector<GripperMotion> want_;  // interval kind each needs
  std::vector<int> source_;          // source frame of each
  std::vector<bool> empty_;          // per interval: a closing on nothing
  std::vector<int> closed_before_;   // frames in [0, t) with the gripper closed, t = 0..T
  std::vector<double> memo_;
  std::vector<int> chosen_;  // per gripper event: interval or -1
};

}  // namespace

GripperAssignment align_gripper_events(const Workflow& workflow, const GripperTimeline& gripper, int n,
                                       const AlignConfig& config, std::vector<std::string>& problems) {
  Aligner aligner(workflow, gripper, std::max(n, 1), config);
  GripperAssignment out = aligner.solve(workflow.events.size());
  aligner.report(workflow, out, problems);
  return out;
}

}  // namespace keypose
