#include <doctest/doctest.h>

#include "keypose/align.hpp"
#include "keypose/events.hpp"

#include <cmath>
#include <string>
#include <vector>

using namespace keypose;

namespace {

// A gripper timeline of n frames from (start, end, kind) intervals; the width is open (0.08)
// except after a closing, where it is `closed_width` until the next opening.
GripperTimeline gripper_of(int n, const std::vector<GripperInterval>& intervals,
                           const std::vector<double>& closed_widths) {
  GripperTimeline g;
  g.intervals = intervals;
  g.width.assign(n, 0.08);
  std::size_t c = 0;
  for (const GripperInterval& iv : intervals) {
    if (iv.kind != GripperMotion::Closing) continue;
    for (int t = iv.end; t < n; ++t) g.width[t] = closed_widths[c];
    ++c;
  }
  return g;
}

Workflow pick_place(int grasp, int release, int reference_length) {
  return {{{Primitive::Grasp, 0, grasp},
           {Primitive::Detach, 0, grasp + 10},
           {Primitive::Release, 1, release},
           {Primitive::Land, 1, release + 10}},
          reference_length};
}

// A retry: a missed grasp at 89 (closed on nothing), re-opened at 121, the real grasp at 203
// (holding a 30 mm handle) and its release at 393, in a 419-frame demo.
GripperTimeline retry_gripper() {
  return gripper_of(419,
                    {{89, 107, GripperMotion::Closing, false},
                     {121, 138, GripperMotion::Opening, false},
                     {203, 213, GripperMotion::Closing, false},
                     {393, 410, GripperMotion::Opening, false}},
                    {0.002, 0.030});
}

double stretch(double frames, double expected, double c = 20.0) {
  return std::fabs(std::log((frames + c) / (expected + c)));
}

}  // namespace

TEST_SUITE("align") {
  TEST_CASE("one closing and one opening: both modes agree and nothing is noted") {
    const GripperTimeline g = gripper_of(
        300, {{80, 90, GripperMotion::Closing, false}, {240, 250, GripperMotion::Opening, false}}, {0.03});
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(pick_place(70, 215, 300), g, 300, {}, problems);
    CHECK(problems.empty());
    CHECK(a.notes.empty());
    CHECK(a.interval_of == std::vector<int>{0, -1, 1, -1});
    std::vector<std::string> ordinal_problems;
    CHECK(ordinal_assignment(pick_place(70, 215, 300), g, ordinal_problems) == a.interval_of);
    // The cost is the three stretches: start to grasp and release to the end weigh 0.25.
    CHECK(a.cost == doctest::Approx(0.25 * stretch(80, 70) + stretch(160, 145) + 0.25 * stretch(59, 84)));
  }

  TEST_CASE("a retry: the aligned mode skips the missed cycle, the ordinal mode takes it") {
    const GripperTimeline g = retry_gripper();
    const Workflow w = pick_place(70, 215, 300);
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(w, g, 419, {}, problems);
    CHECK(problems.empty());
    CHECK(a.interval_of == std::vector<int>{2, -1, 3, -1});
    REQUIRE(a.notes.size() == 2);
    CHECK(a.notes[0] == "extra closing [89, 107) skipped (closed on nothing)");
    CHECK(a.notes[1] == "extra opening [121, 138) skipped");
    std::vector<std::string> ordinal_problems;
    CHECK(ordinal_assignment(w, g, ordinal_problems) == std::vector<int>{0, -1, 1, -1});
  }

  TEST_CASE("timing alone finds the real cycle when the missed grasp held something") {
    GripperTimeline g = retry_gripper();
    std::fill(g.width.begin(), g.width.end(), 0.03);  // no empty closing to go by
    AlignConfig config;
    config.empty_cost = 0.0;
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(pick_place(70, 215, 300), g, 419, config, problems);
    CHECK(a.interval_of == std::vector<int>{2, -1, 3, -1});
  }

  TEST_CASE("a brief re-grip while holding is skipped, the release is the last opening") {
    const GripperTimeline g = gripper_of(300,
                                         {{80, 90, GripperMotion::Closing, false},
                                          {150, 156, GripperMotion::Opening, false},
                                          {160, 168, GripperMotion::Closing, false},
                                          {240, 250, GripperMotion::Opening, false}},
                                         {0.03, 0.03});
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(pick_place(70, 215, 300), g, 300, {}, problems);
    CHECK(a.interval_of == std::vector<int>{0, -1, 3, -1});
    CHECK(a.notes.size() == 2);
  }

  TEST_CASE("more workflow grasps than closings: the one that fits worst is given nothing") {
    const GripperTimeline g = gripper_of(
        300, {{80, 90, GripperMotion::Closing, false}, {240, 250, GripperMotion::Opening, false}}, {0.03});
    const Workflow w{{{Primitive::Grasp, 0, 10}, {Primitive::Grasp, 0, 80}, {Primitive::Release, 0, 240}},
                     300};
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(w, g, 300, {}, problems);
    CHECK(a.interval_of == std::vector<int>{-1, 0, 1});
    REQUIRE(problems.size() == 1);
    CHECK(problems[0] == "grasp #1: no closing interval fits it");
  }

  TEST_CASE("a duration far from the workflow's is flagged with both numbers") {
    const GripperTimeline g = gripper_of(
        300, {{80, 90, GripperMotion::Closing, false}, {100, 110, GripperMotion::Opening, false}}, {0.03});
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(pick_place(70, 215, 300), g, 300, {}, problems);
    CHECK(a.interval_of == std::vector<int>{0, -1, 1, -1});
    REQUIRE(problems.size() == 1);
    CHECK(problems[0] == "release #1: 20 frames after grasp #1 where the workflow expects about 145");
  }

  TEST_CASE("ties go to the earlier interval") {
    // Two closings 10 frames either side of the workflow's grasp at 50 in a 101-frame demo:
    // mirror images, so both choices cost the same up to rounding.
    const GripperTimeline g =
        gripper_of(101, {{40, 45, GripperMotion::Closing, false}, {60, 65, GripperMotion::Closing, false}},
                   {0.03, 0.03});
    const Workflow w{{{Primitive::Grasp, 0, 50}}, 0};
    AlignConfig config;
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(w, g, 101, config, problems);
    CHECK(a.interval_of == std::vector<int>{0});
    CHECK(a.notes == std::vector<std::string>{"extra closing [60, 65) skipped"});
  }

  TEST_CASE("no intervals at all: every grasp and release is given nothing") {
    const GripperTimeline g = gripper_of(100, {}, {});
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(pick_place(20, 60, 100), g, 100, {}, problems);
    CHECK(a.interval_of == std::vector<int>{-1, -1, -1, -1});
    CHECK(problems == std::vector<std::string>{"grasp #1: no closing interval fits it",
                                               "release #1: no opening interval fits it"});
  }

  TEST_CASE("the sentinel is an opening like any other and is named when skipped") {
    const GripperTimeline g = gripper_of(
        200, {{50, 60, GripperMotion::Closing, false}, {199, 200, GripperMotion::Opening, true}}, {0.03});
    const Workflow w{{{Primitive::Grasp, 0, 50}}, 200};
    std::vector<std::string> problems;
    const GripperAssignment a = align_gripper_events(w, g, 200, {}, problems);
    CHECK(a.interval_of == std::vector<int>{0});
    CHECK(a.notes == std::vector<std::string>{"extra opening [199, 200) skipped (sentinel)"});
  }
}
