#pragma once
//! The weight file (docs/predictor.md, "Weight file"): one versioned binary format for every
//! network the engine runs. Layout, all integers little-endian:
//!
//!   bytes 0..7    magic "KPWEIGHT"
//!   bytes 8..11   format version, uint32 (kWeightFormatVersion)
//!   bytes 12..19  header length H, uint64
//!   bytes 20..23  CRC-32 of the header's H bytes, uint32 (version 2; version 1 has none)
//!   bytes 24..    the header: H bytes of UTF-8 JSON (bytes 20.. in version 1)
//!   zero padding up to the data offset, the next multiple of 64
//!   data          "data_bytes" bytes; tensor i starts at data offset + tensors[i].offset
//!
//! The header holds "format": "keypose-weights", "model", "tensors" (name, dtype "float32",
//! shape, offset, nbytes), "data_bytes", "data_crc32" (zlib's CRC-32 of the data section) and
//! the model's own sections (architecture, normalisers, training record). Tensors are
//! little-endian float32, row-major. Python writes the file (keypose.predictor.export); this
//! reader checks everything and throws WeightFileError naming the file and the problem.

#include "keypose/nn/json.hpp"
#include "keypose/nn/tensor.hpp"

#include <cstdint>
#include <map>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

namespace keypose::nn {

constexpr char kWeightMagic[8] = {'K', 'P', 'W', 'E', 'I', 'G', 'H', 'T'};
constexpr std::uint32_t kWeightFormatVersion = 2;  //!< written; version 1 is still read
constexpr std::size_t kWeightAlignment = 64;
//! Headers larger than this are refused (a corrupt length field would otherwise allocate).
constexpr std::uint64_t kMaxHeaderBytes = 64ull << 20;

class WeightFileError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct WeightFile {
  std::string source;  //!< file name, or what the bytes came from
  std::uint32_t version = 0;
  std::string header_text;         //!< the JSON header as stored
  Json header;                     //!< parsed header (paths start with "header")
  std::vector<std::string> names;  //!< tensor names in file order
  std::map<std::string, Tensor> tensors;
};

//! Reads and checks a weight file. Throws WeightFileError on a missing or unreadable file, a
//! wrong magic, an unsupported version, a truncated or oversized file, a bad header, a tensor
//! outside the data or with a size that does not match its shape, or a checksum mismatch.
WeightFile read_weight_file(const std::string& path);
//! The same checks on bytes already in memory; `source` names them in errors.
WeightFile parse_weight_bytes(const std::string& bytes, const std::string& source);

//! Hands out a file's tensors by name with their expected shapes, and reports the ones the
//! model never asked for (a file written for another architecture).
class WeightRegistry {
 public:
  explicit WeightRegistry(const WeightFile& file) : file_(file) {}
  //! The tensor `name`; throws WeightFileError when absent or not of shape `shape`.
  const Tensor& get(const std::string& name, const Shape& shape);
  bool contains(const std::string& name) const { return file_.tensors.count(name) > 0; }
  //! Throws WeightFileError listing tensors that no get() asked for.
  void require_all_used() const;
  std::int64_t parameters_used() const { return parameters_; }

 private:
  const WeightFile& file_;
  std::set<std::string> used_;
  std::int64_t parameters_ = 0;
};

}  // namespace keypose::nn
