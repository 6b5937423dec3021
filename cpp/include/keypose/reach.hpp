#pragma once
//! Reachability maps (docs/reach.md): robot models loaded from MJCF through the MuJoCo C API,
//! forward kinematics to the gripper site, FCL collision checking, damped-least-squares IK,
//! a voxel x orientation grid built by FK sampling plus IK frontier filling, and batched
//! queries. Plain C++17; no Python.
//!
//! Conventions: metres and radians; quaternions are xyzw; poses are in the world frame of the
//! MJCF file (the arena's frame for the models that keypose.reach.mjcf writes).

#include "keypose/keypose.hpp"  // is_zero_quaternion

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace keypose::reach {

//! Every error of this subsystem: bad MJCF, unknown names, bad map files, bad poses.
class ReachError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

//! A rigid transform x_world = R * x_local + p (metres).
struct Frame {
  Mat3 R = Mat3::Identity();
  Vec3 p = Vec3::Zero();
  Frame operator*(const Frame& o) const { return {R * o.R, R * o.p + p}; }
  Frame inverse() const { return {R.transpose(), -(R.transpose() * p)}; }
};

//! Which parts of an MJCF file make the robot. Empty fields are read from the file's
//! `<custom>` texts `keypose_site` and `keypose_joints` (written by keypose.reach.mjcf); with no
//! such text, the joints are every hinge joint of the model.
struct ModelSpec {
  std::string site;                 //!< the site whose pose the map is about
  std::vector<std::string> joints;  //!< arm joints (hinges), in configuration order
  //! Random configurations of the "never in collision" pair filter at load time (0: keep
  //! every pair): a pair that reaches the narrow phase in at least a fifth of them and never
  //! collides is not tested by in_collision (in_collision_reference tests every pair).
  int prune_samples = 4000;
};

//! Facts a model file records about itself (from `<custom>`; empty or NaN when absent).
struct ModelInfo {
  std::string robot, gripper, task, site, path;
  std::vector<std::string> joints;
  std::array<double, 7> base_pose{};  //!< base position (m) and xyzw quaternion, world frame
  bool has_base_pose = false;
  std::array<double, 6> bounds{};  //!< workspace box: lo xyz then hi xyz (m)
  bool has_bounds = false;
  std::vector<double> home;  //!< a reference configuration (rad), maybe empty
};

struct ModelData;  // private: the MuJoCo model and the collision objects

//! Safety margin of RobotModel::site_pose_out_of_reach on the measured anchor range (m).
constexpr double kAnchorMargin = 0.005;

//! A robot arm loaded from MJCF: kinematics to one site, joint limits, collision geometry.
//! All methods are const and thread-safe (each call keeps its state on the stack).
class RobotModel {
 public:
  //! Loads `mjcf_path` with the MuJoCo C API. Throws ReachError when the file is missing or
  //! invalid, a named site or joint does not exist, an arm joint is not a hinge, or a body
  //! holds two arm joints.
  static RobotModel load(const std::string& mjcf_path, const ModelSpec& spec = {});

  int dof() const;
  const ModelInfo& info() const;
  //! Joint limits (rad); an unlimited joint gets [-pi, pi].
  const std::vector<double>& lower() const;
  const std::vector<double>& upper() const;

  //! Site pose at configuration q (dof values, rad): position (m) and rotation.
  Frame fk(const double* q) const;
  //! Site pose and the 6 x dof geometric Jacobian [linear; angular] in the world frame.
  Frame fk_jacobian(const double* q, Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, 16>& J) const;
  //! The same pose computed by MuJoCo's own mj_kinematics (the slow reference).
  Frame fk_reference(const double* q) const;

  //! True when the robot at q touches itself (non-adjacent links) or the static environment,
  //! checked with FCL on the model's collision geometry (meshes as their convex hulls).
  bool in_collision(const double* q) const;
  //! The same question answered by MuJoCo's mj_collision over the same pairs, pruned ones
  //! included (the slow reference); penetration deeper than `depth` (m) counts.
  bool in_collision_reference(const double* q, double depth = 0.0) const;
  //! True when no configuration can put the site within (position_tolerance m,
  //! orientation_tolerance rad) of `site` collision-free, judged without any configuration:
  //! some geom rigid with the site (the gripper, the last link), placed there, penetrates a
  //! static geom of the environment deeper than any pose within the tolerances could move
  //! it (position_tolerance + orientation_tolerance x the geom's farthest point from the
  //! site). Tests the pairs in_collision tests. False says nothing.
  bool site_pose_blocked(const Frame& site, double position_tolerance, double orientation_tolerance) const;
  //! The same for reach: the wrist anchor (the point of the last joint's axis nearest the joint
  //! before it, fixed by the site pose) lies farther from the shoulder (the first joint's axis
  //! at the second joint) than the arm stretches, or nearer than it folds, by more than the
  //! tolerances and kAnchorMargin. The range is measured at load
  //! time (the extremes of 100,000 configurations within the limits, refined by a local
  //! search), not proven: the margin covers a search that stopped short of the true extreme.
  bool site_pose_out_of_reach(const Frame& site, double position_tolerance,
                              double orientation_tolerance) const;
  //! That measured range of the anchor's distance (m).
  double anchor_min_distance() const;
  double anchor_max_distance() const;
  bool within_limits(const double* q) const;

  RobotModel(RobotModel&&) noexcept;
  RobotModel& operator=(RobotModel&&) noexcept;
  ~RobotModel();

 private:
  RobotModel();
  std::unique_ptr<ModelData> d_;
};

//! Damped-least-squares IK options.
struct IkOptions {
  int max_iterations = 60;
  double damping = 0.05;                //!< lambda of (J J^T + lambda^2 I)
  double position_tolerance = 1e-3;     //!< m
  double orientation_tolerance = 0.01;  //!< rad
  double max_step = 0.3;                //!< largest joint step per iteration (rad, infinity norm)
  //! Give up when the error (m + 0.2 m/rad) after an iteration exceeds this share of the error
  //! two iterations before (from the fourth iteration on); 0 never gives up early.
  double stall_ratio = 0.0;
  bool check_collision = true;
};

struct IkResult {
  bool success = false;
  std::vector<double> q;         //!< the final configuration (also on failure)
  double position_error = 0;     //!< m
  double orientation_error = 0;  //!< rad
  int iterations = 0;
};

//! DLS IK from one seed towards a site pose (R, p); joints are clamped to their limits.
IkResult solve_ik(const RobotModel& robot, const Frame& target, const double* seed,
                  const IkOptions& options = {});
struct CellRegion;

//! Multi-start IK: each seed in turn, then `random_restarts` uniform random configurations
//! drawn from `rng_seed`; stops at the first collision-free success.
//! (Batched over poses: solve_ik_batch below.)
IkResult solve_ik_multistart(const RobotModel& robot, const Frame& target,
                             const std::vector<std::vector<double>>& seeds, int random_restarts,
                             std::uint64_t rng_seed, const IkOptions& options = {});

//! Orientation bins: the cubed-hypersphere grid, equal-angle per axis (docs/reach.md).
//! A unit quaternion q (xyzw, q ~ -q) goes to face k = argmax |q_k| (4 faces); the three other
//! components divided by q_k give u in [-1, 1]^3, and atan(u) in [-pi/4, pi/4] is cut into n
//! equal steps per axis. 4 n^3 bins in all.
class OrientationGrid {
 public:
  explicit OrientationGrid(int n = 8);
  int n() const { return n_; }
  int count() const { return 4 * n_ * n_ * n_; }
  //! The bin of an xyzw quaternion of any non-zero norm (no normalisation needed).
  int bin(const double* q_xyzw) const {
    const double a0 = q_xyzw[0] < 0 ? -q_xyzw[0] : q_xyzw[0];
    const double a1 = q_xyzw[1] < 0 ? -q_xyzw[1] : q_xyzw[1];
    const double a2 = q_xyzw[2] < 0 ? -q_xyzw[2] : q_xyzw[2];
    const double a3 = q_xyzw[3] < 0 ? -q_xyzw[3] : q_xyzw[3];
    int k = 0;
    double m = a0;
    if (a1 > m) {
      k = 1;
      m = a1;
    }
    if (a2 > m) {
      k = 2;
      m = a2;
    }
    if (a3 > m) {
      k = 3;
      m = a3;
    }
    const double inv = 1.0 / q_xyzw[k];
    int idx = k;
    for (int i = 0; i < 4; ++i) {
      if (i == k) continue;
      idx = idx * n_ + cut(q_xyzw[i] * inv);
    }
    return idx;
  }
  //! The bin's centre as a unit xyzw quaternion (the one with a positive face component).
  void centre(int bin, double* q_xyzw) const;
  //! Bins whose centres lie within `radius_factor` bin spacings of this one's (not itself).
  const std::vector<int>& neighbours(int bin) const { return neighbours_[bin]; }
  //! The largest rotation angle between a bin's centre and any orientation in it (rad),
  //! measured at the bin's 8 corners (its farthest points); and the mean over bins.
  double max_bin_radius() const { return max_radius_; }
  double mean_bin_radius() const { return mean_radius_; }

 private:
  int cut(double u) const {
    int c = 0;
    for (int j = 0; j < n_ - 1; ++j) c += (u >= edges_[j]);
    return c;
  }
  int n_;
  std::vector<double> edges_;  // tan(-pi/4 + j pi/(2n)), j = 1..n-1
  std::vector<std::vector<int>> neighbours_;
  double max_radius_ = 0, mean_radius_ = 0;
};

//! A map cell as an IK target region: a position box (m) and an orientation bin.
struct CellRegion {
  Vec3 lo, hi;
  int bin = 0;
  const OrientationGrid* grid = nullptr;
  double centre[4] = {0, 0, 0, 1};  //!< the bin's centre, xyzw
};

//! DLS IK that succeeds as soon as the site pose lies anywhere inside `region` (and the
//! configuration is collision-free when options.check_collision). Each iteration aims at the
//! current pose projected into the region: the position clamped into the box shrunk by
//! `margin` of its edge on each side, the orientation moved along the great circle towards the
//! bin centre until it is `margin` of the way past the bin's border.
IkResult solve_ik_region(const RobotModel& robot, const CellRegion& region, const double* seed,
                         const IkOptions& options = {}, double margin = 0.1);

//! The map header (docs/reach.md, "File format").
struct MapHeader {
  std::string robot, gripper, task, site;
  std::vector<std::string> joints;
  std::array<double, 7> base_pose{};  //!< xyz (m) and xyzw quaternion
  std::array<double, 3> origin{};     //!< lower corner of the voxel grid (m)
  double resolution = 0.05;           //!< voxel edge (m)
  std::array<int, 3> dims{};          //!< voxels along x, y, z
  int orientation_scheme = 1;         //!< 1: cubed hypersphere, equal-angle (OrientationGrid)
  int orientation_n = 8;              //!< steps per axis per face; 4 n^3 bins
  double max_bin_radius = 0;          //!< rad, OrientationGrid::max_bin_radius
  std::uint64_t seed = 0;
  std::uint64_t fk_samples = 0;
  int ik_rounds = 0;
  double build_seconds = 0;
  std::string notes;  //!< free text (JSON) from the caller, e.g. versions
  std::uint64_t voxels() const { return std::uint64_t(dims[0]) * dims[1] * dims[2]; }
};

//! IK settings of the build's frontier filling: few iterations from a close seed, and an early
//! stop when the error stalls.
inline IkOptions build_ik_defaults() {
  IkOptions o;
  o.max_iterations = 20;
  o.stall_ratio = 0.9;
  return o;
}

//! Build options.
struct BuildOptions {
  double resolution = 0.05;        //!< voxel edge (m)
  std::array<double, 6> bounds{};  //!< lo xyz, hi xyz (m); the grid covers it
  int orientation_n = 8;           //!< OrientationGrid n
  //! Defaults chosen to build a map within 120 s on 2 cores (docs/reach.md, "Building"); Python
  //! reads them from here (keypose.reach.BUILD_DEFAULTS).
  std::uint64_t fk_samples = 4'000'000;  //!< random configurations in phase 1
  int ik_rounds = 30;                    //!< frontier-filling rounds of phase 2
  int ik_seeds = 2;                      //!< neighbour seeds tried per frontier cell
  int ik_attempts = 2;                   //!< rounds in which one cell may be tried
  //! Phase 2 aims IK at any point of a cell (true: the cell is reachable when some pose in it
  //! is) or at its centre (false: when the centre is).
  bool any_point = true;
  int threads = 0;  //!< OpenMP threads; 0: the default
  std::uint64_t seed = 0;
  IkOptions ik = build_ik_defaults();
  std::string notes;
};

//! Progress: (phase name, done, total). Called from the calling thread only, between work
//! units; it may throw to cancel the build.
using Progress = std::function<void(const std::string&, std::uint64_t, std::uint64_t)>;

//! A reachability map: a uint8 value per (voxel, orientation bin), cells ordered x, y, z, bin
//! with the bin fastest (docs/reach.md, "Cells"). Bits 0-6 hold the score s: 0 when no pose of
//! the cell was found reachable, else 1..127, s / 127 being the share of the cell's grid
//! neighbours that are reachable too (with the cell itself counted once). Bit 7 (kCentreBit) is
//! set when the cell's centre pose is reachable.
constexpr std::uint8_t kCentreBit = 0x80;
constexpr std::uint8_t kScoreMask = 0x7F;
constexpr int kScoreMax = 127;

//! Which cells a lookup query calls reachable.
enum class CellRule {
  any = 0,     //!< some pose in the cell is reachable (the map's definition; high recall)
  centre = 1,  //!< the cell's centre pose is reachable (fewer false positives)
};

//! One arm configuration per reached cell (score > 0), in cell order: the configuration the
//! build reached the cell with, each joint quantised to 16 bits over its [lower, upper]
//! (rad). The warm starts of ReachMap::query_exact.
struct CellSeeds {
  std::vector<double> lower, upper;  //!< joint limits of the quantisation (rad)
  std::vector<std::uint16_t> q;      //!< dof values per reached cell
  int dof() const { return static_cast<int>(lower.size()); }
  std::uint16_t quantise(int joint, double value) const {
    const double t = (value - lower[joint]) / (upper[joint] - lower[joint]);
    return static_cast<std::uint16_t>(std::lround(std::min(1.0, std::max(0.0, t)) * 65535.0));
  }
  double dequantise(int joint, std::uint16_t value) const {
    return lower[joint] + (upper[joint] - lower[joint]) * (value / 65535.0);
  }
};

//! IK of the exact queries: the ground truth's tolerances (1 mm, 0.01 rad), collision
//! checked, from a seed that already reaches the pose's cell or a neighbour. Each seed stops
//! once its error stalls (stall_ratio): an unreachable pose then costs a few iterations per
//! seed instead of max_iterations (measured: the same answers as running the cell's own seed
//! to max_iterations, with a quarter fewer iterations; docs/reach.md, "Exact queries").
//! IK options of the careful solvers (RobotModel's solve and ground truth, the reference the maps
//! are measured against): more iterations than a plain IkOptions.
inline IkOptions reference_ik_defaults() {
  IkOptions o;
  o.max_iterations = 100;
  return o;
}

inline IkOptions exact_ik_defaults() {
  IkOptions o;
  o.max_iterations = 25;
  o.stall_ratio = 0.98;
  return o;
}

//! Options of ReachMap::query_exact.
struct ExactOptions {
  int seeds = 12;  //!< warm starts tried per pose: the cell's own, then reached neighbours'
  IkOptions ik = exact_ik_defaults();
  //! Seeds tried for a pose whose own cell the build never reached (from its neighbours).
  int unreached_seeds = 2;
  //! Give up after this many seeds converged to the pose in collision: the pose is then
  //! blocked (a bin floor, the table) rather than out of reach, and further seeds mostly find
  //! the same colliding posture. 0: no limit.
  int colliding_seeds = 4;
  //! Answer "no" without IK for a pose the gripper alone already blocks
  //! (RobotModel::site_pose_blocked at the IK's tolerances; only when collisions are checked).
  bool blocked_check = true;
  //! Answer "no" without IK for a pose beyond the arm's stretch
  //! (RobotModel::site_pose_out_of_reach at the IK's tolerances).
  bool reach_check = true;
  int threads = 1;  //!< OpenMP threads over the poses
};

class ReachMap {
 public:
  ReachMap() = default;
  //! seeds: one configuration per reached cell (CellSeeds), or empty (no exact queries).
  ReachMap(MapHeader header, std::vector<std::uint8_t> cells, CellSeeds seeds = {});

  const MapHeader& header() const { return header_; }
  const OrientationGrid& grid() const { return *grid_; }
  const std::vector<std::uint8_t>& cells() const { return cells_; }
  std::uint64_t size() const { return cells_.size(); }

  //! Cell index of a pose, or -1 outside the grid. Throws on a non-finite or zero quaternion.
  std::int64_t cell_of(const double* pos, const double* quat_xyzw) const;
  //! Batched query of n poses: pos (n x 3, row-major), quat (n x 4 xyzw). Writes reachable
  //! (the cell passes `rule` and its score is >= min_score, 1..127) and score (s / 127; 0
  //! outside the grid); either output may be null. Throws ReachError naming the first
  //! non-finite pose or zero quaternion.
  void query(const double* pos, const double* quat, std::size_t n, std::uint8_t* reachable, float* score,
             int min_score = 1, CellRule rule = CellRule::any) const;
  //! Batched query with 6-D multilinear interpolation: the centre bit of the cells
  //! around each pose (the 8 voxel centres around its position times the 8 bin centres around
  //! its orientation on its cube face; clamped at the grid's faces and the cube-face seams) is
  //! interpolated; score is that value in [0, 1] and reachable is score >= threshold. Poses
  //! outside the grid are unreachable with score 0. Slower than query(), more accurate
  //! (docs/reach.md, "Accuracy").
  void query_interpolated(const double* pos, const double* quat, std::size_t n, std::uint8_t* reachable,
                          float* score, double threshold = 0.5) const;
  //! Exact batched query: a pose is reachable when DLS IK from the stored configurations of
  //! its cell and of the cell's reached neighbours (CellSeeds; up to options.seeds) puts the
  //! site at the pose, collision-free, within options.ik's tolerances; a pose outside the grid,
  //! or in a cell with no reached neighbour, is not. score as query(). Throws ReachError when the
  //! map holds no configurations or `robot` is not the map's arm (dof, joint names), and for
  //! the first non-finite pose or zero quaternion.
  void query_exact(const RobotModel& robot, const double* pos, const double* quat, std::size_t n,
                   std::uint8_t* reachable, float* score, const ExactOptions& options = {}) const;
  const CellSeeds& seeds() const { return seeds_; }
  //! The stored configuration of a reached cell (dof values, rad); false for an unreached one.
  bool cell_seed(std::int64_t cell, double* q) const;
  //! Centre of a cell: position (m) and xyzw quaternion.
  void cell_centre(std::int64_t cell, double* pos, double* quat_xyzw) const;

  //! Writes the map atomically (temporary file in the same folder, then rename).
  void save(const std::string& path) const;
  //! Reads a map; throws ReachError on a missing, truncated or corrupt file, a wrong magic or
  //! an unknown version.
  static ReachMap load(const std::string& path);
  //! The same from the bytes of a map file; `path` names it in the errors.
  static ReachMap parse(const std::vector<char>& bytes, const std::string& path);

 private:
  MapHeader header_;
  std::vector<std::uint8_t> cells_;
  CellSeeds seeds_;
  std::vector<std::uint32_t> seed_rank_;  // reached cells before each block of 64 cells
  std::shared_ptr<const OrientationGrid> grid_;
  double inv_res_ = 20.0;
};

//! What each build phase did: its name, the work items (samples or frontier cells), the cells
//! reached after it and its wall time (s).
struct BuildPhase {
  std::string name;
  std::uint64_t work = 0;
  std::uint64_t reached = 0;
  double seconds = 0;
};

//! Builds a map (docs/reach.md, section 5): phase 1 marks cells hit by collision-free FK
//! samples; phase 2 fills, round by round, cells next to reached ones with DLS IK towards any
//! pose in the cell; phase 3 runs IK to each reached cell's centre pose (the centre bits);
//! phase 4 scores cells. Deterministic for a seed, whatever the thread count.
ReachMap build_map(const RobotModel& robot, const BuildOptions& options, const Progress& progress = {},
                   std::vector<BuildPhase>* phases = nullptr);

//! Multi-start IK for n poses (checked by check_poses): from seeds[i] (n x dof, or null: none)
//! then `restarts` random starts of pose_rng_seed(seed, i). Writes success[i] and the final
//! configuration q (n x dof), also of failures.
void solve_ik_batch(const RobotModel& robot, const double* pos, const double* quat, std::size_t n,
                    const double* seeds, int restarts, std::uint64_t seed, const IkOptions& options,
                    std::uint8_t* success, double* q);

//! Ground truth for evaluation: a careful multi-start IK (many random restarts, collision
//! checked) for each of n poses. Writes 1 when a collision-free configuration within limits
//! reaches the pose within the tolerances of `options`.
void ground_truth(const RobotModel& robot, const double* pos, const double* quat, std::size_t n, int restarts,
                  std::uint64_t seed, const IkOptions& options, std::uint8_t* reachable,
                  const Progress& progress = {});

//! Every batched function's pose check: throws ReachError naming pose i when a position or
//! quaternion component is NaN or infinite, or the quaternion is zero (is_zero_quaternion).
void check_pose(const double* pos, const double* quat_xyzw, std::size_t i);
//! check_pose for poses 0..n-1 of (n x 3) positions and (n x 4) quaternions.
void check_poses(const double* pos, const double* quat_xyzw, std::size_t n);

//! The random stream of pose i of a batch drawn from `seed`: the same pose gets the same
//! restarts whatever the thread count and whichever batched function asks.
inline std::uint64_t pose_rng_seed(std::uint64_t seed, std::size_t i) {
  return seed * 0x9E3779B97F4A7C15ull + i;
}

// The core's rotation helpers (keypose/rotation.hpp), by their names here too.
using keypose::matrix_to_quat;
using keypose::quat_to_matrix;
using keypose::quat_wxyz_to_matrix;
//! The frame of a pose: position (3, m) and xyzw quaternion (any non-zero norm).
inline Frame pose_frame(const double* pos, const double* quat_xyzw) {
  Frame f;
  f.p = Vec3(pos[0], pos[1], pos[2]);
  f.R = quat_to_matrix(quat_xyzw);
  return f;
}

}  // namespace keypose::reach
