// Reachability benchmarks (benchmarks/README.md, "reach"):
//   bench_reach query [MAP] [N]   batched queries on one thread, poses per second; without MAP
//                                 a synthetic map of the Square workspace's shape (16 x 16 x 10
//                                 voxels x 2048 bins)
//   bench_reach build MJCF        builds a map with the default options, prints each phase
//   bench_reach model MJCF        FK, FK + Jacobian, collision check and IK timings
#include "keypose/reach.hpp"

#include <omp.h>

#include <chrono>
#include <cstdio>
#include <ctime>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

using namespace keypose::reach;
using Clock = std::chrono::steady_clock;

namespace {

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

//! CPU time of the calling thread (s): on a shared machine wall time counts other work too.
double thread_cpu() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

ReachMap synthetic_map() {
  MapHeader h;
  h.robot = "synthetic";
  h.origin = {-0.4, -0.4, 0.82};
  h.resolution = 0.05;
  h.dims = {16, 16, 10};
  h.orientation_n = 8;
  std::vector<std::uint8_t> cells(h.voxels() * 2048);
  std::mt19937_64 rng(1);
  for (auto& c : cells) c = (rng() & 1) ? static_cast<std::uint8_t>(1 + rng() % 255) : 0;
  return ReachMap(h, std::move(cells));
}

int query_bench(int argc, char** argv) {
  const ReachMap map = argc > 2 ? ReachMap::load(argv[2]) : synthetic_map();
  const std::size_t n = argc > 3 ? std::strtoull(argv[3], nullptr, 10) : 4'000'000;
  const MapHeader& h = map.header();
  std::mt19937_64 rng(2);
  std::vector<double> pos(3 * n), quat(4 * n);
  std::normal_distribution<double> normal;
  for (std::size_t i = 0; i < n; ++i) {
    for (int a = 0; a < 3; ++a) {
      pos[3 * i + a] =
          std::uniform_real_distribution<double>(h.origin[a], h.origin[a] + h.dims[a] * h.resolution)(rng);
    }
    double s = 0;
    for (int a = 0; a < 4; ++a) {
      quat[4 * i + a] = normal(rng);
      s += quat[4 * i + a] * quat[4 * i + a];
    }
    for (int a = 0; a < 4; ++a) quat[4 * i + a] /= std::sqrt(s);
  }
  std::vector<std::uint8_t> ok(n);
  std::vector<float> score(n);
  std::printf("map: %s, %d x %d x %d voxels x %d bins (%zu cells); %zu random poses, 1 thread\n",
              h.robot.c_str(), h.dims[0], h.dims[1], h.dims[2], map.grid().count(),
              static_cast<std::size_t>(map.size()), n);
  for (int mode = 0; mode < 2; ++mode) {
    double best = 1e300, best_cpu = 1e300;
    std::size_t count = 0;
    for (int rep = 0; rep < 5; ++rep) {
      const auto t = Clock::now();
      const double c = thread_cpu();
      if (mode == 0) {
        map.query(pos.data(), quat.data(), n, ok.data(), score.data());
      } else {
        map.query_interpolated(pos.data(), quat.data(), n, ok.data(), score.data());
      }
      best_cpu = std::min(best_cpu, thread_cpu() - c);
      best = std::min(best, seconds_since(t));
      count = 0;
      for (auto v : ok) count += v;
    }
    std::printf(
        "%-13s %8.2f M poses/s per CPU second (%.1f ns/pose); wall %.2f M/s; best of 5;"
        " %.3f reachable\n",
        mode == 0 ? "lookup" : "interpolated", n / best_cpu / 1e6, best_cpu / n * 1e9, n / best / 1e6,
        double(count) / n);
  }
  return 0;
}

int build_bench(const char* mjcf) {
  const RobotModel robot = RobotModel::load(mjcf);
  BuildOptions o;
  if (!robot.info().has_bounds) {
    std::fprintf(stderr, "%s records no keypose_bounds\n", mjcf);
    return 2;
  }
  o.bounds = robot.info().bounds;  // the other options: the defaults of `keypose reach build`
  std::vector<BuildPhase> phases;
  const auto t = Clock::now();
  const ReachMap map = build_map(robot, o, {}, &phases);
  const double s = seconds_since(t);
  std::size_t reached = 0;
  for (auto v : map.cells()) reached += v > 0;
  std::printf("%s (%s): %d threads, %zu cells, %.1f %% reachable, %.1f s\n", robot.info().robot.c_str(),
              robot.info().task.c_str(), omp_get_max_threads(), static_cast<std::size_t>(map.size()),
              100.0 * reached / map.size(), s);
  for (const auto& p : phases) {
    std::printf("  %-12s %10llu items  %9llu reached  %6.1f s\n", p.name.c_str(),
                static_cast<unsigned long long>(p.work), static_cast<unsigned long long>(p.reached),
                p.seconds);
  }
  return 0;
}

int model_bench(const char* mjcf) {
  const RobotModel r = RobotModel::load(mjcf);
  std::mt19937_64 rng(3);
  const int n = 200000;
  std::vector<double> qs(static_cast<std::size_t>(n) * r.dof());
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < r.dof(); ++j) {
      qs[std::size_t(i) * r.dof() + j] =
          std::uniform_real_distribution<double>(r.lower()[j], r.upper()[j])(rng);
    }
  }
  double sink = 0;
  auto t = Clock::now();
  for (int i = 0; i < n; ++i) sink += r.fk(&qs[std::size_t(i) * r.dof()]).p[0];
  const double fk = seconds_since(t) / n;
  Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, 16> J(6, r.dof());
  t = Clock::now();
  for (int i = 0; i < n; ++i) sink += r.fk_jacobian(&qs[std::size_t(i) * r.dof()], J).p[0];
  const double fkj = seconds_since(t) / n;
  const int m = 20000;
  int hits = 0;
  t = Clock::now();
  for (int i = 0; i < m; ++i) hits += r.in_collision(&qs[std::size_t(i) * r.dof()]);
  const double coll = seconds_since(t) / m;
  t = Clock::now();
  for (int i = 0; i < 500; ++i) hits += r.in_collision_reference(&qs[std::size_t(i) * r.dof()]);
  const double ref = seconds_since(t) / 500;
  std::printf(
      "%s: FK %.3f us, FK+Jacobian %.3f us, FCL collision %.2f us (%.0f %% of random "
      "configurations collide), mj_collision %.1f us  [%g]\n",
      r.info().robot.c_str(), fk * 1e6, fkj * 1e6, coll * 1e6, 100.0 * hits / (m + 500), ref * 1e6,
      sink > 0 ? 0.0 : 1.0);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    const std::string mode = argc > 1 ? argv[1] : "query";
    if (mode == "query") return query_bench(argc, argv);
    if (mode == "build" && argc > 2) return build_bench(argv[2]);
    if (mode == "model" && argc > 2) return model_bench(argv[2]);
    std::fprintf(stderr, "usage: bench_reach query [MAP] [N] | build MJCF | model MJCF\n");
    return 2;
  } catch (const ReachError& e) {
    std::fprintf(stderr, "bench_reach: %s\n", e.what());
    return 1;
  }
}
