#include <doctest/doctest.h>

#include "keypose/gripper.hpp"

#include <vector>

using namespace keypose;

namespace {

// Finger positions from a width profile (symmetric fingers).
GripperQpos fingers(const std::vector<double>& width) {
  GripperQpos q(static_cast<Eigen::Index>(width.size()), 2);
  for (std::size_t t = 0; t < width.size(); ++t) {
    q(t, 0) = width[t] / 2;
    q(t, 1) = -width[t] / 2;
  }
  return q;
}

// Width: open (0.08) until `close_at`, closes over `close_frames` to 0.04, opens at `open_at`
// over `open_frames` back to 0.08; n frames.
std::vector<double> grasp_profile(int n, int close_at, int close_frames, int open_at, int open_frames) {
  std::vector<double> w(n, 0.08);
  for (int t = 0; t < n; ++t) {
    if (t >= close_at) w[t] = 0.08 - 0.04 * std::min(1.0, (t - close_at + 1.0) / close_frames);
    if (open_at >= 0 && t >= open_at) w[t] = 0.04 + 0.04 * std::min(1.0, (t - open_at + 1.0) / open_frames);
  }
  return w;
}

std::vector<double> speeds(int n, double v) {
  return std::vector<double>(n, v);
}

}  // namespace

TEST_SUITE("gripper") {
  TEST_CASE("a grasp and a release give one closing and one opening") {
    const int n = 200;
    const GripperTimeline g =
        gripper_timeline(fingers(grasp_profile(n, 50, 10, 150, 10)), {}, speeds(n, 0.1), GripperConfig{});
    REQUIRE(g.intervals.size() == 2);
    CHECK(g.intervals[0].kind == GripperMotion::Closing);
    CHECK(g.intervals[0].start == 50);
    CHECK(g.intervals[0].end == 60);
    CHECK(g.intervals[1].kind == GripperMotion::Opening);
    CHECK(g.intervals[1].start == 150);
    CHECK(g.intervals[1].end == 160);
    CHECK_FALSE(g.intervals[1].sentinel);
    CHECK_FALSE(g.final_closed);
  }

  TEST_CASE("a demo that ends holding gets no invented release") {
    const int n = 120;
    const GripperTimeline g =
        gripper_timeline(fingers(grasp_profile(n, 50, 10, -1, 0)), {}, speeds(n, 0.1), GripperConfig{});
    REQUIRE(g.intervals.size() == 1);
    CHECK(g.intervals[0].kind == GripperMotion::Closing);
    CHECK(g.intervals[0].start == 50);
  }

  TEST_CASE("closings shorter than 4 frames are dropped") {
    const int n = 200;
    const GripperTimeline g =
        gripper_timeline(fingers(grasp_profile(n, 50, 3, 150, 10)), {}, speeds(n, 0.1), GripperConfig{});
    // The short closing is gone, so the opening comes before any closing and is dropped too.
    CHECK(g.intervals.empty());
  }

  TEST_CASE("a close-then-open within 30 frames with the arm still is a correction") {
    const int n = 200;
    const std::vector<double> w = grasp_profile(n, 50, 10, 70, 10);
    const GripperTimeline still = gripper_timeline(fingers(w), {}, speeds(n, 0.0), GripperConfig{});
    CHECK(still.intervals.empty());
    // Moving between them: a real grasp and release.
    const GripperTimeline moving = gripper_timeline(fingers(w), {}, speeds(n, 0.1), GripperConfig{});
    CHECK(moving.intervals.size() == 2);
    // 9 moving frames between them are not enough.
    std::vector<double> v = speeds(n, 0.0);
    for (int t = 60; t < 69; ++t) v[t] = 0.1;
    CHECK(gripper_timeline(fingers(w), {}, v, GripperConfig{}).intervals.empty());
    v[69] = 0.1;
    CHECK(gripper_timeline(fingers(w), {}, v, GripperConfig{}).intervals.size() == 2);
  }

  TEST_CASE("motion against the command is masked and short gaps are filled") {
    const int n = 100;
    std::vector<double> w = grasp_profile(n, 40, 12, -1, 0);
    // A stall of 3 frames in the middle of the closing is filled.
    w[45] = w[46] = w[47] = w[44];
    for (int t = 48; t < n; ++t) w[t] = std::max(0.04, w[t]);
    // A bounce open at frame 80 while the command says closed is masked.
    w[80] += 0.001;
    std::vector<double> command(n, -1.0);
    for (int t = 40; t < n; ++t) command[t] = 1.0;
    const GripperTimeline g = gripper_timeline(fingers(w), command, speeds(n, 0.1), GripperConfig{});
    REQUIRE(g.intervals.size() == 1);  // the closing; the demo ends holding
    CHECK(g.intervals[0].start == 40);
    CHECK(g.frame_labels[80] == GripperMotion::None);
    CHECK(g.frame_labels[46] == GripperMotion::Closing);
    // Without the command, the bounce is an opening of its own.
    const GripperTimeline unmasked = gripper_timeline(fingers(w), {}, speeds(n, 0.1), GripperConfig{});
    CHECK(unmasked.frame_labels[80] == GripperMotion::Opening);
  }

  TEST_CASE("intervals start where the binary command switched") {
    const int n = 200;
    // Commands switch 2 frames (close) and 4 frames (open) before the fingers move.
    std::vector<double> command(n, -1.0);
    for (int t = 48; t < 146; ++t) command[t] = 1.0;
    const GripperQpos q = fingers(grasp_profile(n, 50, 10, 150, 10));
    const GripperConfig snap;  // the default
    GripperConfig authors;
    authors.snap_to_command = false;
    const GripperTimeline snapped = gripper_timeline(q, command, speeds(n, 0.1), snap);
    REQUIRE(snapped.intervals.size() == 2);
    CHECK(snapped.intervals[0].start == 48);
    CHECK(snapped.intervals[0].end == 60);
    CHECK(snapped.intervals[1].start == 146);
    const GripperTimeline plain = gripper_timeline(q, command, speeds(n, 0.1), authors);
    CHECK(plain.intervals[0].start == 50);
    CHECK(plain.intervals[1].start == 150);
    // No snap back across the previous interval, nor for a command that disagrees.
    std::vector<double> late(n, -1.0);
    for (int t = 55; t < n; ++t) late[t] = 1.0;
    const GripperTimeline disagree = gripper_timeline(q, late, speeds(n, 0.1), snap);
    CHECK(disagree.intervals[0].start == 55);  // frames 50-54 masked: commanded open
  }

  TEST_CASE("an opening before the first closing is dropped") {
    const int n = 200;
    std::vector<double> w(n, 0.04);
    for (int t = 10; t < n; ++t) w[t] = 0.04 + 0.004 * std::min(t - 9, 10);    // opens first
    for (int t = 100; t < n; ++t) w[t] = 0.08 - 0.004 * std::min(t - 99, 10);  // then closes
    const GripperTimeline g = gripper_timeline(fingers(w), {}, speeds(n, 0.1), GripperConfig{});
    REQUIRE(g.intervals.size() == 1);  // the closing, held to the end
    CHECK(g.intervals[0].kind == GripperMotion::Closing);
    CHECK(g.intervals[0].start == 100);
  }

  TEST_CASE("a constant gripper has no intervals; the final width says closed or open") {
    const GripperTimeline closed =
        gripper_timeline(fingers(std::vector<double>(50, 0.01)), {}, speeds(50, 0.0), GripperConfig{});
    CHECK(closed.intervals.empty());
    CHECK(closed.final_closed);
    const GripperTimeline holding =
        gripper_timeline(fingers(std::vector<double>(50, 0.044)), {}, speeds(50, 0.0), GripperConfig{});
    CHECK(holding.intervals.empty());
    CHECK_FALSE(holding.final_closed);
  }

  TEST_CASE("real-robot options: hiccups merge, idle gaps merge, large short closings stay") {
    const int n = 200;
    std::vector<double> w(n, 0.08);
    for (int t = 50; t < n; ++t) w[t] = 0.08 - 0.002 * std::min(t - 49, 6);   // 50..55 closing
    for (int t = 56; t < n; ++t) w[t] = w[55] + 0.001 * std::min(t - 55, 2);  // 56..57 opening
    for (int t = 58; t < n; ++t) w[t] = w[57] - 0.002 * std::min(t - 57, 6);  // 58..63 closing
    GripperConfig config;
    config.correction_window = 0;
    const GripperTimeline plain = gripper_timeline(fingers(w), {}, speeds(n, 0.1), config);
    CHECK(plain.intervals.size() == 3);  // closing, opening, closing
    config.merge_hiccups = true;
    const GripperTimeline merged = gripper_timeline(fingers(w), {}, speeds(n, 0.1), config);
    REQUIRE(merged.intervals.size() == 1);  // one closing, held to the end
    CHECK(merged.intervals[0].start == 50);
    CHECK(merged.intervals[0].end == 64);

    std::vector<double> idle(n, 0.08);
    for (int t = 50; t < n; ++t) idle[t] = 0.08 - 0.002 * std::min(t - 49, 6);
    for (int t = 100; t < n; ++t) idle[t] = idle[99] - 0.002 * std::min(t - 99, 6);
    GripperConfig gaps;
    gaps.merge_idle_gaps = true;
    const GripperTimeline idle_merged = gripper_timeline(fingers(idle), {}, speeds(n, 0.1), gaps);
    REQUIRE(idle_merged.intervals.size() == 1);
    CHECK(idle_merged.intervals[0].end == 106);

    std::vector<double> jump(n, 0.08);
    for (int t = 50; t < n; ++t) jump[t] = t < 52 ? 0.08 - 0.004 * (t - 49) : 0.072;
    GripperConfig keep;
    CHECK(gripper_timeline(fingers(jump), {}, speeds(n, 0.1), keep).intervals.empty());
    keep.keep_large_short = true;
    CHECK(gripper_timeline(fingers(jump), {}, speeds(n, 0.1), keep).intervals.size() == 1);
  }
}
