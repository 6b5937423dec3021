// libFuzzer harness: the labeller on an arbitrary demo. The bytes give the frame count, the
// rules (the project's or the authors'), whether a gripper command is present, and then the
// doubles of positions, quaternions, finger joints and command, repeated cyclically when the
// input is short (NaN, infinities and huge values included). label_demo promises never to
// throw for bad data: any exception, crash or sanitizer report is a bug.
#include "keypose/label.hpp"

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 4) return 0;
  const int frames = 1 + (data[0] | (data[1] << 8)) % 400;
  const bool authors = data[2] & 1;
  const bool with_command = data[2] & 2;
  const std::size_t n_doubles = (size - 3) / sizeof(double);
  std::vector<double> pool(n_doubles > 0 ? n_doubles : 1, 0.0);
  if (n_doubles > 0) std::memcpy(pool.data(), data + 3, n_doubles * sizeof(double));
  std::size_t next = 0;
  auto take = [&] { return pool[next++ % pool.size()]; };

  keypose::Trajectory3 pos(frames, 3);
  keypose::QuatMatrix quat(frames, 4);
  keypose::GripperQpos fingers(frames, 2);
  std::vector<double> command;
  for (int t = 0; t < frames; ++t) {
    for (int a = 0; a < 3; ++a) pos(t, a) = take();
    for (int a = 0; a < 4; ++a) quat(t, a) = take();
    for (int a = 0; a < 2; ++a) fingers(t, a) = take();
    if (with_command) command.push_back(take());
  }
  keypose::LabelConfig config;
  if (authors) config.rules = keypose::Rules::Authors;
  const keypose::DemoInput demo = keypose::demo_input(pos, quat, fingers, command);
  (void)keypose::label_demo(demo, nullptr, config);
  return 0;
}
