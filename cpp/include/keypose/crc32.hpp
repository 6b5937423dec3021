#pragma once
//! CRC-32 (IEEE 802.3 polynomial) of a byte range, continuing from `crc`: zlib's crc32, the
//! checksum of the weight files and reachability maps (Python writes them with zlib.crc32).

#include <zlib.h>

#include <cstddef>
#include <cstdint>

namespace keypose {

inline std::uint32_t crc32(const void* data, std::size_t size, std::uint32_t crc = 0) {
  // zlib takes an unsigned int length: ranges of 4 GiB and more go in 1 GiB pieces.
  constexpr std::size_t kPiece = std::size_t{1} << 30;
  const auto* p = static_cast<const Bytef*>(data);
  uLong c = crc;
  while (size > 0) {
    const std::size_t n = size < kPiece ? size : kPiece;
    c = ::crc32(c, p, static_cast<uInt>(n));
    p += n;
    size -= n;
  }
  return static_cast<std::uint32_t>(c);
}

}  // namespace keypose
