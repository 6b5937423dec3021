#include <doctest/doctest.h>

#include "keypose/events.hpp"

#include <string>

using namespace keypose;

namespace {

// A hand-made demo of 300 frames: still until 40, moving 40-100 (approach), still 100-130
// (grasp 100-110), moving 130-230 (lift, carry, lower), still 230-300 (release 240-250).
MotionTimeline hand_motion() {
  MotionTimeline m;
  m.timeline = {{0, 40, {0, 0, 0}},
                {40, 100, {1, 0, -1}},
                {100, 130, {0, 0, 0}},
                {130, 230, {0, 1, 1}},
                {230, 300, {0, 0, 0}}};
  m.moving.assign(300, 0);
  for (const auto& iv : m.timeline) {
    if (iv.signature != Signature{0, 0, 0})
      std::fill(m.moving.begin() + iv.start, m.moving.begin() + iv.end, 1);
  }
  return m;
}

GripperTimeline hand_gripper() {
  GripperTimeline g;
  g.intervals = {{100, 110, GripperMotion::Closing, false}, {240, 250, GripperMotion::Opening, false}};
  return g;
}

Workflow pick_place() {
  return {{{Primitive::Grasp, 0, 95},
           {Primitive::Detach, 0, 120},
           {Primitive::Interact, 1, 200},
           {Primitive::Release, 1, 238},
           {Primitive::Land, 1, 260}},
          300};
}

}  // namespace

TEST_SUITE("events") {
  TEST_CASE("the correspondence rules snap each primitive to its frame") {
    std::vector<std::string> problems;
    const std::vector<Event> e =
        match_events(pick_place(), hand_motion(), hand_gripper(), EventConfig{}, problems);
    CHECK(problems.empty());
    REQUIRE(e.size() == 5);
    CHECK(e[0].frame == 100);  // grasp: closing start
    CHECK(e[1].frame == 130);  // detach: closing ends at 110 (still), first move at 130
    // interact: the release at 240 is in a still phase -> start of the moving phase before
    // it (130), then pushed past detach (see the next case).
    CHECK(e[3].frame == 240);  // release: opening start
    CHECK(e[4].frame == 250);  // land: opening end
    for (const Event& ev : e) CHECK(ev.matched);
  }

  TEST_CASE("interact is made strictly later than detach when both land on one frame") {
    std::vector<std::string> problems;
    const std::vector<Event> e =
        match_events(pick_place(), hand_motion(), hand_gripper(), EventConfig{}, problems);
    CHECK(e[1].frame < e[2].frame);
    CHECK(e[2].frame == 131);
  }

  TEST_CASE("detach is the end of closing when the closing ends inside a moving phase") {
    MotionTimeline m = hand_motion();
    std::fill(m.moving.begin() + 100, m.moving.begin() + 130, 1);
    std::vector<std::string> problems;
    const std::vector<Event> e = match_events(pick_place(), m, hand_gripper(), EventConfig{}, problems);
    CHECK(e[1].frame == 110);
  }

  TEST_CASE("detach at the lift onset: the first fast frame from the end of closing") {
    MotionTimeline m = hand_motion();
    m.onset_speed.assign(300, 0.0);
    for (int t = 118; t < 230; ++t) m.onset_speed[t] = 0.1;  // lift starts at 118
    m.onset_speed[105] = 0.1;                                // during the closing: ignored
    std::vector<std::string> problems;
    std::vector<Event> e = match_events(pick_place(), m, hand_gripper(), EventConfig{}, problems);
    CHECK(e[1].frame == 118);
    CHECK(problems.empty());
    // Speeds at the threshold do not count; none above it before the release: authors' rule.
    std::fill(m.onset_speed.begin(), m.onset_speed.end(), EventConfig{}.onset_speed);
    e = match_events(pick_place(), m, hand_gripper(), EventConfig{}, problems);
    CHECK(e[1].frame == 130);
    // Off: the authors' rule even with an onset.
    for (int t = 118; t < 230; ++t) m.onset_speed[t] = 0.1;
    EventConfig authors;
    authors.detach_at_onset = false;
    e = match_events(pick_place(), m, hand_gripper(), authors, problems);
    CHECK(e[1].frame == 130);
  }

  TEST_CASE("the onset search stops at the next matched release") {
    MotionTimeline m = hand_motion();
    m.onset_speed.assign(300, 0.0);
    for (int t = 240; t < 300; ++t) m.onset_speed[t] = 0.1;  // fast only from the release on
    std::vector<std::string> problems;
    std::vector<Event> e = match_events(pick_place(), m, hand_gripper(), EventConfig{}, problems);
    CHECK(e[1].frame == 130);  // no onset before the release: the authors' rule
    // An unmatched release does not bound the search; the next matched one does.
    const Workflow w{{{Primitive::Grasp, 0, 95},
                      {Primitive::Detach, 0, 120},
                      {Primitive::Release, 0, 150},
                      {Primitive::Release, 1, 238}},
                     300};
    std::fill(m.onset_speed.begin(), m.onset_speed.end(), 0.0);
    m.onset_speed[200] = 0.1;
    e = resolve_events(w, m, hand_gripper(), {0, -1, -1, 1}, EventConfig{}, problems);
    CHECK_FALSE(e[2].matched);
    CHECK(e[1].frame == 200);
    CHECK(e[3].frame == 240);
  }

  TEST_CASE("a closing that reaches the last frame starts the onset search there") {
    MotionTimeline m = hand_motion();
    m.onset_speed.assign(300, 0.0);
    m.onset_speed[299] = 0.1;
    GripperTimeline g;
    g.intervals = {{100, 300, GripperMotion::Closing, false}};
    const Workflow w{{{Primitive::Grasp, 0, 95}, {Primitive::Detach, 0, 120}}, 300};
    std::vector<std::string> problems;
    const std::vector<Event> e = match_events(w, m, g, EventConfig{}, problems);
    CHECK(e[0].frame == 100);
    CHECK(e[1].frame == 299);
    CHECK(problems.empty());
  }

  TEST_CASE("unmatched events keep their source frame and are reported") {
    GripperTimeline g;  // no intervals at all
    std::vector<std::string> problems;
    const std::vector<Event> e = match_events(pick_place(), hand_motion(), g, EventConfig{}, problems);
    CHECK_FALSE(e[0].matched);
    CHECK(e[0].source_frame == 95);
    CHECK(e[0].frame == 95);
    CHECK(problems.size() == 5);
    CHECK(problems[0] == "grasp #1: no closing interval left");
  }

  TEST_CASE("source frames scale from the reference demo") {
    CHECK(source_frame(100, 201, 401) == 200);
    CHECK(source_frame(100, 0, 401) == 100);
    CHECK(source_frame(500, 0, 401) == 400);
  }

  TEST_CASE("surplus grasps pile up one frame apart and the pile past the end is flagged") {
    Workflow w{{{Primitive::Grasp, 0, 290},
                {Primitive::Grasp, 0, 295},
                {Primitive::Grasp, 0, 299},
                {Primitive::Release, 0, 299}},
               0};
    std::vector<std::string> problems;
    const std::vector<Event> e = match_events(w, hand_motion(), hand_gripper(), EventConfig{}, problems);
    CHECK(e[0].frame == 100);
    CHECK(e[1].frame == 295);
    CHECK(e[2].frame == 299);
    CHECK(e[3].frame == 299);
    CHECK(problems.size() == 3);
  }

  TEST_CASE("auto mode: a grasp per closing, a release per opening") {
    const std::vector<Event> e = gripper_events(hand_gripper());
    REQUIRE(e.size() == 2);
    CHECK(e[0].type == Primitive::Grasp);
    CHECK(e[1].type == Primitive::Release);
    CHECK(e[1].frame == 240);
  }
}
