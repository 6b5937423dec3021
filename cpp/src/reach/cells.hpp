// Cell indexing shared by the build and the queries (docs/reach.md, "Cells"): cells are
// ordered x, y, z, orientation bin, the bin fastest.
#pragma once
#include "keypose/reach.hpp"

#include <algorithm>

namespace keypose::reach {

//! Neighbours of a cell: the six face-adjacent voxels with the same bin, then the orientation
//! neighbours in the same voxel. Returns how many were written to out (at most
//! 6 + the grid's largest neighbour list).
inline int cell_neighbours(const std::int64_t* dims, const OrientationGrid& og, std::int64_t cell,
                           std::int64_t* out) {
  const std::int64_t bins = og.count();
  const std::int64_t voxel = cell / bins;
  const int bin = static_cast<int>(cell % bins);
  const std::int64_t strides[3] = {dims[1] * dims[2], dims[2], 1};
  const std::int64_t idx[3] = {voxel / strides[0], (voxel / dims[2]) % dims[1], voxel % dims[2]};
  int n = 0;
  for (int a = 0; a < 3; ++a) {
    if (idx[a] > 0) out[n++] = (voxel - strides[a]) * bins + bin;
    if (idx[a] + 1 < dims[a]) out[n++] = (voxel + strides[a]) * bins + bin;
  }
  for (int b : og.neighbours(bin)) out[n++] = voxel * bins + b;
  return n;
}

//! The most neighbours cell_neighbours writes for any cell of a grid: the size its output needs.
inline std::size_t max_cell_neighbours(const OrientationGrid& og) {
  std::size_t most = 0;
  for (int b = 0; b < og.count(); ++b) most = std::max(most, og.neighbours(b).size());
  return 6 + most;
}

}  // namespace keypose::reach
