// Labelling throughput of the C++ core on generated pick-and-place paths, one thread and all
// threads. Prints mean, standard deviation and worst case per demo over repeated runs.
//
//   build/cpp/bench_label [demos=200] [repeats=20]
//
// Both rule sets: the project's (keypose) and the authors' labeller (reference mode).
#include "keypose/label.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numeric>
#include <random>

namespace {

// A pick-and-place path of 150-400 frames: approach, pause with a grasp, carry, release.
struct OwnedDemo {
  keypose::Trajectory3 eef_pos;
  keypose::QuatMatrix eef_quat;
  keypose::GripperQpos gripper_qpos;
  std::vector<double> gripper_command;
  keypose::RowMatrix joint_pos;

  keypose::DemoInput view() const {
    return keypose::demo_input(eef_pos, eef_quat, gripper_qpos, gripper_command, joint_pos);
  }
};

OwnedDemo make_demo(std::mt19937& rng) {
  std::uniform_int_distribution<int> length(150, 400);
  std::normal_distribution<double> noise(0.0, 0.0003);
  const int n = length(rng);
  OwnedDemo d;
  d.eef_pos.resize(n, 3);
  d.eef_quat.resize(n, 4);
  d.gripper_qpos.resize(n, 2);
  d.gripper_command.resize(n);
  d.joint_pos = keypose::RowMatrix::Constant(n, 7, 0.1);
  const int grasp = n * 3 / 10, release = n * 8 / 10;
  for (int t = 0; t < n; ++t) {
    const double s = static_cast<double>(t) / (n - 1);
    const double smooth = s * s * (3 - 2 * s);
    d.eef_pos.row(t) << 0.2 * smooth + noise(rng), 0.1 * std::sin(3.1 * s) + noise(rng),
        0.9 + 0.1 * std::sin(6.2 * s) + noise(rng);
    d.eef_quat.row(t) << 1.0, 0.0, 0.0, 0.01 * s;
    const double closing = std::clamp((t - grasp) / 10.0, 0.0, 1.0);
    const double opening = std::clamp((t - release) / 10.0, 0.0, 1.0);
    const double width = 0.08 - 0.036 * closing + 0.036 * opening;
    d.gripper_qpos.row(t) << width / 2, -width / 2;
    d.gripper_command[t] = (t >= grasp && t < release) ? 1.0 : -1.0;
  }
  return d;
}

struct Stats {
  double mean, stdev, worst;
};

Stats stats(const std::vector<double>& x) {
  const double mean = std::accumulate(x.begin(), x.end(), 0.0) / x.size();
  double var = 0.0;
  for (double v : x) var += (v - mean) * (v - mean);
  return {mean, std::sqrt(var / x.size()), *std::max_element(x.begin(), x.end())};
}

}  // namespace

int main(int argc, char** argv) {
  const int count = argc > 1 ? std::atoi(argv[1]) : 200;
  const int repeats = argc > 2 ? std::atoi(argv[2]) : 20;
  std::mt19937 rng(0);
  std::vector<OwnedDemo> owned;
  std::vector<keypose::DemoInput> demos;
  long frames = 0;
  for (int i = 0; i < count; ++i) {
    owned.push_back(make_demo(rng));
    frames += owned.back().eef_pos.rows();
  }
  for (const OwnedDemo& d : owned) demos.push_back(d.view());
  const keypose::Workflow workflow{{{keypose::Primitive::Grasp, 0, 90},
                                    {keypose::Primitive::Detach, 0, 100},
                                    {keypose::Primitive::Release, 1, 220},
                                    {keypose::Primitive::Land, 1, 230}},
                                   275};
  keypose::LabelConfig config;
  config.segment.window = 41;
  config.segment.velocity_interval = 0.04;

  std::printf("bench_label: %d demos, %.0f frames per demo on average, %d repeats\n", count,
              static_cast<double>(frames) / count, repeats);
  for (keypose::Rules rules : {keypose::Rules::Keypose, keypose::Rules::Authors}) {
    config.rules = rules;
    for (int threads : {1, 0}) {
      std::vector<double> per_demo_us;
      for (int r = 0; r < repeats; ++r) {
        const auto start = std::chrono::steady_clock::now();
        const auto labels = keypose::label_demos(demos, &workflow, config, threads);
        const auto stop = std::chrono::steady_clock::now();
        per_demo_us.push_back(std::chrono::duration<double, std::micro>(stop - start).count() / count);
        if (labels.size() != demos.size()) return 1;
      }
      const Stats s = stats(per_demo_us);
      std::printf("  %-7s threads=%-4s per demo: mean %.2f us, stdev %.2f us, worst %.2f us\n",
                  rules == keypose::Rules::Authors ? "authors" : "keypose", threads == 1 ? "1" : "all",
                  s.mean, s.stdev, s.worst);
    }
  }
  return 0;
}
