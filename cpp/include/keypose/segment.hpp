#pragma once
//! Motion segmentation of an end-effector path: Savitzky-Golay smoothing, per-axis velocity
//! labels, the cross-axis merge, motion phases and the subtle-motion layer
//! (docs/labelling.md, section 1). Frames are 0-indexed, intervals half-open [start, end).

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <vector>

namespace keypose {

//! (T, 3) positions or velocities, one row per frame.
using Trajectory3 = Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor>;
//! (T, 3) per-axis labels in {-1, 0, 1}.
using AxisLabels = Eigen::Matrix<std::int8_t, Eigen::Dynamic, 3, Eigen::RowMajor>;
//! A read-only view of (T, 3) positions: a Trajectory3 or a map over a caller's memory.
using Trajectory3View = Eigen::Ref<const Trajectory3>;
//! Per-axis motion direction: -1/+1 moving, -2/+2 slow-moving, 0 stable.
using Signature = std::array<std::int8_t, 3>;

struct SegmentConfig {
  int window = 41;                                   //!< Savitzky-Golay window w (frames)
  int polyorder = 2;                                 //!< Savitzky-Golay polynomial order
  std::array<double, 3> theta{0.035, 0.015, 0.030};  //!< velocity thresholds per axis (m/s)
  double velocity_interval = 0.05;                   //!< seconds each position difference is divided by
  int min_segment = 20;                              //!< shortest kept axis run / subtle run (frames)
  int min_boundary_gap = 10;                         //!< closest allowed merged boundaries (frames)
  double stable_fraction = 0.6;        //!< share of 0 labels that makes an axis stable in a segment
  int subtle_half_window = 50;         //!< half width of the subtle-motion window (frames)
  double subtle_range_fraction = 0.1;  //!< trigger, as a share of the axis' working range
  int onset_window = 9;                //!< Savitzky-Golay window of the onset speed (frames)
  double frame_interval = 0.05;        //!< recording interval of the demo (s), for the onset speed
};

//! True when no axis moves.
bool is_stable(const Signature& s);
//! True when some axis moves one way in a and the other way in b.
bool reverses(const Signature& a, const Signature& b);

//! One interval of a segmentation with its motion signature.
struct MotionInterval {
  int start = 0;
  int end = 0;
  Signature signature{0, 0, 0};
};

//! Savitzky-Golay filter in scipy's mode "interp" for one window length and order.
//! The coefficients are the rows of the least-squares hat matrix of the window.
class SavgolFilter {
 public:
  //! window odd, polyorder < window.
  SavgolFilter(int window, int polyorder);
  //! Filters n >= window samples of `channels` interleaved signals ((n, channels) row-major)
  //! into out, of the same layout (not aliasing x).
  void apply(const double* x, int n, int channels, double* out) const;
  int window() const { return window_; }

 private:
  int window_;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> hat_;  //!< (w, w)
  std::vector<double> kernel_;  //!< central row, symmetrised: taps 0 .. w/2 from the centre
};

//! The filter for a window and order, cached per thread (the last few built are kept).
const SavgolFilter& savgol_filter_for(int window, int polyorder);

//! The window actually used for a demo of n frames: w, or the largest odd number <= n when the
//! demo is shorter; 0 when no smoothing is possible (fewer than 3 frames or window <= order).
int effective_window(int window, int polyorder, int n);

//! Every axis smoothed as in step 1; positions are copied when no smoothing is possible.
Trajectory3 smooth_positions(const Trajectory3View& positions, int window, int polyorder);

//! Step 2: v[0] = 0, v[t] = (s[t] - s[t-1]) / interval.
Trajectory3 velocities(const Trajectory3& smoothed, double interval);

//! Step 3: numpy.convolve(v, ones(width) / width, mode="same") per axis; a copy of v when
//! width < 2 or the demo is shorter than width.
Trajectory3 moving_average_same(const Trajectory3& v, int width);

//! Step 4: +1 above theta, -1 below -theta, else 0, per axis.
AxisLabels label_axes(const Trajectory3& averaged, const std::array<double, 3>& theta);

//! Steps 5-6: the merged boundaries, starting with 0 and ending with T.
std::vector<int> merge_boundaries(const AxisLabels& labels, int min_segment, int min_gap);

//! Step 7: segments between boundaries with dominant labels; equal neighbours merged.
std::vector<MotionInterval> segment_signatures(const AxisLabels& labels, const std::vector<int>& boundaries,
                                               double stable_fraction);

//! Step 8: segments combined into motion phases.
std::vector<MotionInterval> combine_phases(const std::vector<MotionInterval>& segments);

//! The full double-layer segmentation of one demo.
struct MotionTimeline {
  Trajectory3 smoothed;  //!< (T, 3) m
  // The velocities are recomputed on request, as velocities(smoothed, velocity_interval) and
  // moving_average_same(that, average_width): few callers read them.
  double velocity_interval = 0.05;       //!< s
  int average_width = 0;                 //!< frames
  AxisLabels axis_labels;                //!< (T, 3)
  std::vector<int> boundaries;           //!< merged boundaries, 0 ... T
  std::vector<MotionInterval> segments;  //!< step 7
  std::vector<MotionInterval> phases;    //!< step 8
  std::vector<MotionInterval> timeline;  //!< step 10: phases with stable ones subdivided
  std::vector<int> timeline_phase;       //!< phase index of each timeline interval
  std::vector<double> timeline_speed;    //!< per timeline interval: net displacement of the
                                         //!< raw path over its duration (m/s, velocity_interval)
  std::vector<std::uint8_t> moving;      //!< (T,) 1 where the timeline signature is not zero
  std::vector<double> onset_speed;       //!< (T,) m/s: speed of the path smoothed with the
                                         //!< short onset window, over the true frame interval
};

//! The onset speed: |velocity| of the positions smoothed with onset_window (step 1.1 rules)
//! and differenced over frame_interval; onset_speed[0] = 0.
std::vector<double> onset_speed(const Trajectory3View& positions, const SegmentConfig& config);

//! Steps 9-10: the timeline from the phases and the smoothed positions.
void subtle_motion(const Trajectory3& smoothed, const std::vector<MotionInterval>& phases,
                   const SegmentConfig& config, std::vector<MotionInterval>& timeline,
                   std::vector<int>& timeline_phase);

//! Per interval: |p[end-1] - p[start]| / ((end - start) * interval), 0 for 1-frame intervals.
std::vector<double> interval_speeds(const Trajectory3View& positions,
                                    const std::vector<MotionInterval>& intervals, double interval);

//! Runs steps 1-10 on one demo; positions has at least one row.
MotionTimeline segment_motion(const Trajectory3View& positions, const SegmentConfig& config);

}  // namespace keypose
