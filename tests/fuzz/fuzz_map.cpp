// libFuzzer harness: the reachability-map reader on arbitrary bytes, then a lookup of a few
// poses in what it read. Every input must end in a map or a ReachError.
#include "keypose/reach.hpp"

#include <cstddef>
#include <cstdint>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace keypose::reach;
  try {
    const ReachMap map = ReachMap::parse(std::vector<char>(data, data + size), "fuzz.kpreach");
    const double pos[9] = {0, 0, 0, 0.5, 0.1, 1.0, -1e9, 1e9, 0.3};
    const double quat[12] = {0, 0, 0, 1, 0.3, -0.2, 0.9, 0.1, 1, 0, 0, 0};
    std::uint8_t reachable[3];
    float score[3];
    map.query(pos, quat, 3, reachable, score);
    map.query_interpolated(pos, quat, 3, reachable, score);
  } catch (const ReachError&) {
  }
  return 0;
}
