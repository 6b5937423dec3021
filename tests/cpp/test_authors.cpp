// The reference mode (the authors' labeller) on hand-made demos. Its parity with the authors'
// program is held by tests/python/test_authors_parity.py on their own output; these cases pin
// its frame convention and run every rule under the sanitizers.
#include <doctest/doctest.h>

#include "keypose/label.hpp"

#include <algorithm>
#include <cmath>
#include <random>

using namespace keypose;

namespace {

struct OwnedDemo {
  Trajectory3 pos;
  QuatMatrix quat;
  GripperQpos qpos;
  std::vector<double> command;

  DemoInput view() const { return demo_input(pos, quat, qpos, command); }
};

// n frames: the hand moves along x, the command closes on [close, open) and the fingers follow
// from the next frame over 10 frames.
OwnedDemo pick(int n, int close, int open, double noise, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> jitter(0.0, noise);
  OwnedDemo d;
  d.pos.resize(n, 3);
  d.quat.resize(n, 4);
  d.qpos.resize(n, 2);
  d.command.resize(n);
  for (int t = 0; t < n; ++t) {
    const double s = static_cast<double>(t) / std::max(1, n - 1);
    d.pos.row(t) << 0.3 * s * s * (3 - 2 * s) + jitter(rng), jitter(rng), 0.9 + jitter(rng);
    d.quat.row(t) << 0.0, 0.0, 0.0, 1.0;
    const double closing = std::clamp((t - close) / 10.0, 0.0, 1.0);
    const double opening = std::clamp((t - open) / 10.0, 0.0, 1.0);
    const double width = 0.08 - 0.04 * closing + 0.04 * opening;
    d.qpos.row(t) << width / 2, -width / 2;
    d.command[t] = (t >= close && t < open) ? 1.0 : -1.0;
  }
  return d;
}

LabelConfig authors() {
  LabelConfig c;
  c.rules = Rules::Authors;
  c.segment.window = 41;
  c.segment.velocity_interval = 0.04;
  return c;
}

}  // namespace

TEST_SUITE("authors") {
  TEST_CASE("grasp and release sit on the last frame before the fingers move") {
    const OwnedDemo d = pick(300, 100, 220, 0.0, 1);
    const DemoLabels l = label_demo(d.view(), nullptr, authors());
    REQUIRE(l.labelled);
    REQUIRE(l.events.size() == 2);
    // The command switches on frame 100; the width first changes between 100 and 101.
    CHECK(l.events[0].type == Primitive::Grasp);
    CHECK(l.events[0].frame == 100);
    CHECK(l.events[1].type == Primitive::Release);
    CHECK(l.events[1].frame == 220);
    CHECK(l.keypose_events == std::vector<int>{0, 1});
    // The project's own rules put them on the command frame too (the snap), one frame after
    // the first changed frame of their convention.
    const DemoLabels own = label_demo(d.view(), nullptr, LabelConfig{});
    CHECK(own.events[0].frame == 100);
  }

  TEST_CASE("a demo that ends holding gets the sentinel release on its last frame") {
    const OwnedDemo d = pick(200, 80, 1000, 0.0, 2);
    const DemoLabels l = label_demo(d.view(), nullptr, authors());
    REQUIRE(l.events.size() == 2);
    CHECK(l.events[1].frame == 199);
    CHECK(l.gripper.intervals.back().sentinel);
  }

  TEST_CASE("a workflow's events keep their frames when nothing matches, and keyposes skip them") {
    const OwnedDemo d = pick(250, 90, 200, 0.0005, 3);
    const Workflow w{{{Primitive::Grasp, 0, 85, true},
                      {Primitive::Detach, 0, 100, false},
                      {Primitive::Interact, 1, 180, false},
                      {Primitive::Release, 1, 195, true},
                      {Primitive::Land, 1, 205, false},
                      {Primitive::Grasp, 2, 240, true}},
                     0};
    const DemoLabels l = label_demo(d.view(), &w, authors());
    REQUIRE(l.events.size() == 6);
    CHECK(l.events[0].frame == 90);
    CHECK(l.events[3].frame == 200);
    CHECK_FALSE(l.events[5].matched);  // no second closing: the VLM's frame stays
    CHECK(l.events[5].frame == 240);
    CHECK(l.keypose_events == std::vector<int>{0, 3, 5});
    CHECK(std::find(l.problems.begin(), l.problems.end(), "grasp #2: no closing interval left") !=
          l.problems.end());
  }

  TEST_CASE("short, still and noisy demos never crash") {
    for (int n : {1, 2, 3, 5, 21, 40, 41, 42, 61}) {
      for (unsigned seed = 0; seed < 4; ++seed) {
        const OwnedDemo d = pick(n, n / 3, 2 * n / 3, 0.002 * seed, seed);
        const DemoLabels l = label_demo(d.view(), nullptr, authors());
        CHECK(l.labelled);
        for (const Event& e : l.events) CHECK(e.frame >= 0);
        const Workflow w{{{Primitive::Land, 0, 0, false},
                          {Primitive::Grasp, 0, n + 5, true},
                          {Primitive::Interact, 0, 0, false},
                          {Primitive::Release, 0, 0, true},
                          {Primitive::Detach, 0, 1, false}},
                         0};
        CHECK(label_demo(d.view(), &w, authors()).labelled);
      }
    }
  }
}

TEST_SUITE("label config") {
  TEST_CASE("the range checks name the parameter, as Python prints its value") {
    LabelConfig c;
    CHECK(label_config_problem(c).empty());
    c.segment.window = 40;
    CHECK(label_config_problem(c) == "window must be odd (a Savitzky-Golay window), got 40");
    c.rules = Rules::Authors;  // the authors lengthen an even window themselves
    CHECK(label_config_problem(c).empty());
    c = LabelConfig{};
    c.segment.theta[1] = -0.5;
    CHECK(label_config_problem(c) == "theta must be 3 non-negative velocities, got (0.035, -0.5, 0.03)");
    c = LabelConfig{};
    c.segment.stable_fraction = 1.5;
    CHECK(label_config_problem(c) == "stable_fraction must be in [0, 1], got 1.5");
    c = LabelConfig{};
    c.gripper.moving_speed = -1.0;
    CHECK(label_config_problem(c) == "moving_speed must be >= 0, got -1.0");
    c = LabelConfig{};
    c.align.time_constant = 0.0;
    CHECK(label_config_problem(c) == "align_time_constant must be > 0 frames, got 0.0");
    c = LabelConfig{};
    c.events.object_rise_frames = -2;
    CHECK(label_config_problem(c) == "object_rise_frames must be >= 0, got -2");
  }
}
