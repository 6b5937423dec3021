// Reachability maps: cells, batched queries, the versioned file format (docs/reach.md).
#include "keypose/reach.hpp"
#include "cells.hpp"
#include "keypose/crc32.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>

#include <unistd.h>

namespace keypose::reach {

namespace {

constexpr char kMagic[8] = {'K', 'P', 'R', 'E', 'A', 'C', 'H', 'M'};
constexpr std::uint32_t kVersion = 2;  // 2: cell seeds after the cells

std::shared_ptr<const OrientationGrid> shared_grid(int n) {
  static std::mutex mutex;
  static std::map<int, std::shared_ptr<const OrientationGrid>> cache;
  std::lock_guard<std::mutex> lock(mutex);
  auto& slot = cache[n];
  if (!slot) slot = std::make_shared<const OrientationGrid>(n);
  return slot;
}

bool little_endian() {
  const std::uint16_t x = 1;
  std::uint8_t b;
  std::memcpy(&b, &x, 1);
  return b == 1;
}

class Writer {
 public:
  template <typename T>
  void put(const T& v) {
    const auto* p = reinterpret_cast<const char*>(&v);
    bytes.insert(bytes.end(), p, p + sizeof(T));
  }
  void put_string(const std::string& s) {
    put(static_cast<std::uint32_t>(s.size()));
    bytes.insert(bytes.end(), s.begin(), s.end());
  }
  std::vector<char> bytes;
};

class Reader {
 public:
  Reader(const char* data, std::size_t size, const std::string& path)
      : p_(data), end_(data + size), path_(path) {}
  template <typename T>
  T get() {
    need(sizeof(T));
    T v;
    std::memcpy(&v, p_, sizeof(T));
    p_ += sizeof(T);
    return v;
  }
  std::string get_string() {
    const auto n = get<std::uint32_t>();
    need(n);
    std::string s(p_, p_ + n);
    p_ += n;
    return s;
  }
  bool at_end() const { return p_ == end_; }

 private:
  void need(std::size_t n) {
    if (static_cast<std::size_t>(end_ - p_) < n) {
      throw ReachError("reach map " + path_ + ": corrupt header (a field runs past its end)");
    }
  }
  const char* p_;
  const char* end_;
  std::string path_;
};

}  // namespace

ReachMap::ReachMap(MapHeader header, std::vector<std::uint8_t> cells, CellSeeds seeds)
    : header_(std::move(header)), cells_(std::move(cells)), seeds_(std::move(seeds)) {
  if (header_.orientation_scheme != 1) {
    throw ReachError("reach map: unknown orientation scheme " + std::to_string(header_.orientation_scheme));
  }
  grid_ = shared_grid(header_.orientation_n);
  if (!(header_.resolution > 0) || !std::isfinite(header_.resolution)) {
    throw ReachError("reach map: resolution must be a positive number of metres");
  }
  for (int a = 0; a < 3; ++a) {
    if (header_.dims[a] <= 0) throw ReachError("reach map: grid dimensions must be positive");
    if (!std::isfinite(header_.origin[a])) throw ReachError("reach map: origin is not finite");
  }
  if (cells_.size() != header_.voxels() * static_cast<std::uint64_t>(grid_->count())) {
    throw ReachError("reach map: " + std::to_string(cells_.size()) + " cells for " +
                     std::to_string(header_.voxels()) + " voxels x " + std::to_string(grid_->count()) +
                     " orientation bins");
  }
  header_.max_bin_radius = grid_->max_bin_radius();
  inv_res_ = 1.0 / header_.resolution;
  const int dof = seeds_.dof();
  if (dof == 0) {
    if (!seeds_.q.empty() || !seeds_.upper.empty()) throw ReachError("reach map: seeds without joints");
    return;
  }
  if (static_cast<std::size_t>(dof) != header_.joints.size() || seeds_.upper.size() != seeds_.lower.size()) {
    throw ReachError("reach map: seeds for " + std::to_string(dof) + " joints, the header names " +
                     std::to_string(header_.joints.size()));
  }
  for (int i = 0; i < dof; ++i) {
    if (!std::isfinite(seeds_.lower[i]) || !std::isfinite(seeds_.upper[i]) ||
        !(seeds_.upper[i] > seeds_.lower[i])) {
      throw ReachError("reach map: seed limits of joint " + std::to_string(i) + " are not a range");
    }
  }
  seed_rank_.assign(cells_.size() / 64 + 1, 0);
  std::uint64_t reached = 0;
  for (std::size_t c = 0; c < cells_.size(); ++c) {
    if (c % 64 == 0) seed_rank_[c / 64] = static_cast<std::uint32_t>(reached);
    reached += cells_[c] != 0;
  }
  if (seeds_.q.size() != reached * dof) {
    throw ReachError("reach map: " + std::to_string(seeds_.q.size() / dof) + " cell seeds for " +
                     std::to_string(reached) + " reached cells");
  }
}

bool ReachMap::cell_seed(std::int64_t cell, double* q) const {
  if (cell < 0 || static_cast<std::uint64_t>(cell) >= cells_.size() || cells_[cell] == 0 ||
      seeds_.dof() == 0) {
    return false;
  }
  std::uint64_t rank = seed_rank_[cell / 64];
  for (std::int64_t c = cell & ~std::int64_t(63); c < cell; ++c) rank += cells_[c] != 0;
  const int dof = seeds_.dof();
  const std::uint16_t* stored = seeds_.q.data() + rank * dof;
  for (int i = 0; i < dof; ++i) q[i] = seeds_.dequantise(i, stored[i]);
  return true;
}

std::int64_t ReachMap::cell_of(const double* pos, const double* quat) const {
  for (int i = 0; i < 3; ++i) {
    if (!std::isfinite(pos[i])) throw ReachError("pose position is not finite");
  }
  for (int i = 0; i < 4; ++i) {
    if (!std::isfinite(quat[i])) throw ReachError("pose quaternion is not finite");
  }
  if (is_zero_quaternion(quat)) throw ReachError("pose quaternion is zero");
  std::int64_t v[3];
  for (int a = 0; a < 3; ++a) {
    const double x = (pos[a] - header_.origin[a]) * inv_res_;
    if (!(x >= 0) || x >= header_.dims[a]) return -1;
    v[a] = static_cast<std::int64_t>(x);
  }
  const std::int64_t voxel = (v[0] * header_.dims[1] + v[1]) * header_.dims[2] + v[2];
  return voxel * grid_->count() + grid_->bin(quat);
}

namespace {

//! Throws for pose i with a non-finite number or a zero quaternion.
}  // namespace

void check_pose(const double* p, const double* q, std::size_t i) {
  // x - x is 0 for finite x and NaN otherwise; one test covers all seven numbers.
  const double finite = (p[0] - p[0]) + (p[1] - p[1]) + (p[2] - p[2]) + (q[0] - q[0]) + (q[1] - q[1]) +
                        (q[2] - q[2]) + (q[3] - q[3]);
  if (finite != 0.0) {
    throw ReachError("pose " + std::to_string(i) + " is not finite (NaN or infinity)");
  }
  if (is_zero_quaternion(q)) {
    throw ReachError("pose " + std::to_string(i) + " has a zero quaternion");
  }
}

void check_poses(const double* pos, const double* quat, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) check_pose(pos + 3 * i, quat + 4 * i, i);
}

void ReachMap::query(const double* pos, const double* quat, std::size_t n, std::uint8_t* reachable,
                     float* score, int min_score, CellRule rule) const {
  const OrientationGrid& grid = *grid_;
  const std::int64_t nx = header_.dims[0], ny = header_.dims[1], nz = header_.dims[2];
  const double ox = header_.origin[0], oy = header_.origin[1], oz = header_.origin[2];
  const double inv = inv_res_;
  const std::int64_t bins = grid.count();
  const std::uint8_t* cells = cells_.data();
  const int threshold = std::max(1, min_score);
  const std::uint8_t need = rule == CellRule::centre ? kCentreBit : 0;
  constexpr float kScale = 1.0f / kScoreMax;
  // Blocks: first every cell index of a block (with a prefetch of its byte), then the values,
  // so that the random memory reads of many poses overlap.
  constexpr std::size_t kBlock = 64;
  std::int64_t index[kBlock];
  for (std::size_t first = 0; first < n; first += kBlock) {
    const std::size_t count = std::min(kBlock, n - first);
    for (std::size_t j = 0; j < count; ++j) {
      const std::size_t i = first + j;
      const double* p = pos + 3 * i;
      const double* q = quat + 4 * i;
      check_pose(p, q, i);
      const double fx = (p[0] - ox) * inv, fy = (p[1] - oy) * inv, fz = (p[2] - oz) * inv;
      std::int64_t c = -1;
      if (fx >= 0 && fy >= 0 && fz >= 0 && fx < nx && fy < ny && fz < nz) {
        const std::int64_t voxel = (static_cast<std::int64_t>(fx) * ny + static_cast<std::int64_t>(fy)) * nz +
                                   static_cast<std::int64_t>(fz);
        c = voxel * bins + grid.bin(q);
        __builtin_prefetch(cells + c);
      }
      index[j] = c;
    }
    for (std::size_t j = 0; j < count; ++j) {
      const std::uint8_t value = index[j] >= 0 ? cells[index[j]] : 0;
      const int s = value & kScoreMask;
      if (reachable) reachable[first + j] = s >= threshold && (value & need) == need;
      if (score) score[first + j] = s * kScale;
    }
  }
}

void ReachMap::query_interpolated(const double* pos, const double* quat, std::size_t n,
                                  std::uint8_t* reachable, float* score, double threshold) const {
  const int on = grid_->n();
  const std::int64_t bins = grid_->count();
  const std::int64_t dims[3] = {header_.dims[0], header_.dims[1], header_.dims[2]};
  const double step = 1.5707963267948966 / on;
  const std::uint8_t* cells = cells_.data();
  for (std::size_t i = 0; i < n; ++i) {
    const double* p = pos + 3 * i;
    const double* q = quat + 4 * i;
    check_pose(p, q, i);
    // Position: corners i0, i0 + 1 along each axis, weight w1 on the upper one.
    std::int64_t lo[3], hi[3];
    double w1[3];
    bool inside = true;
    for (int a = 0; a < 3; ++a) {
      const double x = (p[a] - header_.origin[a]) * inv_res_;
      if (!(x >= 0) || x >= dims[a]) {
        inside = false;
        break;
      }
      const double c = std::min(std::max(x - 0.5, 0.0), double(dims[a] - 1));
      lo[a] = std::min<std::int64_t>(static_cast<std::int64_t>(c), std::max<std::int64_t>(0, dims[a] - 2));
      hi[a] = std::min<std::int64_t>(lo[a] + 1, dims[a] - 1);
      w1[a] = c - lo[a];
    }
    if (!inside) {
      if (reachable) reachable[i] = 0;
      if (score) score[i] = 0.0f;
      continue;
    }
    // Orientation: the face, and bin corners on it.
    int k = 0;
    double m = std::fabs(q[0]);
    for (int a = 1; a < 4; ++a) {
      if (std::fabs(q[a]) > m) {
        m = std::fabs(q[a]);
        k = a;
      }
    }
    int olo[3], ohi[3];
    double ow1[3];
    for (int a = 0, j = 0; a < 4; ++a) {
      if (a == k) continue;
      const double t = std::atan(q[a] / q[k]);
      const double c = std::min(std::max((t + 0.7853981633974483) / step - 0.5, 0.0), double(on - 1));
      olo[j] = std::min(static_cast<int>(c), std::max(0, on - 2));
      ohi[j] = std::min(olo[j] + 1, on - 1);
      ow1[j] = c - olo[j];
      ++j;
    }
    double value = 0;
    for (int cp = 0; cp < 8; ++cp) {
      double wp = 1;
      std::int64_t v[3];
      for (int a = 0; a < 3; ++a) {
        const bool up = (cp >> a) & 1;
        wp *= up ? w1[a] : 1 - w1[a];
        v[a] = up ? hi[a] : lo[a];
      }
      if (wp == 0) continue;
      const std::uint8_t* voxel = cells + ((v[0] * dims[1] + v[1]) * dims[2] + v[2]) * bins;
      for (int co = 0; co < 8; ++co) {
        double w = wp;
        int b = k;
        for (int a = 0; a < 3; ++a) {
          const bool up = (co >> a) & 1;
          w *= up ? ow1[a] : 1 - ow1[a];
          b = b * on + (up ? ohi[a] : olo[a]);
        }
        if (w != 0 && (voxel[b] & kCentreBit)) value += w;
      }
    }
    if (reachable) reachable[i] = value >= threshold;
    if (score) score[i] = static_cast<float>(value);
  }
}

void ReachMap::query_exact(const RobotModel& robot, const double* pos, const double* quat, std::size_t n,
                           std::uint8_t* reachable, float* score, const ExactOptions& o) const {
  if (seeds_.dof() == 0) {
    throw ReachError(
        "exact query: this map holds no cell configurations (rebuild it with "
        "`keypose reach build`)");
  }
  if (robot.dof() != seeds_.dof() || robot.info().joints != header_.joints) {
    throw ReachError("exact query: the robot model is not the map's arm (map " + header_.robot + " with " +
                     std::to_string(header_.joints.size()) + " joints, model " + robot.info().robot +
                     " with " + std::to_string(robot.dof()) + ")");
  }
  if (o.seeds < 1) throw ReachError("exact query: seeds must be at least 1");
  // Checked here: cell_of below must not throw inside the parallel region.
  check_poses(pos, quat, n);
  const std::int64_t dims[3] = {header_.dims[0], header_.dims[1], header_.dims[2]};
  const std::size_t max_nb = max_cell_neighbours(*grid_);
  const int dof = robot.dof();
#pragma omp parallel num_threads(o.threads > 0 ? o.threads : omp_get_max_threads())
  {
    std::vector<std::int64_t> nb(max_nb);
    std::vector<double> seed(dof);
#pragma omp for schedule(dynamic, 1)
    for (std::int64_t i = 0; i < static_cast<std::int64_t>(n); ++i) {
      bool ok = false;
      const std::int64_t c = cell_of(pos + 3 * i, quat + 4 * i);
      if (c >= 0) {
        const Frame target = pose_frame(pos + 3 * i, quat + 4 * i);
        const int k = cell_neighbours(dims, *grid_, c, nb.data());
        // A cell the build never reached is rarely reachable: fewer tries.
        const int budget = cells_[c] != 0 ? o.seeds : std::min(o.seeds, o.unreached_seeds);
        // Poses no configuration can reach, told without IK.
        const double tp = o.ik.position_tolerance, tr = o.ik.orientation_tolerance;
        const bool hopeless =
            (o.reach_check && robot.site_pose_out_of_reach(target, tp, tr)) ||
            (o.blocked_check && o.ik.check_collision && robot.site_pose_blocked(target, tp, tr));
        int tried = 0, colliding = 0;
        for (int j = -1; !hopeless && j < k && tried < budget && !ok; ++j) {
          if (!cell_seed(j < 0 ? c : nb[j], seed.data())) continue;
          ++tried;
          const IkResult r = solve_ik(robot, target, seed.data(), o.ik);
          ok = r.success;
          const bool converged = r.position_error <= o.ik.position_tolerance &&
                                 r.orientation_error <= o.ik.orientation_tolerance;
          if (!ok && converged && ++colliding == o.colliding_seeds) break;
        }
      }
      if (reachable) reachable[i] = ok;
      if (score) score[i] = c >= 0 ? (cells_[c] & kScoreMask) * (1.0f / kScoreMax) : 0.0f;
    }
  }
}

void ReachMap::cell_centre(std::int64_t cell, double* pos, double* quat) const {
  if (cell < 0 || static_cast<std::uint64_t>(cell) >= cells_.size()) {
    throw ReachError("cell index " + std::to_string(cell) + " is outside the map");
  }
  const std::int64_t bins = grid_->count();
  const std::int64_t voxel = cell / bins;
  const int bin = static_cast<int>(cell % bins);
  const std::int64_t iz = voxel % header_.dims[2];
  const std::int64_t iy = (voxel / header_.dims[2]) % header_.dims[1];
  const std::int64_t ix = voxel / (std::int64_t(header_.dims[2]) * header_.dims[1]);
  const std::int64_t idx[3] = {ix, iy, iz};
  for (int a = 0; a < 3; ++a) {
    pos[a] = header_.origin[a] + (idx[a] + 0.5) * header_.resolution;
  }
  grid_->centre(bin, quat);
}

void ReachMap::save(const std::string& path) const {
  if (!little_endian()) throw ReachError("reach map: only little-endian hosts are supported");
  const MapHeader& h = header_;
  Writer w;
  w.bytes.insert(w.bytes.end(), kMagic, kMagic + 8);
  w.put(kVersion);
  w.put(std::uint32_t(0));  // header size, patched below
  w.put(static_cast<std::uint64_t>(cells_.size()));
  w.put_string(h.robot);
  w.put_string(h.gripper);
  w.put_string(h.task);
  w.put_string(h.site);
  w.put(static_cast<std::uint32_t>(h.joints.size()));
  for (const auto& j : h.joints) w.put_string(j);
  for (double v : h.base_pose) w.put(v);
  for (double v : h.origin) w.put(v);
  w.put(h.resolution);
  for (int v : h.dims) w.put(static_cast<std::int32_t>(v));
  w.put(static_cast<std::int32_t>(h.orientation_scheme));
  w.put(static_cast<std::int32_t>(h.orientation_n));
  w.put(grid_->max_bin_radius());
  w.put(h.seed);
  w.put(h.fk_samples);
  w.put(static_cast<std::int32_t>(h.ik_rounds));
  w.put(h.build_seconds);
  w.put_string(h.notes);
  const auto header_size = static_cast<std::uint32_t>(w.bytes.size());
  std::memcpy(w.bytes.data() + 12, &header_size, 4);
  // The seed section: u32 dof, f64 lower[dof], f64 upper[dof], u16 values (dof per reached cell).
  Writer tail;
  tail.put(static_cast<std::uint32_t>(seeds_.dof()));
  for (double v : seeds_.lower) tail.put(v);
  for (double v : seeds_.upper) tail.put(v);
  const auto* seed_bytes = reinterpret_cast<const char*>(seeds_.q.data());
  tail.bytes.insert(tail.bytes.end(), seed_bytes, seed_bytes + 2 * seeds_.q.size());
  std::uint32_t crc = crc32(w.bytes.data(), w.bytes.size());
  crc = crc32(cells_.data(), cells_.size(), crc);
  crc = crc32(tail.bytes.data(), tail.bytes.size(), crc);

  const std::string tmp = path + ".tmp." + std::to_string(::getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw ReachError("reach map " + path + ": cannot write " + tmp);
    out.write(w.bytes.data(), static_cast<std::streamsize>(w.bytes.size()));
    out.write(reinterpret_cast<const char*>(cells_.data()), static_cast<std::streamsize>(cells_.size()));
    out.write(tail.bytes.data(), static_cast<std::streamsize>(tail.bytes.size()));
    out.write(reinterpret_cast<const char*>(&crc), 4);
    out.flush();
    if (!out) {
      out.close();
      std::remove(tmp.c_str());
      throw ReachError("reach map " + path + ": writing failed (disk full?)");
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw ReachError("reach map " + path + ": cannot move the finished file into place");
  }
}

ReachMap ReachMap::load(const std::string& path) {
  if (!little_endian()) throw ReachError("reach map: only little-endian hosts are supported");
  std::error_code error;
  if (std::filesystem::is_directory(path, error)) {
    throw ReachError("reach map " + path + ": is a directory, not a map file");
  }
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) throw ReachError("reach map " + path + ": no such file or not readable");
  const std::streamoff length = in.tellg();
  in.seekg(0);
  std::vector<char> bytes(static_cast<std::size_t>(length));
  in.read(bytes.data(), length);
  if (!in) throw ReachError("reach map " + path + ": read error");
  return parse(bytes, path);
}

ReachMap ReachMap::parse(const std::vector<char>& bytes, const std::string& path) {
  if (!little_endian()) throw ReachError("reach map: only little-endian hosts are supported");
  const auto size = static_cast<std::streamoff>(bytes.size());
  if (size < 28)
    throw ReachError("reach map " + path + ": truncated (" + std::to_string(size) +
                     " bytes, too short for a header)");
  if (std::memcmp(bytes.data(), kMagic, 8) != 0) {
    throw ReachError("reach map " + path + ": not a keypose reachability map (wrong magic)");
  }
  std::uint32_t version, header_size;
  std::uint64_t payload;
  std::memcpy(&version, bytes.data() + 8, 4);
  std::memcpy(&header_size, bytes.data() + 12, 4);
  std::memcpy(&payload, bytes.data() + 16, 8);
  if (version != kVersion) {
    throw ReachError("reach map " + path + ": format version " + std::to_string(version) +
                     ", this keypose reads version " + std::to_string(kVersion) +
                     " (rebuild the map with `keypose reach build`)");
  }
  if (header_size < 24 || header_size > static_cast<std::uint64_t>(size)) {
    throw ReachError("reach map " + path + ": truncated or corrupt header");
  }
  // payload is read from the file: compare without forming a sum that could wrap. After the
  // cells: the seed section (u32 dof first) and the checksum.
  const std::uint64_t after_header = static_cast<std::uint64_t>(size) - header_size;
  if (after_header < 8 || payload > after_header - 8) {
    throw ReachError("reach map " + path + ": truncated (" + std::to_string(size) +
                     " bytes, the header announces a payload of " + std::to_string(payload) + ")");
  }
  const char* seed_section = bytes.data() + header_size + payload;
  std::uint32_t dof;
  std::memcpy(&dof, seed_section, 4);
  if (dof > 64) throw ReachError("reach map " + path + ": corrupt (seed section joint count)");
  const auto* cell_bytes = reinterpret_cast<const std::uint8_t*>(bytes.data() + header_size);
  const std::uint64_t reached =
      static_cast<std::uint64_t>(payload - std::count(cell_bytes, cell_bytes + payload, std::uint8_t(0)));
  const std::uint64_t seed_size = 4 + 16ull * dof + 2ull * reached * dof;
  const std::uint64_t expected = std::uint64_t(header_size) + payload + seed_size + 4;
  if (static_cast<std::uint64_t>(size) < expected) {
    throw ReachError("reach map " + path + ": truncated (" + std::to_string(size) +
                     " bytes, the header and cells announce " + std::to_string(expected) + ")");
  }
  if (static_cast<std::uint64_t>(size) > expected) {
    throw ReachError("reach map " + path + ": corrupt (" +
                     std::to_string(static_cast<std::uint64_t>(size) - expected) +
                     " unexpected bytes after the checksum)");
  }
  std::uint32_t stored;
  std::memcpy(&stored, bytes.data() + expected - 4, 4);
  const std::uint32_t actual = crc32(bytes.data(), expected - 4);
  if (stored != actual) {
    throw ReachError("reach map " + path + ": corrupt (checksum mismatch)");
  }
  Reader r(bytes.data() + 24, header_size - 24, path);
  MapHeader h;
  h.robot = r.get_string();
  h.gripper = r.get_string();
  h.task = r.get_string();
  h.site = r.get_string();
  const auto njoints = r.get<std::uint32_t>();
  if (njoints > 64) throw ReachError("reach map " + path + ": corrupt header (joint count)");
  for (std::uint32_t i = 0; i < njoints; ++i) h.joints.push_back(r.get_string());
  for (double& v : h.base_pose) v = r.get<double>();
  for (double& v : h.origin) v = r.get<double>();
  h.resolution = r.get<double>();
  for (int& v : h.dims) v = r.get<std::int32_t>();
  h.orientation_scheme = r.get<std::int32_t>();
  h.orientation_n = r.get<std::int32_t>();
  h.max_bin_radius = r.get<double>();
  h.seed = r.get<std::uint64_t>();
  h.fk_samples = r.get<std::uint64_t>();
  h.ik_rounds = r.get<std::int32_t>();
  h.build_seconds = r.get<double>();
  h.notes = r.get_string();
  if (!r.at_end()) throw ReachError("reach map " + path + ": corrupt header (extra bytes)");
  if (h.orientation_n < 1 || h.orientation_n > 32 || h.orientation_scheme != 1) {
    throw ReachError("reach map " + path + ": corrupt header (orientation grid)");
  }
  for (int v : h.dims) {
    if (v <= 0 || v > 100000) throw ReachError("reach map " + path + ": corrupt header (dims)");
  }
  const std::uint64_t bins = 4ull * h.orientation_n * h.orientation_n * h.orientation_n;
  if (h.voxels() > payload / bins || payload != h.voxels() * bins) {
    throw ReachError("reach map " + path +
                     ": corrupt header (payload size does not match the "
                     "grid)");
  }
  std::vector<std::uint8_t> cells(bytes.begin() + header_size, bytes.begin() + header_size + payload);
  CellSeeds seeds;
  seeds.lower.resize(dof);
  seeds.upper.resize(dof);
  std::memcpy(seeds.lower.data(), seed_section + 4, 8 * dof);
  std::memcpy(seeds.upper.data(), seed_section + 4 + 8 * dof, 8 * dof);
  seeds.q.resize(reached * dof);
  std::memcpy(seeds.q.data(), seed_section + 4 + 16 * dof, 2 * seeds.q.size());
  try {
    return ReachMap(std::move(h), std::move(cells), std::move(seeds));
  } catch (const ReachError& e) {
    throw ReachError("reach map " + path + ": " + e.what());
  }
}

}  // namespace keypose::reach
