#include "keypose/segment.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>

namespace keypose {

SavgolFilter::SavgolFilter(int window, int polyorder) : window_(window) {
  if (window < 1 || window % 2 == 0 || polyorder < 0 || polyorder >= window) {
    throw std::invalid_argument("SavgolFilter: window must be odd and > polyorder, got window " +
                                std::to_string(window) + ", polyorder " + std::to_string(polyorder));
  }
  // Vandermonde matrix on centred, scaled sample positions: the hat matrix does not depend on
  // the affine parametrisation, and this one keeps the normal equations well conditioned.
  const int half = window / 2;
  const double scale = half > 0 ? 1.0 / half : 1.0;
  Eigen::MatrixXd vander(window, polyorder + 1);
  for (int i = 0; i < window; ++i) {
    const double x = (i - half) * scale;
    double power = 1.0;
    for (int j = 0; j <= polyorder; ++j) {
      vander(i, j) = power;
      power *= x;
    }
  }
  const Eigen::MatrixXd gram = vander.transpose() * vander;
  const Eigen::MatrixXd solved = gram.ldlt().solve(vander.transpose());
  hat_ = vander * solved;
  // The central row is symmetric in exact arithmetic; averaging the mirrored taps makes it so
  // in floating point too.
  kernel_.resize(half + 1);
  for (int k = 0; k <= half; ++k) kernel_[k] = 0.5 * (hat_(half, half + k) + hat_(half, half - k));
}

namespace {

// out[j] = kernel[0] x[j] + sum_k kernel[k] (x[j - k c] + x[j + k c]) for j in [begin, end).
// Interleaved channels (stride c) are one contiguous run, so a block of outputs accumulates
// every tap pair in registers, in the same order for every output (block and remainder round
// alike).
void savgol_interior(const double* x, double* out, int begin, int end, int c, const double* kernel,
                     int half) {
  constexpr int kBlock = 8;
  int j = begin;
  for (; j + kBlock <= end; j += kBlock) {
    double acc[kBlock];
    for (int q = 0; q < kBlock; ++q) acc[q] = kernel[0] * x[j + q];
    for (int k = 1; k <= half; ++k) {
      const double* before = x + j - k * c;
      const double* after = x + j + k * c;
      for (int q = 0; q < kBlock; ++q) acc[q] += kernel[k] * (before[q] + after[q]);
    }
    for (int q = 0; q < kBlock; ++q) out[j + q] = acc[q];
  }
  for (; j < end; ++j) {
    double acc = kernel[0] * x[j];
    for (int k = 1; k <= half; ++k) acc += kernel[k] * (x[j - k * c] + x[j + k * c]);
    out[j] = acc;
  }
}

}  // namespace

void SavgolFilter::apply(const double* x, int n, int channels, double* out) const {
  const int w = window_;
  const int half = w / 2;
  const int c = channels;
  // Leading and trailing edges: the polynomial fitted to the first (last) w samples, as one
  // small matrix product per edge.
  using Rows = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  auto fit = [&](int first_row, int rows, int first_sample, int first_out) {
    Eigen::Map<Rows>(out + first_out * c, rows, c).noalias() =
        hat_.middleRows(first_row, rows).lazyProduct(Eigen::Map<const Rows>(x + first_sample * c, w, c));
  };
  fit(0, std::min(half, n), 0, 0);
  // Interior: the central row of the hat matrix is a symmetric kernel.
  savgol_interior(x, out, half * c, (n - half) * c, c, kernel_.data(), half);
  const int tail = n - w;
  const int first_tail = std::max(n - half, half);
  if (first_tail < n) fit(first_tail - tail, n - first_tail, tail, first_tail);
}

const SavgolFilter& savgol_filter_for(int window, int polyorder) {
  // Demos of one batch share their windows (the segmentation's and the onset speed's, and the
  // shortened ones of short demos); each thread keeps the last few filters it built.
  struct Entry {
    int window;
    int polyorder;
    std::unique_ptr<SavgolFilter> filter;
  };
  constexpr std::size_t kCapacity = 8;
  thread_local std::vector<Entry> cache;
  for (const Entry& e : cache) {
    if (e.window == window && e.polyorder == polyorder) return *e.filter;
  }
  if (cache.size() == kCapacity) cache.erase(cache.begin());
  cache.push_back({window, polyorder, std::make_unique<SavgolFilter>(window, polyorder)});
  return *cache.back().filter;
}

int effective_window(int window, int polyorder, int n) {
  int w = std::min(window, n);
  if (w % 2 == 0) --w;
  if (w < 3 || w <= polyorder) return 0;
  return w;
}

Trajectory3 smooth_positions(const Trajectory3View& positions, int window, int polyorder) {
  const int n = static_cast<int>(positions.rows());
  const int w = effective_window(window, polyorder, n);
  if (w == 0) return positions;
  const SavgolFilter& filter = savgol_filter_for(w, polyorder);
  Trajectory3 smoothed(n, 3);
  filter.apply(positions.data(), n, 3, smoothed.data());
  return smoothed;
}

Trajectory3 velocities(const Trajectory3& smoothed, double interval) {
  const Eigen::Index n = smoothed.rows();
  Trajectory3 v = Trajectory3::Zero(n, 3);
  if (n > 1) {
    v.bottomRows(n - 1) = (smoothed.bottomRows(n - 1) - smoothed.topRows(n - 1)) / interval;
  }
  return v;
}

Trajectory3 moving_average_same(const Trajectory3& v, int width) {
  const int n = static_cast<int>(v.rows());
  if (width < 2 || n < width) return v;
  // numpy's "same" window for frame t covers [t - width/2, t - width/2 + width - 1].
  const int back = width / 2;
  const int forward = width - 1 - back;
  Trajectory3 out(n, 3);
  for (int axis = 0; axis < 3; ++axis) {
    // Running sum over the clipped window; terms outside the demo are zero.
    double sum = 0.0;
    for (int j = 0; j <= std::min(forward, n - 1); ++j) sum += v(j, axis);
    for (int t = 0; t < n; ++t) {
      out(t, axis) = sum / width;
      const int entering = t + 1 + forward;
      const int leaving = t - back;
      if (entering < n) sum += v(entering, axis);
      if (leaving >= 0) sum -= v(leaving, axis);
    }
  }
  return out;
}

AxisLabels label_axes(const Trajectory3& averaged, const std::array<double, 3>& theta) {
  AxisLabels labels(averaged.rows(), 3);
  for (Eigen::Index t = 0; t < averaged.rows(); ++t) {
    for (int axis = 0; axis < 3; ++axis) {
      const double a = averaged(t, axis);
      labels(t, axis) = a > theta[axis] ? 1 : (a < -theta[axis] ? -1 : 0);
    }
  }
  return labels;
}

std::vector<int> merge_boundaries(const AxisLabels& labels, int min_segment, int min_gap) {
  const int n = static_cast<int>(labels.rows());
  std::vector<int> candidates;
  for (int axis = 0; axis < 3; ++axis) {
    int run_start = 0;
    for (int t = 1; t <= n; ++t) {
      if (t < n && labels(t, axis) == labels(run_start, axis)) continue;
      if (t - run_start >= min_segment && run_start > 0) candidates.push_back(run_start);
      run_start = t;
    }
  }
  std::sort(candidates.begin(), candidates.end());
  std::vector<int> boundaries{0};
  for (int b : candidates) {
    if (b - boundaries.back() >= min_gap && b > boundaries.back()) boundaries.push_back(b);
  }
  boundaries.push_back(n);
  return boundaries;
}

std::vector<MotionInterval> segment_signatures(const AxisLabels& labels, const std::vector<int>& boundaries,
                                               double stable_fraction) {
  std::vector<MotionInterval> segments;
  for (std::size_t i = 0; i + 1 < boundaries.size(); ++i) {
    MotionInterval segment{boundaries[i], boundaries[i + 1], {0, 0, 0}};
    if (segment.end <= segment.start) continue;
    const int length = segment.end - segment.start;
    for (int axis = 0; axis < 3; ++axis) {
      int zeros = 0, positive = 0, negative = 0;
      for (int t = segment.start; t < segment.end; ++t) {
        const int label = labels(t, axis);
        zeros += label == 0;
        positive += label > 0;
        negative += label < 0;
      }
      if (static_cast<double>(zeros) / length >= stable_fraction) continue;
      segment.signature[axis] = static_cast<std::int8_t>((positive > negative) - (negative > positive));
    }
    if (!segments.empty() && segments.back().signature == segment.signature) {
      segments.back().end = segment.end;
    } else {
      segments.push_back(segment);
    }
  }
  return segments;
}

namespace {

// Working ranges below this (m) count as zero in the subtle-motion layer.
constexpr double kMinWorkingRange = 1e-9;

}  // namespace

bool is_stable(const Signature& s) {
  return s[0] == 0 && s[1] == 0 && s[2] == 0;
}

bool reverses(const Signature& a, const Signature& b) {
  for (int axis = 0; axis < 3; ++axis) {
    if (a[axis] * b[axis] < 0) return true;
  }
  return false;
}

std::vector<MotionInterval> combine_phases(const std::vector<MotionInterval>& segments) {
  std::vector<MotionInterval> phases;
  for (const MotionInterval& segment : segments) {
    if (!phases.empty()) {
      MotionInterval& phase = phases.back();
      const bool both_stable = is_stable(phase.signature) && is_stable(segment.signature);
      const bool both_moving = !is_stable(phase.signature) && !is_stable(segment.signature);
      if (both_stable || (both_moving && !reverses(phase.signature, segment.signature))) {
        phase.end = segment.end;
        for (int axis = 0; axis < 3; ++axis) {
          if (phase.signature[axis] == 0) phase.signature[axis] = segment.signature[axis];
        }
        continue;
      }
    }
    phases.push_back(segment);
  }
  return phases;
}

void subtle_motion(const Trajectory3& smoothed, const std::vector<MotionInterval>& phases,
                   const SegmentConfig& config, std::vector<MotionInterval>& timeline,
                   std::vector<int>& timeline_phase) {
  timeline.clear();
  timeline_phase.clear();
  const Eigen::RowVector3d range = smoothed.colwise().maxCoeff() - smoothed.colwise().minCoeff();
  const Eigen::RowVector3d trigger = config.subtle_range_fraction * range;
  const int h = config.subtle_half_window;

  for (std::size_t p = 0; p < phases.size(); ++p) {
    const MotionInterval& phase = phases[p];
    const int p0 = phase.start, p1 = phase.end;
    if (!is_stable(phase.signature) || p1 - p0 < config.min_segment) {
      timeline.push_back(phase);
      timeline_phase.push_back(static_cast<int>(p));
      continue;
    }
    // Runs of equal per-frame slow-motion signatures inside the phase.
    std::vector<MotionInterval> runs;
    for (int t = p0; t < p1; ++t) {
      const int lo = std::max(p0, t - h);
      const int hi = std::min(p1 - 1, t + h);
      Signature s{0, 0, 0};
      for (int axis = 0; axis < 3; ++axis) {
        const double d = smoothed(hi, axis) - smoothed(lo, axis);
        // An axis that never moves has no working range; rounding noise must not trigger it.
        if (range[axis] > kMinWorkingRange && std::abs(d) > trigger[axis]) s[axis] = d > 0 ? 2 : -2;
      }
      if (!runs.empty() && runs.back().signature == s) {
        runs.back().end = t + 1;
      } else {
        runs.push_back({t, t + 1, s});
      }
    }
    // Short runs are absorbed by the previous run; a short first run by the next one.
    std::vector<MotionInterval> kept;
    for (std::size_t i = 0; i < runs.size(); ++i) {
      const MotionInterval& run = runs[i];
      const bool is_short = run.end - run.start < config.min_segment;
      if (is_short && !kept.empty()) {
        kept.back().end = run.end;
      } else if (is_short && i + 1 < runs.size()) {
        runs[i + 1].start = run.start;
      } else {
        kept.push_back(run);
      }
    }
    // Absorption can leave equal neighbours.
    for (const MotionInterval& run : kept) {
      if (!timeline.empty() && timeline_phase.back() == static_cast<int>(p) &&
          timeline.back().signature == run.signature) {
        timeline.back().end = run.end;
      } else {
        timeline.push_back(run);
        timeline_phase.push_back(static_cast<int>(p));
      }
    }
  }
}

MotionTimeline segment_motion(const Trajectory3View& positions, const SegmentConfig& config) {
  if (positions.rows() < 1) throw std::invalid_argument("segment_motion: empty trajectory");
  MotionTimeline m;
  m.smoothed = smooth_positions(positions, config.window, config.polyorder);
  m.velocity_interval = config.velocity_interval;
  m.average_width = config.window / 2;
  m.axis_labels = label_axes(
      moving_average_same(velocities(m.smoothed, m.velocity_interval), m.average_width), config.theta);
  m.boundaries = merge_boundaries(m.axis_labels, config.min_segment, config.min_boundary_gap);
  m.segments = segment_signatures(m.axis_labels, m.boundaries, config.stable_fraction);
  m.phases = combine_phases(m.segments);
  subtle_motion(m.smoothed, m.phases, config, m.timeline, m.timeline_phase);
  m.moving.assign(positions.rows(), 0);
  for (const MotionInterval& interval : m.timeline) {
    if (is_stable(interval.signature)) continue;
    std::fill(m.moving.begin() + interval.start, m.moving.begin() + interval.end, 1);
  }
  m.timeline_speed = interval_speeds(positions, m.timeline, config.velocity_interval);
  m.onset_speed = onset_speed(positions, config);
  return m;
}

std::vector<double> interval_speeds(const Trajectory3View& positions,
                                    const std::vector<MotionInterval>& intervals, double interval) {
  std::vector<double> speeds;
  speeds.reserve(intervals.size());
  for (const MotionInterval& iv : intervals) {
    const int length = iv.end - iv.start;
    speeds.push_back(length > 1
                         ? (positions.row(iv.end - 1) - positions.row(iv.start)).norm() / (length * interval)
                         : 0.0);
  }
  return speeds;
}

std::vector<double> onset_speed(const Trajectory3View& positions, const SegmentConfig& config) {
  const Trajectory3 v =
      velocities(smooth_positions(positions, config.onset_window, config.polyorder), config.frame_interval);
  std::vector<double> speed(v.rows());
  for (Eigen::Index t = 0; t < v.rows(); ++t) speed[t] = v.row(t).norm();
  return speed;
}

}  // namespace keypose
