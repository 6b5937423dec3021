// Map building (FK sampling, IK frontier filling, scoring) and the ground-truth evaluator.
#include "keypose/reach.hpp"
#include "cells.hpp"
#include "../rng.hpp"

#include <omp.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>

namespace keypose::reach {

namespace {

constexpr std::uint64_t kChunk = 1 << 14;    // FK samples per deterministic work unit
constexpr std::uint64_t kRoundChunks = 128;  // work units between merges and progress calls
constexpr std::size_t kIkBatch = 1 << 14;    // frontier cells between progress calls

struct Grid {
  std::array<double, 3> origin{};
  double res = 0.05, inv = 20.0;
  std::array<std::int64_t, 3> dims{};
  std::int64_t bins = 0;
  std::int64_t voxels() const { return dims[0] * dims[1] * dims[2]; }
  //! Cell of a site pose, or -1 outside.
  std::int64_t cell(const OrientationGrid& og, const Frame& f) const {
    std::int64_t v[3];
    for (int a = 0; a < 3; ++a) {
      const double x = (f.p[a] - origin[a]) * inv;
      if (!(x >= 0) || x >= dims[a]) return -1;
      v[a] = static_cast<std::int64_t>(x);
    }
    double q[4];
    matrix_to_quat(f.R, q);
    return ((v[0] * dims[1] + v[1]) * dims[2] + v[2]) * bins + og.bin(q);
  }
  //! Centre of a cell: voxel centre (m) and orientation-bin centre (xyzw).
  void centre(const OrientationGrid& og, std::int64_t c, double* pos, double* quat) const {
    const std::int64_t voxel = c / bins;
    const std::int64_t idx[3] = {voxel / (dims[2] * dims[1]), (voxel / dims[2]) % dims[1], voxel % dims[2]};
    for (int a = 0; a < 3; ++a) pos[a] = origin[a] + (idx[a] + 0.5) * res;
    og.centre(static_cast<int>(c % bins), quat);
  }
};

int thread_count(int requested) {
  return requested > 0 ? requested : omp_get_max_threads();
}

}  // namespace

ReachMap build_map(const RobotModel& robot, const BuildOptions& o, const Progress& progress,
                   std::vector<BuildPhase>* phases) {
  const auto start = std::chrono::steady_clock::now();
  auto phase_start = start;
  std::uint64_t reached_total = 0;
  auto record = [&](const std::string& name, std::uint64_t work) {
    const auto now = std::chrono::steady_clock::now();
    if (phases) {
      phases->push_back(
          {name, work, reached_total, std::chrono::duration<double>(now - phase_start).count()});
    }
    phase_start = now;
  };
  if (!(o.resolution > 0) || !std::isfinite(o.resolution)) {
    throw ReachError("build: resolution must be a positive number of metres");
  }
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(o.bounds[a]) || !std::isfinite(o.bounds[a + 3]) || !(o.bounds[a + 3] > o.bounds[a])) {
      throw ReachError("build: bounds must be finite with lo < hi on every axis");
    }
  }
  if (o.ik_seeds < 0 || o.ik_rounds < 0 || o.ik_attempts < 0) {
    throw ReachError("build: negative IK counts");
  }
  const OrientationGrid og(o.orientation_n);
  Grid g;
  g.origin = {o.bounds[0], o.bounds[1], o.bounds[2]};
  g.res = o.resolution;
  g.inv = 1.0 / o.resolution;
  // Counted in floating point first: huge bounds must give an error, not a wrapped integer.
  double voxels = 1.0;
  double extents[3];
  for (int a = 0; a < 3; ++a) {
    extents[a] = std::max(1.0, std::ceil((o.bounds[a + 3] - o.bounds[a]) * g.inv - 1e-9));
    voxels *= extents[a];
  }
  const double cell_count = voxels * og.count();
  if (!(cell_count <= static_cast<double>(std::int64_t(1) << 31))) {
    throw ReachError("build: " + std::to_string(cell_count) +
                     " cells is too many (coarser "
                     "resolution, fewer orientation steps or smaller bounds)");
  }
  for (int a = 0; a < 3; ++a) g.dims[a] = static_cast<std::int64_t>(extents[a]);
  g.bins = og.count();
  const std::int64_t ncells = g.voxels() * g.bins;
  const int dof = robot.dof();
  const int threads = thread_count(o.threads);

  // gen[c]: 0 unreached; r + 1 reached in round r (phase 1 is round 0).
  std::vector<std::uint8_t> gen(ncells, 0);
  std::vector<std::uint8_t> attempts(ncells, 0);
  std::vector<std::int32_t> config_of(ncells, -1);
  std::vector<float> configs;
  auto store = [&](std::int64_t cell, const double* q, std::uint8_t round) {
    gen[cell] = round;
    ++reached_total;
    config_of[cell] = static_cast<std::int32_t>(configs.size() / dof);
    for (int i = 0; i < dof; ++i) configs.push_back(static_cast<float>(q[i]));
  };

  // Phase 1: FK sampling.
  struct Hit {
    std::int64_t cell;
    std::vector<double> q;
  };
  const std::uint64_t chunks = (o.fk_samples + kChunk - 1) / kChunk;
  const auto& lo = robot.lower();
  const auto& hi = robot.upper();
  if (progress) progress("sampling", 0, o.fk_samples);
  for (std::uint64_t first = 0; first < chunks; first += kRoundChunks) {
    const std::uint64_t last = std::min(chunks, first + kRoundChunks);
    std::vector<std::vector<Hit>> hits(last - first);
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (std::int64_t c = static_cast<std::int64_t>(first); c < static_cast<std::int64_t>(last); ++c) {
      keypose::detail::Rng rng(o.seed, static_cast<std::uint64_t>(c));
      const std::uint64_t begin = static_cast<std::uint64_t>(c) * kChunk;
      const std::uint64_t end = std::min(o.fk_samples, begin + kChunk);
      std::vector<double> q(dof);
      std::vector<Hit>& out = hits[c - first];
      std::vector<std::int64_t> local;  // cells this unit already reached (sorted)
      for (std::uint64_t s = begin; s < end; ++s) {
        for (int i = 0; i < dof; ++i) q[i] = rng.uniform(lo[i], hi[i]);
        const std::int64_t cell = g.cell(og, robot.fk(q.data()));
        if (cell < 0 || gen[cell] != 0) continue;
        if (std::binary_search(local.begin(), local.end(), cell)) continue;
        if (robot.in_collision(q.data())) continue;
        local.insert(std::upper_bound(local.begin(), local.end(), cell), cell);
        out.push_back({cell, q});
      }
    }
    for (auto& unit : hits) {
      for (auto& h : unit) {
        if (gen[h.cell] == 0) store(h.cell, h.q.data(), 1);
      }
    }
    if (progress) progress("sampling", std::min(o.fk_samples, last * kChunk), o.fk_samples);
  }

  record("sampling", o.fk_samples);

  // Phase 2: IK towards the centres of unreached cells next to cells reached in the last round.
  std::vector<std::int64_t> nb_buffer;
  const std::size_t max_nb = max_cell_neighbours(og);
  int rounds_done = 0;
  for (int round = 1; round <= o.ik_rounds && round < 250; ++round) {
    const std::uint8_t previous = static_cast<std::uint8_t>(round);
    std::vector<std::int64_t> frontier;
    {
      std::vector<std::vector<std::int64_t>> parts(threads);
#pragma omp parallel num_threads(threads)
      {
        std::vector<std::int64_t> nb(max_nb);
        auto& mine = parts[omp_get_thread_num()];
#pragma omp for schedule(static)
        for (std::int64_t c = 0; c < ncells; ++c) {
          if (gen[c] != 0 || attempts[c] >= o.ik_attempts) continue;
          const int k = cell_neighbours(g.dims.data(), og, c, nb.data());
          for (int j = 0; j < k; ++j) {
            if (gen[nb[j]] == previous) {
              mine.push_back(c);
              break;
            }
          }
        }
      }
      for (auto& p : parts) frontier.insert(frontier.end(), p.begin(), p.end());
      std::sort(frontier.begin(), frontier.end());
    }
    if (frontier.empty()) break;
    rounds_done = round;
    std::vector<std::vector<double>> solved(frontier.size());
    const std::string phase = "ik round " + std::to_string(round);
    if (progress) progress(phase, 0, frontier.size());
    for (std::size_t first = 0; first < frontier.size(); first += kIkBatch) {
      const std::size_t last = std::min(frontier.size(), first + kIkBatch);
#pragma omp parallel num_threads(threads)
      {
        std::vector<std::int64_t> nb(max_nb);
        std::vector<double> seed(dof);
#pragma omp for schedule(dynamic, 64)
        for (std::int64_t f = static_cast<std::int64_t>(first); f < static_cast<std::int64_t>(last); ++f) {
          const std::int64_t c = frontier[f];
          double pos[3], quat[4];
          g.centre(og, c, pos, quat);
          const Frame target = pose_frame(pos, quat);
          CellRegion region;
          region.grid = &og;
          region.bin = static_cast<int>(c % g.bins);
          for (int a = 0; a < 3; ++a) {
            region.lo[a] = pos[a] - 0.5 * g.res;
            region.hi[a] = pos[a] + 0.5 * g.res;
          }
          std::copy(quat, quat + 4, region.centre);
          const int k = cell_neighbours(g.dims.data(), og, c, nb.data());
          int tried = 0;
          for (int j = 0; j < k && tried < o.ik_seeds; ++j) {
            if (gen[nb[j]] != previous) continue;
            ++tried;
            const float* s = &configs[static_cast<std::size_t>(config_of[nb[j]]) * dof];
            for (int i = 0; i < dof; ++i) seed[i] = s[i];
            IkResult r = o.any_point ? solve_ik_region(robot, region, seed.data(), o.ik)
                                     : solve_ik(robot, target, seed.data(), o.ik);
            if (r.success) {
              solved[f] = std::move(r.q);
              break;
            }
          }
        }
      }
      if (progress) progress(phase, last, frontier.size());
    }
    const std::uint8_t now = static_cast<std::uint8_t>(round + 1);
    std::size_t added = 0;
    for (std::size_t f = 0; f < frontier.size(); ++f) {
      if (attempts[frontier[f]] < 255) ++attempts[frontier[f]];
      if (!solved[f].empty()) {
        store(frontier[f], solved[f].data(), now);
        ++added;
      }
    }
    record(phase, frontier.size());
    if (added == 0) break;
  }

  // Phase 3: is the centre of each reached cell reachable? IK from the cell's own configuration
  // (already inside the cell, so close). Centre-only builds know it already.
  std::vector<std::uint8_t> centre(ncells, 0);
  std::vector<std::int64_t> reached_cells;
  reached_cells.reserve(reached_total);
  for (std::int64_t c = 0; c < ncells; ++c) {
    if (gen[c] != 0) reached_cells.push_back(c);
  }
  if (!o.any_point) {
    // Phase 1 hits are anywhere in their cell; IK-filled cells reached their centre.
    for (std::int64_t c : reached_cells) centre[c] = gen[c] > 1;
  }
  IkOptions centre_ik = o.ik;
  centre_ik.max_iterations = std::max(o.ik.max_iterations, 40);
  if (progress) progress("centres", 0, reached_cells.size());
  for (std::size_t first = 0; first < reached_cells.size(); first += kIkBatch) {
    const std::size_t last = std::min(reached_cells.size(), first + kIkBatch);
#pragma omp parallel num_threads(threads)
    {
      std::vector<double> seed(dof);
#pragma omp for schedule(dynamic, 64)
      for (std::int64_t f = static_cast<std::int64_t>(first); f < static_cast<std::int64_t>(last); ++f) {
        const std::int64_t c = reached_cells[f];
        if (centre[c]) continue;
        double pos[3], quat[4];
        g.centre(og, c, pos, quat);
        const Frame target = pose_frame(pos, quat);
        const float* s = &configs[static_cast<std::size_t>(config_of[c]) * dof];
        for (int i = 0; i < dof; ++i) seed[i] = s[i];
        IkResult r = solve_ik(robot, target, seed.data(), centre_ik);
        if (r.success) {
          centre[c] = 1;
          // Keep the centre's configuration: a better seed for the neighbours' second try.
          for (int i = 0; i < dof; ++i)
            configs[static_cast<std::size_t>(config_of[c]) * dof + i] = static_cast<float>(r.q[i]);
        }
      }
    }
    if (progress) progress("centres", last, reached_cells.size());
  }
  // Second try for the cells whose centre failed: seeds from neighbours whose centre is
  // reachable (their stored configuration now reaches their own centre).
  {
    std::vector<std::uint8_t> more(ncells, 0);
#pragma omp parallel num_threads(threads)
    {
      std::vector<std::int64_t> nb(max_nb);
      std::vector<double> seed(dof);
#pragma omp for schedule(dynamic, 64)
      for (std::int64_t f = 0; f < static_cast<std::int64_t>(reached_cells.size()); ++f) {
        const std::int64_t c = reached_cells[f];
        if (centre[c]) continue;
        double pos[3], quat[4];
        g.centre(og, c, pos, quat);
        const Frame target = pose_frame(pos, quat);
        const int k = cell_neighbours(g.dims.data(), og, c, nb.data());
        int tried = 0;
        for (int j = 0; j < k && tried < o.ik_seeds; ++j) {
          if (!centre[nb[j]]) continue;
          ++tried;
          const float* s = &configs[static_cast<std::size_t>(config_of[nb[j]]) * dof];
          for (int i = 0; i < dof; ++i) seed[i] = s[i];
          if (solve_ik(robot, target, seed.data(), centre_ik).success) {
            more[c] = 1;
            break;
          }
        }
      }
    }
    for (std::int64_t c : reached_cells) centre[c] |= more[c];
  }
  {
    std::uint64_t centres = 0;
    for (std::int64_t c : reached_cells) centres += centre[c];
    const auto now = std::chrono::steady_clock::now();
    if (phases) {
      phases->push_back({"centres", reached_cells.size(), centres,
                         std::chrono::duration<double>(now - phase_start).count()});
    }
    phase_start = now;
  }

  // Phase 4: score s = (1 + reachable neighbours) / (1 + neighbours), 1..127, plus the centre
  // bit.
  std::vector<std::uint8_t> cells(ncells, 0);
#pragma omp parallel num_threads(threads)
  {
    std::vector<std::int64_t> nb(max_nb);
#pragma omp for schedule(static)
    for (std::int64_t c = 0; c < ncells; ++c) {
      if (gen[c] == 0) continue;
      const int k = cell_neighbours(g.dims.data(), og, c, nb.data());
      int reached = 0;
      for (int j = 0; j < k; ++j) reached += gen[nb[j]] != 0;
      const double s = (1.0 + reached) / (1.0 + k);
      const auto score = static_cast<std::uint8_t>(std::max(1.0, std::round(kScoreMax * s)));
      cells[c] = score | (centre[c] ? kCentreBit : 0);
    }
  }
  record("scoring", static_cast<std::uint64_t>(ncells));
  MapHeader h;
  const ModelInfo& info = robot.info();
  h.robot = info.robot;
  h.gripper = info.gripper;
  h.task = info.task;
  h.site = info.site;
  h.joints = info.joints;
  h.base_pose = info.base_pose;
  h.origin = g.origin;
  h.resolution = g.res;
  h.dims = {static_cast<int>(g.dims[0]), static_cast<int>(g.dims[1]), static_cast<int>(g.dims[2])};
  h.orientation_scheme = 1;
  h.orientation_n = o.orientation_n;
  h.seed = o.seed;
  h.fk_samples = o.fk_samples;
  h.ik_rounds = rounds_done;
  h.notes = o.notes;
  // The configuration each reached cell was reached with: the warm starts of exact queries.
  CellSeeds seeds;
  seeds.lower = robot.lower();
  seeds.upper = robot.upper();
  for (std::int64_t c = 0; c < ncells; ++c) {
    if (cells[c] == 0) continue;
    const float* q = &configs[static_cast<std::size_t>(config_of[c]) * dof];
    for (int i = 0; i < dof; ++i) seeds.q.push_back(seeds.quantise(i, q[i]));
  }
  h.build_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return ReachMap(std::move(h), std::move(cells), std::move(seeds));
}

void ground_truth(const RobotModel& robot, const double* pos, const double* quat, std::size_t n, int restarts,
                  std::uint64_t seed, const IkOptions& options, std::uint8_t* reachable,
                  const Progress& progress) {
  check_poses(pos, quat, n);
  constexpr std::size_t kBatch = 256;
  if (progress) progress("ground truth", 0, n);
  for (std::size_t first = 0; first < n; first += kBatch) {
    const std::size_t last = std::min(n, first + kBatch);
#pragma omp parallel for schedule(dynamic, 1)
    for (std::int64_t i = static_cast<std::int64_t>(first); i < static_cast<std::int64_t>(last); ++i) {
      const Frame target = pose_frame(pos + 3 * i, quat + 4 * i);
      const IkResult r = solve_ik_multistart(robot, target, {}, restarts, pose_rng_seed(seed, i), options);
      reachable[i] = r.success ? 1 : 0;
    }
    if (progress) progress("ground truth", last, n);
  }
}

}  // namespace keypose::reach
