#include "keypose/gripper.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace keypose {

namespace {

using Motion = GripperMotion;

Motion opposite(Motion m) {
  return m == Motion::Closing ? Motion::Opening : (m == Motion::Opening ? Motion::Closing : m);
}

// Frames whose measured motion contradicts the command are set to none.
void mask_by_command(std::vector<Motion>& labels, const std::vector<double>& command,
                     bool per_frame_setpoint) {
  const int n = static_cast<int>(labels.size());
  for (int t = 1; t < n; ++t) {
    Motion commanded = Motion::None;
    if (per_frame_setpoint) {
      // A larger set-point means more closed; no change contradicts nothing.
      const double change = command[t] - command[t - 1];
      commanded = change > 0 ? Motion::Closing : (change < 0 ? Motion::Opening : Motion::None);
    } else {
      // Binary command (-1 open, +1 closed): its run says which way the fingers should go.
      commanded = command[t] > 0 ? Motion::Closing : Motion::Opening;
    }
    if (commanded != Motion::None && labels[t] == opposite(commanded)) labels[t] = Motion::None;
  }
}

void fill_gaps(std::vector<Motion>& labels, int max_gap) {
  const int n = static_cast<int>(labels.size());
  int last_labelled = -1;
  for (int t = 0; t < n; ++t) {
    if (labels[t] == Motion::None) continue;
    const int gap = t - last_labelled - 1;
    if (last_labelled >= 0 && gap > 0 && gap <= max_gap && labels[last_labelled] == labels[t]) {
      std::fill(labels.begin() + last_labelled + 1, labels.begin() + t, labels[t]);
    }
    last_labelled = t;
  }
}

// Real-robot option: close, brief open, close (touching) is one closing.
std::vector<GripperInterval> merge_hiccups(const std::vector<GripperInterval>& in, int max_open) {
  std::vector<GripperInterval> out;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (!out.empty() && i + 1 < in.size() && out.back().kind == Motion::Closing &&
        in[i].kind == Motion::Opening && in[i + 1].kind == Motion::Closing && out.back().end == in[i].start &&
        in[i].end == in[i + 1].start && in[i].end - in[i].start <= max_open) {
      out.back().end = in[i + 1].end;
      ++i;
      continue;
    }
    out.push_back(in[i]);
  }
  return out;
}

// Real-robot option: same-kind neighbours across an idle gap that does not reverse merge.
std::vector<GripperInterval> merge_idle_gaps(const std::vector<GripperInterval>& in,
                                             const std::vector<double>& width, int max_gap,
                                             double max_reversal) {
  std::vector<GripperInterval> out;
  for (const GripperInterval& interval : in) {
    if (!out.empty()) {
      GripperInterval& last = out.back();
      const int gap = interval.start - last.end;
      if (last.kind == interval.kind && gap <= max_gap) {
        const double reference = width[last.end - 1];
        bool reversed = false;
        for (int t = last.end; t < interval.start && !reversed; ++t) {
          const double against = last.kind == Motion::Closing ? width[t] - reference : reference - width[t];
          reversed = against > max_reversal;
        }
        if (!reversed) {
          last.end = interval.end;
          continue;
        }
      }
    }
    out.push_back(interval);
  }
  return out;
}

}  // namespace

std::vector<GripperInterval> runs_of(const std::vector<GripperMotion>& labels) {
  std::vector<GripperInterval> intervals;
  const int n = static_cast<int>(labels.size());
  for (int t = 0; t < n; ++t) {
    if (labels[t] == Motion::None) continue;
    if (!intervals.empty() && intervals.back().end == t && intervals.back().kind == labels[t]) {
      intervals.back().end = t + 1;
    } else {
      intervals.push_back({t, t + 1, labels[t], false});
    }
  }
  return intervals;
}

GripperTimeline gripper_timeline(const GripperQposView& gripper_qpos, const std::vector<double>& command,
                                 const std::vector<double>& speed, const GripperConfig& config) {
  const int n = static_cast<int>(gripper_qpos.rows());
  if (n < 1) throw std::invalid_argument("gripper_timeline: empty gripper trajectory");
  if (!command.empty() && static_cast<int>(command.size()) != n) {
    throw std::invalid_argument("gripper_timeline: command length differs from gripper_qpos");
  }
  if (static_cast<int>(speed.size()) != n) {
    throw std::invalid_argument("gripper_timeline: speed length differs from gripper_qpos");
  }
  GripperTimeline g;
  g.width.resize(n);
  for (int t = 0; t < n; ++t) g.width[t] = gripper_qpos(t, 0) - gripper_qpos(t, 1);

  // 1. Per-frame motion.
  g.frame_labels.assign(n, Motion::None);
  for (int t = 1; t < n; ++t) {
    const double change = g.width[t] - g.width[t - 1];
    if (change > config.change_threshold) g.frame_labels[t] = Motion::Opening;
    if (change < -config.change_threshold) g.frame_labels[t] = Motion::Closing;
  }
  // 2-3. Command mask, gap fill.
  if (!command.empty()) mask_by_command(g.frame_labels, command, config.mask_setpoint_frames);
  fill_gaps(g.frame_labels, config.fill_gap);

  // 4. Intervals, with the real-robot merges.
  std::vector<GripperInterval> intervals = runs_of(g.frame_labels);
  if (config.merge_hiccups) intervals = merge_hiccups(intervals, config.hiccup_max_open);
  if (config.merge_idle_gaps) {
    intervals = merge_idle_gaps(intervals, g.width, config.idle_gap_max, config.idle_reversal_max);
  }

  // 4b. An interval that moves the fingers less than min_travel in all is jitter (an open
  // hand's width wanders by a tenth of a millimetre a frame on real grippers).
  {
    std::vector<GripperInterval> moved;
    for (const GripperInterval& interval : intervals) {
      if (std::abs(g.width[interval.end - 1] - g.width[interval.start - 1]) < config.min_travel) {
        ++g.dropped_jitter;
        continue;
      }
      moved.push_back(interval);
    }
    intervals = std::move(moved);
  }

  // 4c. With a binary command, one interval per command run: a later closing in the same
  // closed run (or opening in the same open run) is finger-width jitter while the fingers
  // are already at rest.
  const bool binary_command = !command.empty() && !config.mask_setpoint_frames;
  if (binary_command) {
    std::vector<GripperInterval> first_per_run;
    int last_run = -1;
    int run = 0, scanned = 0;  // command run index of frame `scanned`
    for (const GripperInterval& interval : intervals) {
      for (; scanned < interval.start; ++scanned) run += (command[scanned + 1] > 0) != (command[scanned] > 0);
      if (run == last_run && !first_per_run.empty() && first_per_run.back().kind == interval.kind) {
        ++g.dropped_jitter;
        continue;
      }
      first_per_run.push_back(interval);
      last_run = run;
    }
    intervals = std::move(first_per_run);
  }

  // 5. Short closings.
  g.raw_intervals = static_cast<int>(intervals.size()) + g.dropped_jitter;
  std::vector<GripperInterval> kept;
  for (const GripperInterval& interval : intervals) {
    const int length = interval.end - interval.start;
    if (interval.kind == Motion::Closing && length < config.min_closing) {
      const double travel = g.width[interval.start - 1] - g.width[interval.end - 1];
      // A fast closing is real when it closes the fingers far, with the command (or the
      // real-robot option) to confirm it.
      const bool confirmed = config.keep_large_short || (binary_command && command[interval.start] > 0);
      if (!(confirmed && travel >= config.large_short_min_travel)) {
        ++g.dropped_short;
        continue;
      }
    }
    kept.push_back(interval);
  }

  // 6. Corrections: close then open soon after, with the arm nearly still between them.
  std::vector<GripperInterval> corrected;
  for (std::size_t i = 0; i < kept.size(); ++i) {
    if (i + 1 < kept.size() && kept[i].kind == Motion::Closing && kept[i + 1].kind == Motion::Opening &&
        kept[i + 1].start - kept[i].start < config.correction_window) {
      int moving = 0;
      for (int t = kept[i].end; t < kept[i + 1].start; ++t) moving += speed[t] > config.moving_speed;
      if (moving < config.correction_min_moving) {
        ++g.dropped_corrections;
        ++i;
        continue;
      }
    }
    corrected.push_back(kept[i]);
  }

  // 7. Openings before the first closing, unless the binary command says the gripper starts
  // closed (a demo that begins holding the object releases it).
  const bool starts_closed = binary_command && command[0] > 0;
  auto first_closing = std::find_if(corrected.begin(), corrected.end(),
                                    [](const auto& iv) { return iv.kind == Motion::Closing; });
  if (starts_closed) first_closing = corrected.begin();
  g.dropped_leading = static_cast<int>(first_closing - corrected.begin());
  g.intervals.assign(first_closing, corrected.end());

  // 8. A demo that ends holding has no release: none is invented (the authors' labeller appends
  // a 1-frame sentinel opening on the last frame; reference mode, authors.cpp, keeps it).
  // 9. The fingers follow the command a frame or more late: an interval that agrees with the
  // binary command starts where that command run starts.
  if (config.snap_to_command && !config.mask_setpoint_frames && !command.empty()) {
    int previous_end = 0;
    for (GripperInterval& interval : g.intervals) {
      const bool closed = command[interval.start] > 0;
      const bool agrees = (interval.kind == Motion::Closing) == closed;
      if (!interval.sentinel && agrees) {
        int start = interval.start;
        while (start > previous_end && (command[start - 1] > 0) == closed) --start;
        interval.start = start;
      }
      previous_end = interval.end;
    }
  }
  g.final_closed = binary_command ? command[n - 1] > 0 : g.width[n - 1] < config.closed_width;
  return g;
}

std::string no_interval_reason(const GripperTimeline& gripper) {
  if (gripper.raw_intervals == 0) {
    return std::string("gripper never opens or closes (constant, ") +
           (gripper.final_closed ? "closed" : "open") + ")";
  }
  std::string reason = "no gripper interval kept: the fingers move, but the labeller dropped";
  const char* sep = " ";
  auto part = [&](int count, const char* one, const char* many) {
    if (count == 0) return;
    reason += sep + std::to_string(count) + " " + (count == 1 ? one : many);
    sep = ", ";
  };
  part(gripper.dropped_short, "closing shorter than min_closing", "closings shorter than min_closing");
  part(gripper.dropped_corrections, "close-open pair taken for a correction",
       "close-open pairs taken for corrections");
  part(gripper.dropped_leading, "opening before the first closing", "openings before the first closing");
  part(gripper.dropped_jitter, "interval of finger-width jitter in a command run",
       "intervals of finger-width jitter in command runs");
  return reason;
}

}  // namespace keypose
