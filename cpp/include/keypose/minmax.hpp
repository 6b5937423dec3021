#pragma once
// Per-dimension min-max normalisation to [-1, 1]: the one definition used by the label file's
// keypose normaliser, the trained networks' observation, action and keypose statistics, and
// (through the binding minmax_scale) the Python trainers.

#include <vector>

namespace keypose {

struct MinMax {
  std::vector<double> low;   //!< per-dimension minimum
  std::vector<double> high;  //!< per-dimension maximum
  double min_range = 1e-6;   //!< a channel whose range is below this keeps scale 1 about its centre

  int dim() const { return static_cast<int>(low.size()); }
  double centre(int d) const { return 0.5 * (high[d] + low[d]); }
  //! Half the range of channel d; 1 for a guarded (near-constant) channel.
  double half_range(int d) const { return high[d] - low[d] < min_range ? 1.0 : 0.5 * (high[d] - low[d]); }
  double normalise(int d, double x) const { return (x - centre(d)) / half_range(d); }
  double denormalise(int d, double x) const { return x * half_range(d) + centre(d); }
};

}  // namespace keypose
