#include "keypose/authors.hpp"

#include <algorithm>
#include <cmath>
#include <set>

namespace keypose::authors {

namespace {

using Motion = GripperMotion;

// Working ranges below this (m) leave an axis out of the slow-motion layer.
constexpr double kMinWorkingRange = 1e-6;
constexpr int kNone = -1;

// The Savitzky-Golay window for n frames: shortened to the largest odd length on short demos,
// an even window lengthened by one; 0 when the positions stay unsmoothed.
int smoothing_window(int window, int polyorder, int n) {
  if (n < window) {
    window = n % 2 == 1 ? n : n - 1;
    if (window < 3) return 0;
  }
  if (window % 2 == 0) window += 1;
  return window <= n && window > polyorder ? window : 0;
}

// Per-axis labels with the runs shorter than min_segment set to 0; the kept runs' starts and
// ends are added to boundaries.
AxisLabels kept_runs(const AxisLabels& labels, int min_segment, std::set<int>& boundaries) {
  const int n = static_cast<int>(labels.rows());
  AxisLabels kept = AxisLabels::Zero(n, 3);
  for (int axis = 0; axis < 3; ++axis) {
    int start = 0;
    for (int t = 1; t <= n; ++t) {
      if (t < n && labels(t, axis) == labels(start, axis)) continue;
      if (t - start >= min_segment) {
        for (int f = start; f < t; ++f) kept(f, axis) = labels(start, axis);
        boundaries.insert(start);
        boundaries.insert(t);
      }
      start = t;
    }
  }
  return kept;
}

std::int8_t dominant_label(const AxisLabels& kept, int axis, int start, int end, double stable_fraction) {
  int zeros = 0, up = 0, down = 0;
  for (int t = start; t < end; ++t) {
    const int label = kept(t, axis);
    zeros += label == 0;
    up += label > 0;
    down += label < 0;
  }
  if (zeros >= (end - start) * stable_fraction) return 0;
  if (up >= down) return up > 0 ? 1 : 0;
  return down > 0 ? -1 : 0;
}

// Slow-motion sub-phases of one stable phase [p0, p1).
std::vector<MotionInterval> slow_sub_phases(const Trajectory3& smoothed, int p0, int p1,
                                            const Eigen::RowVector3d& range, const SegmentConfig& config) {
  const int h = config.subtle_half_window;
  std::vector<MotionInterval> runs;
  for (int t = p0; t < p1; ++t) {
    const int lo = std::max(p0, t - h);
    const int hi = std::min(p1 - 1, t + h);
    Signature s{0, 0, 0};
    for (int axis = 0; axis < 3; ++axis) {
      if (range[axis] < kMinWorkingRange) continue;
      const double d = smoothed(hi, axis) - smoothed(lo, axis);
      if (std::abs(d) >= config.subtle_range_fraction * range[axis]) s[axis] = d > 0 ? 2 : -2;
    }
    if (!runs.empty() && runs.back().signature == s) {
      runs.back().end = t + 1;
    } else {
      runs.push_back({t, t + 1, s});
    }
  }
  // A short run is absorbed by the previous kept run; a short first run stays on its own.
  std::vector<MotionInterval> kept;
  for (const MotionInterval& run : runs) {
    if (run.end - run.start < config.min_segment && !kept.empty()) {
      kept.back().end = run.end;
    } else if (!kept.empty() && kept.back().signature == run.signature) {
      kept.back().end = run.end;
    } else {
      kept.push_back(run);
    }
  }
  // Adjacent moving sub-phases combine unless an axis reverses; the later signs win.
  std::vector<MotionInterval> combined;
  for (const MotionInterval& run : kept) {
    if (!combined.empty() && !is_stable(combined.back().signature) && !is_stable(run.signature) &&
        !reverses(combined.back().signature, run.signature)) {
      combined.back().end = run.end;
      for (int axis = 0; axis < 3; ++axis) {
        if (run.signature[axis] != 0) combined.back().signature[axis] = run.signature[axis];
      }
    } else {
      combined.push_back(run);
    }
  }
  return combined;
}

}  // namespace

MotionTimeline segment_motion(const Trajectory3View& positions, const SegmentConfig& config) {
  const int n = static_cast<int>(positions.rows());
  MotionTimeline m;
  const int window = smoothing_window(config.window, config.polyorder, n);
  m.smoothed = window == 0 ? Trajectory3(positions) : smooth_positions(positions, window, config.polyorder);
  m.velocity_interval = config.velocity_interval;
  m.average_width = config.window / 2;
  m.axis_labels = label_axes(
      moving_average_same(velocities(m.smoothed, m.velocity_interval), m.average_width), config.theta);
  m.moving.assign(n, 0);  // no onset speed: the authors' rules do not read it
  if (n < 2) return m;

  std::set<int> candidates{0, n};
  const AxisLabels kept = kept_runs(m.axis_labels, config.min_segment, candidates);
  m.boundaries = {0};
  for (int b : candidates) {
    if (b - m.boundaries.back() >= config.min_boundary_gap) m.boundaries.push_back(b);
  }
  if (m.boundaries.back() != n) m.boundaries.push_back(n);

  for (std::size_t i = 0; i + 1 < m.boundaries.size(); ++i) {
    MotionInterval segment{m.boundaries[i], m.boundaries[i + 1], {0, 0, 0}};
    for (int axis = 0; axis < 3; ++axis) {
      segment.signature[axis] =
          dominant_label(kept, axis, segment.start, segment.end, config.stable_fraction);
    }
    if (!m.segments.empty() && m.segments.back().signature == segment.signature) {
      m.segments.back().end = segment.end;
    } else {
      m.segments.push_back(segment);
    }
  }
  m.phases = combine_phases(m.segments);

  const Eigen::RowVector3d range = m.smoothed.colwise().maxCoeff() - m.smoothed.colwise().minCoeff();
  for (std::size_t p = 0; p < m.phases.size(); ++p) {
    const MotionInterval& phase = m.phases[p];
    std::vector<MotionInterval> pieces{phase};
    if (is_stable(phase.signature) && phase.end - phase.start >= config.min_segment) {
      pieces = slow_sub_phases(m.smoothed, phase.start, phase.end, range, config);
    }
    for (const MotionInterval& piece : pieces) {
      m.timeline.push_back(piece);
      m.timeline_phase.push_back(static_cast<int>(p));
      if (!is_stable(piece.signature)) {
        std::fill(m.moving.begin() + piece.start, m.moving.begin() + piece.end, 1);
      }
    }
  }
  m.timeline_speed = interval_speeds(positions, m.timeline, config.velocity_interval);
  return m;
}

namespace {

Motion opposite(Motion m) {
  return m == Motion::Closing ? Motion::Opening : Motion::Closing;
}

// From the first frame whose motion contradicts the command, the rest of that command run
// (or, for a continuous set-point, only the contradicting frames) becomes none.
void mask_by_command(std::vector<Motion>& labels, const std::vector<double>& command,
                     bool only_contradicting) {
  const int n = static_cast<int>(labels.size());
  int i = 0;
  while (i < n) {
    const double c = command[i];
    const Motion against = c == -1.0 ? Motion::Closing : (c == 1.0 ? Motion::Opening : Motion::None);
    if (against == Motion::None || labels[i] != against) {
      ++i;
      continue;
    }
    labels[i] = Motion::None;
    int j = i + 1;
    while (j < n && command[j] == c && (!only_contradicting || labels[j] == against)) {
      labels[j++] = Motion::None;
    }
    i = j;
  }
}

// For each kind in turn, a run followed by at most max_gap + 1 other frames and another run of
// that kind is joined, unless the gap reaches within max_gap frames of the end or meets the
// other kind (the frame right after the run is not looked at).
void fill_gaps(std::vector<Motion>& labels, int max_gap) {
  const int n = static_cast<int>(labels.size());
  for (Motion kind : {Motion::Opening, Motion::Closing}) {
    int i = 0;
    while (i < n) {
      if (labels[i] != kind) {
        ++i;
        continue;
      }
      int j = i + 1;
      while (j < n && labels[j] == kind) ++j;
      if (j + max_gap < n) {
        for (int k = j + 1; k < std::min(j + max_gap + 2, n); ++k) {
          if (labels[k] == kind) {
            std::fill(labels.begin() + j, labels.begin() + k, kind);
            break;
          }
          if (labels[k] != Motion::None) break;
        }
      }
      i = j;
    }
  }
}

// Real-robot option: a, short b, c of a's kind, contiguous within max_hiccup frames.
std::vector<GripperInterval> merge_hiccups(const std::vector<GripperInterval>& in, int max_hiccup) {
  if (max_hiccup <= 0 || in.size() < 3) return in;
  std::vector<GripperInterval> out;
  std::size_t k = 0;
  while (k < in.size()) {
    if (k + 2 < in.size()) {
      const GripperInterval &a = in[k], &b = in[k + 1], &c = in[k + 2];
      const int gap_ab = b.start - a.end, gap_bc = c.start - b.end;
      if (a.kind == c.kind && a.kind != b.kind && b.end - b.start <= max_hiccup && gap_ab >= 0 &&
          gap_ab <= max_hiccup && gap_bc >= 0 && gap_bc <= max_hiccup) {
        out.push_back({a.start, c.end, a.kind, false});
        k += 3;
        continue;
      }
    }
    out.push_back(in[k++]);
  }
  return out;
}

// Real-robot option: same-kind neighbours whose width across the gap does not go back by
// more than the tolerance merge.
std::vector<GripperInterval> merge_interrupted(const std::vector<GripperInterval>& in,
                                               const std::vector<double>& width, int max_gap,
                                               double tolerance) {
  if (in.size() < 2 || max_gap <= 0) return in;
  const int last = static_cast<int>(width.size()) - 1;
  auto at = [&](int t) { return width[std::clamp(t, 0, last)]; };
  std::vector<GripperInterval> out{in[0]};
  for (std::size_t i = 1; i < in.size(); ++i) {
    GripperInterval& prev = out.back();
    const int gap = in[i].start - prev.end;
    if (in[i].kind == prev.kind && gap >= 0 && gap <= max_gap) {
      const double delta = at(in[i].start) - at(prev.end);
      if (prev.kind == Motion::Closing ? delta <= tolerance : delta >= -tolerance) {
        prev = {prev.start, in[i].end, prev.kind, false};
        continue;
      }
    }
    out.push_back(in[i]);
  }
  return out;
}

}  // namespace

GripperTimeline gripper_timeline(const GripperQposView& gripper_qpos, const std::vector<double>& command,
                                 const MotionTimeline& motion, const GripperConfig& config) {
  const int n = static_cast<int>(gripper_qpos.rows());
  GripperTimeline g;
  g.width.resize(n);
  for (int t = 0; t < n; ++t) g.width[t] = gripper_qpos(t, 0) - gripper_qpos(t, 1);
  g.frame_labels.assign(n, Motion::None);
  // The authors read the final state from the width; the flag of a constant gripper reads the
  // binary command where there is one (a Panda closed on a can is wider than closed_width).
  const bool width_closed = n > 0 && g.width[n - 1] < config.closed_width;
  const bool binary_command = !command.empty() && !config.mask_setpoint_frames;
  g.final_closed = binary_command && n > 0 ? command[n - 1] > 0 : width_closed;
  if (n < 2) return g;

  // Frame t is labelled by the change from t to t + 1.
  std::vector<Motion> labels(n - 1, Motion::None);
  for (int t = 0; t + 1 < n; ++t) {
    const double change = g.width[t + 1] - g.width[t];
    if (change > config.change_threshold) labels[t] = Motion::Opening;
    if (change < -config.change_threshold) labels[t] = Motion::Closing;
  }
  if (!command.empty()) mask_by_command(labels, command, config.mask_setpoint_frames);
  fill_gaps(labels, config.fill_gap);
  std::copy(labels.begin(), labels.end(), g.frame_labels.begin());

  std::vector<GripperInterval> intervals = runs_of(labels);
  g.raw_intervals = static_cast<int>(intervals.size());
  // The sentinel: the opposite of the last interval (or, with none, of the final state).
  const Motion last =
      !intervals.empty() ? intervals.back().kind : (width_closed ? Motion::Closing : Motion::Opening);
  intervals.push_back({n - 1, n, opposite(last), true});
  if (config.merge_hiccups) intervals = merge_hiccups(intervals, config.hiccup_max_open);
  if (config.merge_idle_gaps) {
    intervals = merge_interrupted(intervals, g.width, config.idle_gap_max, config.idle_reversal_max);
  }

  // Short closings, unless the option keeps those that move the fingers far.
  std::vector<GripperInterval> kept;
  for (const GripperInterval& iv : intervals) {
    if (iv.kind == Motion::Closing && iv.end - iv.start < config.min_closing) {
      const double travel = std::abs(g.width[std::min(iv.end, n - 1)] - g.width[iv.start]);
      if (!(config.keep_large_short && config.large_short_min_travel > 0 &&
            travel >= config.large_short_min_travel)) {
        g.dropped_short += !iv.sentinel;
        continue;
      }
    }
    kept.push_back(iv);
  }

  // Frames of fast moving timeline intervals inside [from, to).
  auto fast_frames = [&](int from, int to) {
    int frames = 0;
    for (std::size_t i = 0; i < motion.timeline.size(); ++i) {
      const MotionInterval& mv = motion.timeline[i];
      if (is_stable(mv.signature) || !(motion.timeline_speed[i] > config.moving_speed)) continue;
      frames += std::max(0, std::min(mv.end, to) - std::max(mv.start, from));
    }
    return frames;
  };
  std::size_t i = 0;
  while (i < kept.size() && kept[i].kind != Motion::Closing) ++i;
  if (i == kept.size()) i = 0;  // no closing at all: openings stay
  g.dropped_leading = static_cast<int>(i);
  for (; i < kept.size(); ++i) {
    if (kept[i].kind == Motion::Closing && i + 1 < kept.size() && kept[i + 1].kind == Motion::Opening &&
        kept[i + 1].start - kept[i].end <= config.correction_window &&
        fast_frames(kept[i].end, kept[i + 1].start) < config.correction_min_moving) {
      ++g.dropped_corrections;
      ++i;
      continue;
    }
    g.intervals.push_back(kept[i]);
  }
  return g;
}

std::vector<Event> correct_events(const Workflow* workflow, const MotionTimeline& motion,
                                  const GripperTimeline& gripper, int num_frames,
                                  std::vector<std::string>& problems) {
  std::vector<Event> events;
  std::vector<int> interval_of;  // gripper interval of each grasp and release, kNone otherwise
  if (workflow == nullptr) {
    for (std::size_t k = 0; k < gripper.intervals.size(); ++k) {
      const GripperInterval& iv = gripper.intervals[k];
      Event e;
      e.type = iv.kind == Motion::Closing ? Primitive::Grasp : Primitive::Release;
      e.frame = e.source_frame = iv.start;
      e.matched = true;
      events.push_back(e);
      interval_of.push_back(static_cast<int>(k));
    }
  } else {
    for (const WorkflowEvent& w : workflow->events) {
      Event e;
      e.type = w.type;
      e.subtask = w.subtask;
      e.frame = e.source_frame = w.vlm_frame;
      events.push_back(e);
    }
    interval_of.assign(events.size(), kNone);
    auto fail = [&](std::size_t i, const std::string& why) {
      problems.push_back(event_label(*workflow, i) + ": " + why);
    };
    auto match = [&](std::size_t i, int frame) {
      events[i].frame = frame;
      events[i].matched = true;
    };
    // The k-th grasp takes the k-th closing, the k-th release the k-th opening.
    std::vector<int> closings, openings, matched_openings;
    for (std::size_t k = 0; k < gripper.intervals.size(); ++k) {
      (gripper.intervals[k].kind == Motion::Closing ? closings : openings).push_back(static_cast<int>(k));
    }
    std::size_t next_closing = 0, next_opening = 0;
    for (std::size_t i = 0; i < events.size(); ++i) {
      if (events[i].type == Primitive::Grasp) {
        if (next_closing == closings.size()) {
          fail(i, "no closing interval left");
          continue;
        }
        interval_of[i] = closings[next_closing++];
      } else if (events[i].type == Primitive::Release) {
        if (next_opening == openings.size()) {
          fail(i, "no opening interval left");
          continue;
        }
        interval_of[i] = openings[next_opening++];
        matched_openings.push_back(interval_of[i]);
      } else {
        continue;
      }
      match(i, gripper.intervals[interval_of[i]].start);
    }

    // Timeline intervals as the authors list them: moving ones, then stable ones.
    std::vector<int> moving_then_stable;
    for (int pass = 0; pass < 2; ++pass) {
      for (std::size_t k = 0; k < motion.timeline.size(); ++k) {
        if (is_stable(motion.timeline[k].signature) == (pass == 1)) {
          moving_then_stable.push_back(static_cast<int>(k));
        }
      }
    }
    std::set<int> used;  // positions in moving_then_stable taken by a detach or a fallback
    for (std::size_t i = 0; i < events.size(); ++i) {
      if (events[i].type == Primitive::Detach) {
        std::size_t g = i;
        while (g > 0 && events[g - 1].type != Primitive::Grasp) --g;
        if (g == 0 || interval_of[g - 1] == kNone) {
          fail(i, "no matched grasp before it");
          continue;
        }
        const GripperInterval& closing = gripper.intervals[interval_of[g - 1]];
        bool during_motion = false;
        for (const MotionInterval& mv : motion.timeline) {
          during_motion |= !is_stable(mv.signature) && mv.start <= closing.end && closing.end < mv.end;
        }
        int frame = closing.end;
        for (std::size_t p = 0; !during_motion && p < moving_then_stable.size(); ++p) {
          const MotionInterval& mv = motion.timeline[moving_then_stable[p]];
          if (is_stable(mv.signature)) break;
          if (mv.start > closing.end && !used.count(static_cast<int>(p))) {
            frame = std::max(frame, mv.start);
            used.insert(static_cast<int>(p));
            break;
          }
        }
        match(i, frame);
      }
    }
    for (std::size_t i = 0; i < events.size(); ++i) {
      if (events[i].type == Primitive::Interact) {
        std::size_t r = i + 1;
        while (r < events.size() && events[r].type != Primitive::Release) ++r;
        if (r == events.size() || interval_of[r] == kNone) {
          fail(i, "no matched release after it");
          continue;
        }
        const int release = gripper.intervals[interval_of[r]].start;
        int holder = kNone;
        for (std::size_t k = 0; k < motion.timeline.size() && holder == kNone; ++k) {
          if (motion.timeline[k].start <= release && release < motion.timeline[k].end) {
            holder = static_cast<int>(k);
          }
        }
        int frame = kNone;
        if (holder != kNone && !is_stable(motion.timeline[holder].signature)) {
          frame = motion.timeline[holder].start;
        } else if (holder != kNone) {
          for (int k = holder - 1; k >= 0 && frame == kNone; --k) {
            const MotionInterval& mv = motion.timeline[k];
            if (!is_stable(mv.signature) && mv.end <= motion.timeline[holder].start) frame = mv.start;
          }
        }
        for (std::size_t p = 0; frame == kNone && p < moving_then_stable.size(); ++p) {
          const MotionInterval& mv = motion.timeline[moving_then_stable[p]];
          if (mv.end <= release && !used.count(static_cast<int>(p))) frame = mv.start;
        }
        if (frame == kNone) {
          fail(i, "no timeline interval before the release at frame " + std::to_string(release));
          continue;
        }
        match(i, frame);
      } else if (events[i].type == Primitive::Land) {
        // The end of the last matched opening of the whole demo.
        if (matched_openings.empty()) {
          fail(i, "no matched release");
          continue;
        }
        match(i, gripper.intervals[matched_openings.back()].end);
      }
    }
  }

  // Frames made non-decreasing: an earlier frame becomes the previous one plus one.
  int last = 0;
  for (std::size_t i = 0; i < events.size(); ++i) {
    if (events[i].frame < last) events[i].frame = last + 1;
    last = events[i].frame;
    if (events[i].frame > num_frames - 1) {
      problems.push_back(std::string(primitive_name(events[i].type)) + " at frame " +
                         std::to_string(events[i].frame) + " is past the last frame (" +
                         std::to_string(num_frames - 1) + ")");
    }
  }
  return events;
}

std::vector<int> keypose_events(const Workflow* workflow, const std::vector<Event>& events, int num_frames) {
  std::vector<int> indices;
  for (std::size_t i = 0; i < events.size(); ++i) {
    const Event& e = events[i];
    const bool chosen = workflow != nullptr ? workflow->events[i].authors_keypose
                                            : e.type == Primitive::Grasp || e.type == Primitive::Release;
    if (chosen && e.frame >= 0 && e.frame < num_frames) indices.push_back(static_cast<int>(i));
  }
  return indices;
}

}  // namespace keypose::authors
