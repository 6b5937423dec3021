#include <doctest/doctest.h>

#include "helpers.hpp"
#include "keypose/segment.hpp"

#include <cmath>
#include <random>

using namespace keypose;
using keypose_test::hold_move_hold;
using keypose_test::labels_from_runs;

TEST_SUITE("segment") {
  TEST_CASE("savgol central coefficients of w=5, order 2 are (-3, 12, 17, 12, -3) / 35") {
    // An impulse in the interior returns the (symmetric) kernel.
    std::vector<double> x(11, 0.0), out(11);
    x[5] = 1.0;
    SavgolFilter(5, 2).apply(x.data(), 11, 1, out.data());
    const double expected[5] = {-3, 12, 17, 12, -3};
    for (int i = 0; i < 5; ++i) CHECK(out[3 + i] == doctest::Approx(expected[i] / 35.0).epsilon(1e-13));
  }

  TEST_CASE("savgol reproduces quadratics exactly, edges included") {
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> coef(-2.0, 2.0);
    for (int trial = 0; trial < 20; ++trial) {
      const double a = coef(rng), b = coef(rng), c = coef(rng);
      const int window = 2 * (1 + trial % 30) + 1;
      const int n = window + trial * 7;
      std::vector<double> x(n), out(n);
      for (int t = 0; t < n; ++t) x[t] = a + b * t / 10.0 + c * t * t / 100.0;
      SavgolFilter(window, 2).apply(x.data(), n, 1, out.data());
      for (int t = 0; t < n; ++t) CHECK(out[t] == doctest::Approx(x[t]).epsilon(1e-9));
    }
  }

  TEST_CASE("effective window shrinks to the largest odd length and gives up below 3") {
    CHECK(effective_window(41, 2, 100) == 41);
    CHECK(effective_window(41, 2, 41) == 41);
    CHECK(effective_window(41, 2, 40) == 39);
    CHECK(effective_window(41, 2, 3) == 3);
    CHECK(effective_window(41, 2, 2) == 0);
    CHECK(effective_window(41, 2, 1) == 0);
    CHECK(effective_window(3, 3, 10) == 0);
  }

  TEST_CASE("moving average keeps numpy's 'same' alignment for even widths") {
    Trajectory3 v = Trajectory3::Zero(50, 3);
    v(25, 0) = 1.0;
    const Trajectory3 a = moving_average_same(v, 4);
    for (int t = 0; t < 50; ++t) CHECK(a(t, 0) == doctest::Approx(t >= 24 && t <= 27 ? 0.25 : 0.0));
    const Trajectory3 b = moving_average_same(v, 5);
    for (int t = 0; t < 50; ++t) CHECK(b(t, 0) == doctest::Approx(t >= 23 && t <= 27 ? 0.2 : 0.0));
    // Zero padding at the ends: a constant signal is attenuated there.
    Trajectory3 ones = Trajectory3::Ones(10, 3);
    const Trajectory3 c = moving_average_same(ones, 4);
    CHECK(c(0, 1) == doctest::Approx(0.5));
    CHECK(c(5, 1) == doctest::Approx(1.0));
    CHECK(c(9, 1) == doctest::Approx(0.75));
    // Skipped when the demo is shorter than the width.
    CHECK(moving_average_same(ones, 20)(0, 0) == 1.0);
  }

  TEST_CASE("axis labels use strict thresholds") {
    Trajectory3 a(3, 3);
    a << 0.1, -0.1, 0.0, 0.1000001, -0.1000001, 0.0, -0.2, 0.2, 0.05;
    const AxisLabels l = label_axes(a, {0.1, 0.1, 0.1});
    CHECK(l(0, 0) == 0);
    CHECK(l(0, 1) == 0);
    CHECK(l(1, 0) == 1);
    CHECK(l(1, 1) == -1);
    CHECK(l(2, 0) == -1);
    CHECK(l(2, 2) == 0);
  }

  TEST_CASE("short runs give no boundary and close boundaries are dropped") {
    // x: 30 stable, 15 moving (too short), 35 stable -> no boundary from x.
    // y: 40 stable, 40 moving -> boundary 40.  z: 45 stable, 35 moving -> 45 dropped (gap 5).
    const AxisLabels labels =
        labels_from_runs({{{0, 30}, {1, 15}, {0, 35}}, {{0, 40}, {1, 40}}, {{0, 45}, {-1, 35}}});
    const std::vector<int> b = merge_boundaries(labels, 20, 10);
    CHECK(b == std::vector<int>{0, 40, 80});
  }

  TEST_CASE("an axis is stable in a segment when at least 60 % of its labels are zero") {
    const AxisLabels stable = labels_from_runs({{{0, 12}, {1, 8}}, {{0, 20}}, {{0, 20}}});
    CHECK(segment_signatures(stable, {0, 20}, 0.6)[0].signature == Signature{0, 0, 0});
    const AxisLabels moving = labels_from_runs({{{0, 11}, {1, 6}, {-1, 3}}, {{0, 20}}, {{0, 20}}});
    CHECK(segment_signatures(moving, {0, 20}, 0.6)[0].signature == Signature{1, 0, 0});
    const AxisLabels tie = labels_from_runs({{{0, 10}, {1, 5}, {-1, 5}}, {{0, 20}}, {{0, 20}}});
    CHECK(segment_signatures(tie, {0, 20}, 0.6)[0].signature == Signature{0, 0, 0});
  }

  TEST_CASE("phases merge on start and stop but split on a reversal or at a pause") {
    const std::vector<MotionInterval> segments = {{0, 20, {1, 0, 0}},   {20, 40, {1, 1, 0}},
                                                  {40, 60, {0, 1, 0}},   // one phase
                                                  {60, 80, {-1, 1, 0}},  // x reverses: new phase
                                                  {80, 100, {0, 0, 0}}, {100, 120, {0, 0, 0}},  // stable
                                                  {120, 140, {0, 0, 1}}};
    const std::vector<MotionInterval> phases = combine_phases(segments);
    REQUIRE(phases.size() == 4);
    CHECK(phases[0].end == 60);
    CHECK(phases[0].signature == Signature{1, 1, 0});
    CHECK(phases[1].start == 60);
    CHECK(phases[2].signature == Signature{0, 0, 0});
    CHECK(phases[2].end == 120);
    // Accumulated signature: y of phase 0 is +1, so a later -1 on y would also split.
    const std::vector<MotionInterval> y_reversal =
        combine_phases({{0, 20, {0, 1, 0}}, {20, 40, {1, 0, 0}}, {40, 60, {0, -1, 0}}});
    CHECK(y_reversal.size() == 2);
  }

  TEST_CASE("a slow drift inside a long pause becomes a slow-moving interval") {
    // 200 still frames, then 100 frames creeping along z by 3 cm, then a fast x move.
    const int n = 400;
    Trajectory3 p = Trajectory3::Zero(n, 3);
    for (int t = 0; t < n; ++t) {
      if (t >= 200 && t < 300) p(t, 2) = 0.0003 * (t - 200);
      if (t >= 300) p(t, 2) = 0.03;
      if (t >= 330) p(t, 0) = 0.01 * std::min(t - 330, 50);
    }
    SegmentConfig config;
    config.window = 21;
    const MotionTimeline m = segment_motion(p, config);
    bool found_slow = false;
    for (const MotionInterval& iv : m.timeline) {
      if (iv.signature[2] == 2 && iv.start < 260 && iv.end > 240) found_slow = true;
      CHECK(std::abs(iv.signature[0]) != 2);
    }
    CHECK(found_slow);
    CHECK(m.moving[100] == 0);
    CHECK(m.moving[250] == 1);
  }

  TEST_CASE("the timeline tiles the demo for random paths") {
    std::mt19937 rng(11);
    std::normal_distribution<double> step(0.0, 0.004);
    for (int trial = 0; trial < 30; ++trial) {
      const int n = 1 + static_cast<int>(rng() % 400);
      Trajectory3 p(n, 3);
      Eigen::RowVector3d x = Eigen::RowVector3d::Zero();
      Eigen::RowVector3d drift(step(rng) * 3, step(rng) * 3, step(rng) * 3);
      for (int t = 0; t < n; ++t) {
        if (t % 60 == 0) drift = {step(rng) * 3, step(rng) * 3, step(rng) * 3};
        x += drift + Eigen::RowVector3d(step(rng), step(rng), step(rng)) * 0.1;
        p.row(t) = x;
      }
      SegmentConfig config;
      config.window = 41;
      const MotionTimeline m = segment_motion(p, config);
      for (const auto* list : {&m.segments, &m.phases, &m.timeline}) {
        REQUIRE(!list->empty());
        CHECK(list->front().start == 0);
        CHECK(list->back().end == n);
        for (std::size_t i = 1; i < list->size(); ++i) CHECK((*list)[i].start == (*list)[i - 1].end);
      }
      CHECK(m.timeline.size() == m.timeline_phase.size());
    }
  }

  TEST_CASE("a single frame and a constant path are one stable interval") {
    SegmentConfig config;
    const MotionTimeline one = segment_motion(Trajectory3::Zero(1, 3), config);
    CHECK(one.timeline.size() == 1);
    const MotionTimeline still = segment_motion(Trajectory3::Constant(120, 3, 0.5), config);
    REQUIRE(still.timeline.size() == 1);
    CHECK(still.timeline[0].signature == Signature{0, 0, 0});
    const MotionTimeline moving = segment_motion(hold_move_hold(60, 100, 0.005), config);
    CHECK(moving.phases.size() == 3);
  }

  TEST_CASE("the onset speed of a constant-velocity path is its speed over the frame interval") {
    SegmentConfig config;
    config.frame_interval = 0.05;
    Trajectory3 p(50, 3);
    for (int t = 0; t < 50; ++t) p.row(t) = Eigen::RowVector3d(0.003, -0.004, 0.0) * t;
    const std::vector<double> speed = onset_speed(p, config);
    REQUIRE(speed.size() == 50);
    CHECK(speed[0] == 0.0);
    // A quadratic fit reproduces a line exactly: 5 mm per 0.05 s frame is 0.1 m/s.
    for (int t = 1; t < 50; ++t) CHECK(speed[t] == doctest::Approx(0.1).epsilon(1e-9));
    CHECK(segment_motion(p, config).onset_speed == speed);
  }
}
