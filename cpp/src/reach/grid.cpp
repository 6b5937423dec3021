// The orientation grid: cubed hypersphere, equal-angle cuts (docs/reach.md).
#include "keypose/reach.hpp"

#include <algorithm>
#include <cmath>

namespace keypose::reach {

namespace {
constexpr double kQuarterPi = 0.78539816339744830962;

//! Rotation angle (rad) between unit quaternions a and b (either sign).
double rotation_between(const double* a, const double* b) {
  double dot = std::fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]);
  dot = std::min(1.0, dot);
  return 2.0 * std::acos(dot);
}

//! The unit quaternion on face k with equal-angle coordinates t (3 values in [-pi/4, pi/4]).
void on_face(int k, const double* t, double* q) {
  int j = 0;
  double norm = 0;
  for (int i = 0; i < 4; ++i) {
    q[i] = (i == k) ? 1.0 : std::tan(t[j++]);
    norm += q[i] * q[i];
  }
  norm = std::sqrt(norm);
  for (int i = 0; i < 4; ++i) q[i] /= norm;
}
}  // namespace

OrientationGrid::OrientationGrid(int n) : n_(n) {
  if (n < 1 || n > 32) {
    throw ReachError("orientation grid: steps per axis must be in [1, 32], got " + std::to_string(n));
  }
  const double step = 2 * kQuarterPi / n;
  for (int j = 1; j < n; ++j) edges_.push_back(std::tan(-kQuarterPi + j * step));
  const int count = this->count();
  std::vector<double> centres(4 * static_cast<std::size_t>(count));
  for (int b = 0; b < count; ++b) centre(b, &centres[4 * b]);
  // Bin radius: the largest angle from a centre to its bin's corners.
  double sum = 0;
  for (int b = 0; b < count; ++b) {
    const int k = b / (n * n * n);
    const int c[3] = {(b / (n * n)) % n, (b / n) % n, b % n};
    double worst = 0;
    for (int corner = 0; corner < 8; ++corner) {
      double t[3], q[4];
      for (int a = 0; a < 3; ++a) {
        t[a] = -kQuarterPi + (c[a] + ((corner >> a) & 1)) * step;
      }
      on_face(k, t, q);
      worst = std::max(worst, rotation_between(q, &centres[4 * b]));
    }
    max_radius_ = std::max(max_radius_, worst);
    sum += worst;
  }
  mean_radius_ = sum / count;
  // Neighbours: bins whose centres are within 1.5 times the largest nearest-centre spacing,
  // which covers the face-, edge- and corner-adjacent bins, across face seams too.
  auto dot = [&](int a, int b) {
    const double* x = &centres[4 * a];
    const double* y = &centres[4 * b];
    return std::fabs(x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3]);
  };
  double widest = 1.0;  // the smallest nearest-centre |dot| over bins (widest spacing)
  for (int a = 0; a < count; ++a) {
    double best = 0;
    for (int b = 0; b < count; ++b) {
      if (a != b) best = std::max(best, dot(a, b));
    }
    widest = std::min(widest, best);
  }
  const double reach = 1.5 * 2.0 * std::acos(std::min(1.0, widest));
  const double min_dot = std::cos(reach / 2.0);
  neighbours_.assign(count, {});
  for (int a = 0; a < count; ++a) {
    for (int b = 0; b < count; ++b) {
      if (a != b && dot(a, b) >= min_dot) neighbours_[a].push_back(b);
    }
  }
}

void OrientationGrid::centre(int bin, double* q) const {
  const int n = n_;
  const double step = 2 * kQuarterPi / n;
  const int k = bin / (n * n * n);
  const int c[3] = {(bin / (n * n)) % n, (bin / n) % n, bin % n};
  double t[3];
  for (int a = 0; a < 3; ++a) t[a] = -kQuarterPi + (c[a] + 0.5) * step;
  on_face(k, t, q);
}

}  // namespace keypose::reach
