#include "keypose/select.hpp"

#include "keypose/keypose.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace keypose::select {

namespace {

double geodesic(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  const double c = std::clamp(((a.transpose() * b).trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c);
}

void check(const double* positions, const double* r6d, const double* confidence, int b, int n) {
  for (int i = 0; i < n; ++i) {
    const std::int64_t k = static_cast<std::int64_t>(b) * n + i;
    bool ok = std::isfinite(confidence[k]);
    for (int j = 0; j < 3; ++j) ok = ok && std::isfinite(positions[k * 3 + j]);
    for (int j = 0; j < 6; ++j) ok = ok && std::isfinite(r6d[k * 6 + j]);
    if (!ok) {
      throw std::invalid_argument("filter: state " + std::to_string(b) + ", candidate " + std::to_string(i) +
                                  " holds a non-finite value");
    }
    // The two columns of the 6-D rotation must be independent for Gram-Schmidt.
    const Eigen::Map<const Eigen::Vector3d> a1(r6d + k * 6), a2(r6d + k * 6 + 3);
    if (!(a1.norm() > 1e-9 && a1.cross(a2).norm() > 1e-9 * a1.norm() * std::max(a2.norm(), 1e-300))) {
      throw std::invalid_argument("filter: state " + std::to_string(b) + ", candidate " + std::to_string(i) +
                                  " has a degenerate 6-D rotation (zero or parallel columns)");
    }
  }
}

void filter_one(const double* positions, const double* r6d, const double* confidence,
                const std::uint8_t* reachable, int b, int n, const FilterOptions& o,
                const FilterOutputs& out) {
  const std::int64_t base = static_cast<std::int64_t>(b) * n;
  std::vector<Eigen::Matrix3d> rot(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    rot[static_cast<std::size_t>(i)] =
        r6d_to_matrix(Eigen::Map<const Eigen::Matrix<double, 6, 1>>(r6d + (base + i) * 6));
  }
  std::vector<int> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](int x, int y) { return confidence[base + x] > confidence[base + y]; });
  std::vector<int> reps, mode(static_cast<std::size_t>(n), -1);
  for (int c : order) {
    int best = -1, nearest = -1;
    double best_d = INFINITY, nearest_d = INFINITY;
    for (std::size_t m = 0; m < reps.size(); ++m) {
      const int r = reps[m];
      const double dp = (Eigen::Map<const Eigen::Vector3d>(positions + (base + c) * 3) -
                         Eigen::Map<const Eigen::Vector3d>(positions + (base + r) * 3))
                            .norm();
      const double da = geodesic(rot[static_cast<std::size_t>(c)], rot[static_cast<std::size_t>(r)]);
      const double d = dp / o.distance_threshold + da / o.angle_threshold;
      if (d < nearest_d) nearest_d = d, nearest = static_cast<int>(m);
      if (dp <= o.distance_threshold && da <= o.angle_threshold && d < best_d)
        best_d = d, best = static_cast<int>(m);
    }
    if (best < 0 && static_cast<int>(reps.size()) < o.max_modes) {
      best = static_cast<int>(reps.size());
      reps.push_back(c);
    } else if (best < 0) {
      best = nearest;
    }
    mode[static_cast<std::size_t>(c)] = best;
  }
  const int modes = static_cast<int>(reps.size());
  std::vector<int> count(static_cast<std::size_t>(modes), 0), top(static_cast<std::size_t>(modes), -1);
  for (int c : order) {  // most confident first: the first reachable member is the top one
    const int m = mode[static_cast<std::size_t>(c)];
    if (!reachable[base + c]) continue;
    if (count[static_cast<std::size_t>(m)]++ == 0) top[static_cast<std::size_t>(m)] = c;
  }
  int best_mode = -1;
  double best_score = 0.0;
  for (int m = 0; m < modes; ++m) {
    const double s = count[static_cast<std::size_t>(m)] == 0
                         ? 0.0
                         : count[static_cast<std::size_t>(m)] *
                               std::exp(confidence[base + top[static_cast<std::size_t>(m)]]);
    if (out.score) out.score[static_cast<std::int64_t>(b) * o.max_modes + m] = s;
    if (count[static_cast<std::size_t>(m)] > 0 && (best_mode < 0 || s > best_score))
      best_mode = m, best_score = s;
  }
  if (out.score) {
    for (int m = modes; m < o.max_modes; ++m) out.score[static_cast<std::int64_t>(b) * o.max_modes + m] = 0.0;
  }
  const bool fallback = best_mode < 0;
  out.chosen[b] = fallback ? order.front() : top[static_cast<std::size_t>(best_mode)];
  if (out.fallback) out.fallback[b] = fallback ? 1 : 0;
  if (out.n_modes) out.n_modes[b] = modes;
  if (out.mode) std::copy(mode.begin(), mode.end(), out.mode + base);
}

}  // namespace

void filter_candidates(const double* positions, const double* r6d, const double* confidence,
                       const std::uint8_t* reachable, int batch, int candidates, const FilterOptions& options,
                       const FilterOutputs& out) {
  if (batch < 0 || candidates < 1) throw std::invalid_argument("filter: need batch >= 0 and candidates >= 1");
  if (options.max_modes < 1) throw std::invalid_argument("filter: max_modes must be at least 1");
  if (!(options.angle_threshold > 0 && std::isfinite(options.angle_threshold)) ||
      !(options.distance_threshold > 0 && std::isfinite(options.distance_threshold))) {
    throw std::invalid_argument("filter: the angle and distance thresholds must be positive and finite");
  }
  if (out.chosen == nullptr) throw std::invalid_argument("filter: the chosen output is required");
  for (int b = 0; b < batch; ++b) check(positions, r6d, confidence, b, candidates);
  int threads = 1;
#ifdef _OPENMP
  threads = options.threads > 0 ? options.threads : omp_get_max_threads();
#endif
  std::string error;
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int b = 0; b < batch; ++b) {
    try {
      filter_one(positions, r6d, confidence, reachable, b, candidates, options, out);
    } catch (const std::exception& e) {
#pragma omp critical
      error = e.what();
    }
  }
  if (!error.empty()) throw std::invalid_argument(error);
}

}  // namespace keypose::select
