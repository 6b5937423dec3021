// libFuzzer harness: the weight-file reader on arbitrary bytes. Every input must end in a
// parsed file or a WeightFileError; a crash, another exception or a sanitizer report is a bug.
#include "keypose/nn/weights.hpp"

#include <cstddef>
#include <cstdint>
#include <string>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  try {
    (void)keypose::nn::parse_weight_bytes(std::string(reinterpret_cast<const char*>(data), size), "fuzz.kpw");
  } catch (const keypose::nn::WeightFileError&) {
  }
  return 0;
}
