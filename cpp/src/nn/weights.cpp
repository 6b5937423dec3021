#include "keypose/nn/weights.hpp"

#include "keypose/crc32.hpp"

#include <cstring>
#include <fstream>
#include <sstream>

namespace keypose::nn {

namespace {

std::uint64_t read_le(const unsigned char* p, int bytes) {
  std::uint64_t v = 0;
  for (int i = bytes - 1; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}

bool host_is_little_endian() {
  const std::uint32_t one = 1;
  unsigned char first;
  std::memcpy(&first, &one, 1);
  return first == 1;
}

}  // namespace

WeightFile read_weight_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw WeightFileError(path + ": cannot open the weight file");
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) throw WeightFileError(path + ": read error");
  return parse_weight_bytes(buffer.str(), path);
}

WeightFile parse_weight_bytes(const std::string& bytes, const std::string& source) {
  auto fail = [&](const std::string& message) -> WeightFileError {
    return WeightFileError(source + ": " + message);
  };
  const auto* raw = reinterpret_cast<const unsigned char*>(bytes.data());
  const std::size_t size = bytes.size();
  if (size < 8 || std::memcmp(raw, kWeightMagic, 8) != 0) {
    throw fail("not a keypose weight file (wrong magic; expected \"KPWEIGHT\")");
  }
  if (size < 20) throw fail("truncated (" + std::to_string(size) + " bytes, shorter than the fixed prefix)");
  WeightFile file;
  file.source = source;
  file.version = static_cast<std::uint32_t>(read_le(raw + 8, 4));
  if (file.version != 1 && file.version != kWeightFormatVersion) {
    throw fail("weight format version " + std::to_string(file.version) +
               ", this keypose reads versions 1 and " + std::to_string(kWeightFormatVersion));
  }
  // Version 2 adds the header's CRC-32 to the prefix.
  const std::size_t prefix = file.version == 1 ? 20 : 24;
  if (size < prefix)
    throw fail("truncated (" + std::to_string(size) + " bytes, shorter than the fixed prefix)");
  const std::uint64_t header_bytes = read_le(raw + 12, 8);
  if (header_bytes > kMaxHeaderBytes || prefix + header_bytes > size) {
    throw fail("truncated or corrupt: header of " + std::to_string(header_bytes) + " bytes in a file of " +
               std::to_string(size) + " bytes");
  }
  file.header_text.assign(bytes.data() + prefix, static_cast<std::size_t>(header_bytes));
  if (file.version >= 2) {
    const auto stored = static_cast<std::uint32_t>(read_le(raw + 20, 4));
    const std::uint32_t actual = crc32(file.header_text.data(), file.header_text.size());
    if (stored != actual) {
      throw fail("checksum mismatch: the header is corrupt or was edited (CRC-32 " + std::to_string(actual) +
                 ", the prefix says " + std::to_string(stored) + ")");
    }
  }
  try {
    file.header = Json::parse(file.header_text, "header");
  } catch (const std::runtime_error& e) {
    throw fail(e.what());
  }
  const std::uint64_t data_offset =
      (prefix + header_bytes + kWeightAlignment - 1) / kWeightAlignment * kWeightAlignment;
  try {
    const Json& h = file.header;
    if (!h.is_object()) throw std::runtime_error("header: expected a JSON object");
    if (h.at("format").as_string() != "keypose-weights") {
      throw std::runtime_error("header.format: expected \"keypose-weights\", got \"" +
                               h.at("format").as_string() + "\"");
    }
    const std::int64_t data_bytes = h.at("data_bytes").as_int();
    if (data_bytes < 0) throw std::runtime_error("header.data_bytes is negative");
    const std::uint64_t expected_size = data_offset + static_cast<std::uint64_t>(data_bytes);
    if (size != expected_size) {
      throw std::runtime_error((size < expected_size ? "truncated: " : "size mismatch: ") +
                               std::to_string(size) + " bytes, the header describes " +
                               std::to_string(expected_size));
    }
    // The padding to the data offset is covered by no checksum: it must be the writer's zeros.
    for (std::uint64_t i = prefix + header_bytes; i < data_offset; ++i) {
      if (raw[i] != 0)
        throw std::runtime_error("corrupt: non-zero padding byte at offset " + std::to_string(i));
    }
    const unsigned char* data = raw + data_offset;
    const auto stored_crc = static_cast<std::uint32_t>(h.at("data_crc32").as_int());
    const std::uint32_t actual_crc = crc32(data, static_cast<std::size_t>(data_bytes));
    if (stored_crc != actual_crc) {
      throw std::runtime_error("checksum mismatch: the data section is corrupt (CRC-32 " +
                               std::to_string(actual_crc) + ", header says " + std::to_string(stored_crc) +
                               ")");
    }
    const bool little = host_is_little_endian();
    for (const Json& t : h.at("tensors").as_array()) {
      const std::string name = t.at("name").as_string();
      if (t.at("dtype").as_string() != "float32") {
        throw std::runtime_error(t.path() + ": tensor '" + name + "' has dtype " + t.at("dtype").as_string() +
                                 ", only float32 is supported");
      }
      Shape shape;
      for (std::int64_t d : t.at("shape").as_ints()) {
        if (d < 0) throw std::runtime_error(t.path() + ": tensor '" + name + "' has a negative extent");
        shape.push_back(d);
      }
      const std::int64_t offset = t.at("offset").as_int();
      const std::int64_t nbytes = t.at("nbytes").as_int();
      const std::int64_t numel = shape_numel(shape);
      if (numel > data_bytes / 4 || nbytes != numel * 4) {
        throw std::runtime_error("tensor '" + name + "': " + std::to_string(nbytes) + " bytes for shape " +
                                 shape_string(shape) + " (expected " + std::to_string(numel * 4) + ")");
      }
      if (offset < 0 || offset % 4 != 0 || offset + nbytes > data_bytes) {
        throw std::runtime_error("tensor '" + name + "' lies outside the data section (offset " +
                                 std::to_string(offset) + ", " + std::to_string(nbytes) + " bytes of " +
                                 std::to_string(data_bytes) + ")");
      }
      if (file.tensors.count(name)) throw std::runtime_error("tensor '" + name + "' appears twice");
      Tensor tensor(shape);
      std::memcpy(tensor.data(), data + offset, static_cast<std::size_t>(nbytes));
      if (!little) {  // stored little-endian; swap on a big-endian host
        auto* b = reinterpret_cast<unsigned char*>(tensor.data());
        for (std::int64_t i = 0; i < nbytes; i += 4) {
          std::swap(b[i], b[i + 3]);
          std::swap(b[i + 1], b[i + 2]);
        }
      }
      file.names.push_back(name);
      file.tensors.emplace(name, std::move(tensor));
    }
  } catch (const WeightFileError&) {
    throw;
  } catch (const std::exception& e) {
    throw fail(e.what());
  }
  return file;
}

const Tensor& WeightRegistry::get(const std::string& name, const Shape& shape) {
  auto it = file_.tensors.find(name);
  if (it == file_.tensors.end()) {
    throw WeightFileError(file_.source + ": missing tensor '" + name + "' (expected shape " +
                          shape_string(shape) + ")");
  }
  if (it->second.shape() != shape) {
    throw WeightFileError(file_.source + ": tensor '" + name + "' has shape " +
                          shape_string(it->second.shape()) + ", the architecture in the header needs " +
                          shape_string(shape));
  }
  if (used_.insert(name).second) parameters_ += it->second.numel();
  return it->second;
}

void WeightRegistry::require_all_used() const {
  std::string unused;
  for (const std::string& name : file_.names) {
    if (!used_.count(name)) unused += (unused.empty() ? "" : ", ") + name;
  }
  if (!unused.empty()) {
    throw WeightFileError(file_.source + ": tensors not used by the architecture in the header: " + unused);
  }
}

}  // namespace keypose::nn
