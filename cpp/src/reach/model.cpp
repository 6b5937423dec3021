// Robot models for reachability: MJCF loading (MuJoCo C API), kinematics, FCL collision.
#include "keypose/reach.hpp"
#include "../rng.hpp"

#include <mujoco/mujoco.h>

#include <fcl/narrowphase/collision.h>
#include <fcl/geometry/shape/box.h>
#include <fcl/geometry/shape/capsule.h>
#include <fcl/geometry/shape/convex.h>
#include <fcl/geometry/shape/cylinder.h>
#include <fcl/geometry/shape/ellipsoid.h>
#include <fcl/geometry/shape/sphere.h>

#include <Eigen/LU>

#include <cmath>
#include <fstream>
#include <mutex>
#include <sstream>

namespace keypose::reach {

namespace {

constexpr double kPi = 3.14159265358979323846;

std::mutex& mujoco_mutex() {
  static std::mutex m;
  return m;
}

//! A rotation that takes the z axis to the unit vector w.
Mat3 z_to(const Vec3& w) {
  return Eigen::Quaterniond::FromTwoVectors(Vec3::UnitZ(), w).toRotationMatrix();
}

std::string text_of(const mjModel* m, const char* name) {
  const int id = mj_name2id(m, mjOBJ_TEXT, name);
  if (id < 0) return {};
  return std::string(m->text_data + m->text_adr[id]);
}

std::vector<double> numeric_of(const mjModel* m, const char* name) {
  const int id = mj_name2id(m, mjOBJ_NUMERIC, name);
  if (id < 0) return {};
  const mjtNum* data = m->numeric_data + m->numeric_adr[id];
  return std::vector<double>(data, data + m->numeric_size[id]);
}

std::vector<std::string> split_words(const std::string& s) {
  std::istringstream in(s);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

}  // namespace

//! Frames of a configuration (world + one per joint); small so that stack arrays are cheap.
constexpr int kMaxFrames = 16;

//! One moving frame per arm joint: F_j = F_parent * offset * Rz(q_j - q0_j); z is the axis.
struct JointFrame {
  int parent = 0;  // frame index; 0 is the static world frame
  Frame offset;
  double q0 = 0;
  int qposadr = 0;
  int mj_joint = 0;
};

//! A collision geom attached to a frame.
struct CollisionGeom {
  int frame = 0;
  Frame offset;  // frame -> geom
  int mj_geom = -1;
  int body = -1;
  Vec3 centre{0, 0, 0};  // centre of the geom's local bounding box, geom frame (m)
  Vec3 half{0, 0, 0};    // half extents of that box (m)
  double radius = 0;     // |half|: bounding sphere about the centre (m)
  std::shared_ptr<fcl::CollisionGeometryd> shape;
};

struct ModelData {
  std::shared_ptr<mjModel> model;
  ModelInfo info;
  int dof = 0;
  std::vector<JointFrame> joints;  // frames 1..dof (index i -> frame i + 1)
  std::vector<double> lower, upper;
  std::vector<std::uint64_t> ancestors;  // per frame: bit j set when joint j moves it
  int site = -1;
  int site_frame = 0;
  Frame site_offset;
  std::vector<CollisionGeom> geoms;
  std::vector<std::pair<int, int>> all_pairs;  // after the adjacency and contype filters
  // What in_collision tests: all_pairs less those never in collision in the load-time sample.
  std::vector<std::pair<int, int>> pairs;
  // The pairs of `pairs` between a geom rigid with the site (on the frame the site hangs on)
  // and a static geom of the environment, as (rigid, static); site_pose_blocked tests them.
  std::vector<std::pair<int, int>> site_static_pairs;
  std::vector<double> site_reach;  // per geom on the site's frame: its farthest point from the site (m)
  Frame site_inverse;              // site_offset.inverse(): site pose -> pose of the site's frame
  // The shoulder: the point of the first joint's axis nearest the second joint's origin
  // (static; the second joint's origin itself on arms whose first two axes meet).
  Vec3 shoulder = Vec3::Zero();
  // The wrist anchor, in the coordinates of the frame the site hangs on (the last joint's):
  // the point of that joint's axis nearest the joint before it (fixed by the site pose
  // whatever the last joint's angle).
  Vec3 anchor = Vec3::Zero();
  // Range of the distance from the shoulder to the anchor over the joint limits, by sampling
  // and local search (site_pose_out_of_reach).
  double anchor_min = 0, anchor_max = 0;

  //! Distance from the shoulder to the anchor at q (m).
  double anchor_distance(const double* q) const {
    Frame f[kMaxFrames];
    frames(q, f);
    return (f[site_frame].R * anchor + f[site_frame].p - shoulder).norm();
  }
  std::vector<int> body_frame;  // MuJoCo body -> frame

  // Frames of a configuration: index 0 is the world.
  void frames(const double* q, Frame* out) const {
    out[0] = Frame{};
    for (int i = 0; i < dof; ++i) {
      const JointFrame& j = joints[i];
      Frame f = out[j.parent] * j.offset;
      const double a = q[i] - j.q0;
      const double c = std::cos(a), s = std::sin(a);
      const Vec3 x = f.R.col(0), y = f.R.col(1);
      f.R.col(0) = c * x + s * y;
      f.R.col(1) = -s * x + c * y;
      out[i + 1] = f;
    }
  }
};

namespace {
void prune_pairs(ModelData& d, int samples);
void measure_anchor_range(ModelData& d);
}  // namespace

RobotModel::RobotModel() : d_(std::make_unique<ModelData>()) {}
RobotModel::RobotModel(RobotModel&&) noexcept = default;
RobotModel& RobotModel::operator=(RobotModel&&) noexcept = default;
RobotModel::~RobotModel() = default;

int RobotModel::dof() const {
  return d_->dof;
}
const ModelInfo& RobotModel::info() const {
  return d_->info;
}
const std::vector<double>& RobotModel::lower() const {
  return d_->lower;
}
const std::vector<double>& RobotModel::upper() const {
  return d_->upper;
}

RobotModel RobotModel::load(const std::string& path, const ModelSpec& spec) {
  {
    std::ifstream probe(path);
    if (!probe) throw ReachError("robot model " + path + ": no such file or not readable");
  }
  char error[1024] = "";
  mjModel* raw = nullptr;
  {
    std::lock_guard<std::mutex> lock(mujoco_mutex());
    raw = mj_loadXML(path.c_str(), nullptr, error, sizeof error);
  }
  if (!raw) {
    throw ReachError("robot model " + path + ": MuJoCo cannot load it: " + std::string(error));
  }
  RobotModel robot;
  ModelData& d = *robot.d_;
  d.model = std::shared_ptr<mjModel>(raw, [](mjModel* m) { mj_deleteModel(m); });
  const mjModel* m = raw;
  ModelInfo& info = d.info;
  info.path = path;
  info.robot = text_of(m, "keypose_robot");
  info.gripper = text_of(m, "keypose_gripper");
  info.task = text_of(m, "keypose_task");
  info.site = spec.site.empty() ? text_of(m, "keypose_site") : spec.site;
  info.joints = spec.joints.empty() ? split_words(text_of(m, "keypose_joints")) : spec.joints;
  if (info.joints.empty()) {
    for (int j = 0; j < m->njnt; ++j) {
      if (m->jnt_type[j] == mjJNT_HINGE) {
        const char* n = mj_id2name(m, mjOBJ_JOINT, j);
        info.joints.push_back(n ? n : "joint" + std::to_string(j));
      }
    }
  }
  if (info.joints.empty()) throw ReachError("robot model " + path + ": no hinge joints");
  if (info.site.empty()) {
    throw ReachError("robot model " + path + ": no site named (give one, or a <custom> text keypose_site)");
  }
  if (info.joints.size() >= static_cast<std::size_t>(kMaxFrames)) {
    throw ReachError("robot model " + path + ": more than " + std::to_string(kMaxFrames - 1) + " arm joints");
  }
  const std::vector<double> base = numeric_of(m, "keypose_base_pose");
  if (base.size() == 7) {
    std::copy(base.begin(), base.end(), info.base_pose.begin());
    info.has_base_pose = true;
  }
  const std::vector<double> bounds = numeric_of(m, "keypose_bounds");
  if (bounds.size() == 6) {
    std::copy(bounds.begin(), bounds.end(), info.bounds.begin());
    info.has_bounds = true;
  }
  info.home = numeric_of(m, "keypose_home");

  d.site = mj_name2id(m, mjOBJ_SITE, info.site.c_str());
  if (d.site < 0) throw ReachError("robot model " + path + ": no site named " + info.site);

  // Arm joints.
  std::vector<int> joint_index(m->njnt, -1);
  for (std::size_t i = 0; i < info.joints.size(); ++i) {
    const int j = mj_name2id(m, mjOBJ_JOINT, info.joints[i].c_str());
    if (j < 0) throw ReachError("robot model " + path + ": no joint named " + info.joints[i]);
    if (m->jnt_type[j] != mjJNT_HINGE) {
      throw ReachError("robot model " + path + ": joint " + info.joints[i] + " is not a hinge joint");
    }
    if (joint_index[j] >= 0)
      throw ReachError("robot model " + path + ": joint " + info.joints[i] + " is named twice");
    joint_index[j] = static_cast<int>(i);
  }
  d.dof = static_cast<int>(info.joints.size());
  d.joints.resize(d.dof);
  d.lower.resize(d.dof);
  d.upper.resize(d.dof);

  // Body attachments: body world pose = F[frame] * offset.
  std::vector<int> att_frame(m->nbody, 0);
  std::vector<Frame> att_offset(m->nbody);
  std::vector<int> frame_parent(d.dof + 1, -1);
  for (int b = 1; b < m->nbody; ++b) {
    const int p = m->body_parentid[b];
    Frame local;
    local.p = Vec3(m->body_pos[3 * b], m->body_pos[3 * b + 1], m->body_pos[3 * b + 2]);
    local.R = quat_wxyz_to_matrix(m->body_quat + 4 * b);
    Frame pose = att_offset[p] * local;
    int frame = att_frame[p];
    int arm_joints = 0;
    for (int j = m->body_jntadr[b]; j < m->body_jntadr[b] + m->body_jntnum[b]; ++j) {
      const int i = joint_index[j];
      if (i < 0) continue;  // a joint outside the arm stays at qpos0
      if (++arm_joints > 1) {
        throw ReachError("robot model " + path + ": body " +
                         std::string(mj_id2name(m, mjOBJ_BODY, b) ? mj_id2name(m, mjOBJ_BODY, b) : "?") +
                         " holds more than one arm joint");
      }
      const Vec3 anchor(m->jnt_pos[3 * j], m->jnt_pos[3 * j + 1], m->jnt_pos[3 * j + 2]);
      Vec3 axis(m->jnt_axis[3 * j], m->jnt_axis[3 * j + 1], m->jnt_axis[3 * j + 2]);
      axis.normalize();
      const Mat3 C = z_to(axis);
      JointFrame& jf = d.joints[i];
      jf.parent = frame;
      jf.offset = pose * Frame{C, anchor};
      jf.q0 = m->qpos0[m->jnt_qposadr[j]];
      jf.qposadr = m->jnt_qposadr[j];
      jf.mj_joint = j;
      frame_parent[i + 1] = frame;
      frame = i + 1;
      // body = F_joint * C^T * Trans(-anchor)
      pose = Frame{C.transpose(), -(C.transpose() * anchor)};
      if (m->jnt_limited[j]) {
        d.lower[i] = m->jnt_range[2 * j];
        d.upper[i] = m->jnt_range[2 * j + 1];
        if (!(d.lower[i] < d.upper[i])) {
          throw ReachError("robot model " + path + ": joint " + info.joints[i] + " has an empty range");
        }
      } else {
        d.lower[i] = -kPi;
        d.upper[i] = kPi;
      }
    }
    att_frame[b] = frame;
    att_offset[b] = pose;
  }
  // Frames must be numbered parents first for frames(): joints appear in body order, but the
  // arm's joint list may be in another order.
  for (int i = 0; i < d.dof; ++i) {
    if (d.joints[i].parent >= i + 1) {
      throw ReachError("robot model " + path +
                       ": arm joints must be listed from the base "
                       "outwards (joint " +
                       info.joints[i] + " comes before its parent)");
    }
  }
  d.ancestors.assign(d.dof + 1, 0);
  for (int f = 1; f <= d.dof; ++f) {
    d.ancestors[f] = d.ancestors[frame_parent[f]] | (std::uint64_t(1) << (f - 1));
  }
  d.body_frame = att_frame;
  d.site_frame = att_frame[m->site_bodyid[d.site]];
  {
    Frame local;
    const int s = d.site;
    local.p = Vec3(m->site_pos[3 * s], m->site_pos[3 * s + 1], m->site_pos[3 * s + 2]);
    local.R = quat_wxyz_to_matrix(m->site_quat + 4 * s);
    d.site_offset = att_offset[m->site_bodyid[s]] * local;
  }
  if (d.ancestors[d.site_frame] == 0) {
    throw ReachError("robot model " + path + ": site " + info.site + " is not moved by any arm joint");
  }

  // Collision geometry.
  for (int g = 0; g < m->ngeom; ++g) {
    if (m->geom_contype[g] == 0 && m->geom_conaffinity[g] == 0) continue;
    const int type = m->geom_type[g];
    if (type == mjGEOM_PLANE || type == mjGEOM_HFIELD) continue;
    CollisionGeom cg;
    cg.mj_geom = g;
    cg.body = m->geom_bodyid[g];
    cg.frame = att_frame[cg.body];
    Frame local;
    local.p = Vec3(m->geom_pos[3 * g], m->geom_pos[3 * g + 1], m->geom_pos[3 * g + 2]);
    local.R = quat_wxyz_to_matrix(m->geom_quat + 4 * g);
    cg.offset = att_offset[cg.body] * local;
    const mjtNum* size = m->geom_size + 3 * g;
    switch (type) {
      case mjGEOM_SPHERE:
        cg.shape = std::make_shared<fcl::Sphered>(size[0]);
        break;
      case mjGEOM_CAPSULE:
        cg.shape = std::make_shared<fcl::Capsuled>(size[0], 2 * size[1]);
        break;
      case mjGEOM_CYLINDER:
        cg.shape = std::make_shared<fcl::Cylinderd>(size[0], 2 * size[1]);
        break;
      case mjGEOM_ELLIPSOID:
        cg.shape = std::make_shared<fcl::Ellipsoidd>(size[0], size[1], size[2]);
        break;
      case mjGEOM_BOX:
        cg.shape = std::make_shared<fcl::Boxd>(2 * size[0], 2 * size[1], 2 * size[2]);
        break;
      case mjGEOM_MESH: {
        const int mesh = m->geom_dataid[g];
        const int vadr = m->mesh_vertadr[mesh], vnum = m->mesh_vertnum[mesh];
        const int fadr = m->mesh_faceadr[mesh], fnum = m->mesh_facenum[mesh];
        auto verts = std::make_shared<std::vector<fcl::Vector3d>>();
        verts->reserve(vnum);
        for (int v = 0; v < vnum; ++v) {
          const float* x = m->mesh_vert + 3 * (vadr + v);
          verts->emplace_back(x[0], x[1], x[2]);
        }
        auto faces = std::make_shared<std::vector<int>>();
        faces->reserve(4 * fnum);
        for (int f = 0; f < fnum; ++f) {
          const int* t = m->mesh_face + 3 * (fadr + f);
          faces->insert(faces->end(), {3, t[0], t[1], t[2]});
        }
        if (vnum < 4 || fnum < 4) {
          throw ReachError("robot model " + path + ": mesh of geom " + std::to_string(g) +
                           " has too few vertices or faces");
        }
        cg.shape = std::make_shared<fcl::Convexd>(verts, fnum, faces);
        break;
      }
      default:
        throw ReachError("robot model " + path + ": geom " + std::to_string(g) + " has an unsupported type");
    }
    cg.shape->computeLocalAABB();
    cg.centre = cg.shape->aabb_local.center();
    cg.half = 0.5 * (cg.shape->aabb_local.max_ - cg.shape->aabb_local.min_);
    cg.radius = cg.half.norm();
    d.geoms.push_back(cg);
  }
  if (d.geoms.size() > 256) {
    throw ReachError("robot model " + path + ": more than 256 collision geoms");
  }

  // Pair filter: different frames, not parent and child, not both static, contype/conaffinity
  // compatible, not excluded by <contact><exclude>.
  auto excluded = [&](int b1, int b2) {
    for (int e = 0; e < m->nexclude; ++e) {
      const int s = m->exclude_signature[e];
      const int lo = std::min(b1, b2), hi = std::max(b1, b2);
      if (s == ((lo << 16) + hi)) return true;
    }
    return false;
  };
  for (std::size_t a = 0; a < d.geoms.size(); ++a) {
    for (std::size_t b = a + 1; b < d.geoms.size(); ++b) {
      const CollisionGeom& ga = d.geoms[a];
      const CollisionGeom& gb = d.geoms[b];
      if (ga.frame == gb.frame) continue;
      if (frame_parent[ga.frame] == gb.frame || frame_parent[gb.frame] == ga.frame) continue;
      const int ta = m->geom_contype[ga.mj_geom], ca = m->geom_conaffinity[ga.mj_geom];
      const int tb = m->geom_contype[gb.mj_geom], cb = m->geom_conaffinity[gb.mj_geom];
      if (!((ta & cb) || (tb & ca))) continue;
      if (excluded(ga.body, gb.body)) continue;
      d.all_pairs.emplace_back(static_cast<int>(a), static_cast<int>(b));
    }
  }
  prune_pairs(d, spec.prune_samples);
  d.site_reach.assign(d.geoms.size(), 0.0);
  d.site_inverse = d.site_offset.inverse();
  for (const auto& [a, b] : d.pairs) {
    const int fa = d.geoms[a].frame, fb = d.geoms[b].frame;
    if (!((fa == d.site_frame && fb == 0) || (fb == d.site_frame && fa == 0))) continue;
    const int rigid = fa == 0 ? b : a;
    const CollisionGeom& g = d.geoms[rigid];
    // The geom's bounding sphere, seen from the site.
    const Frame in_site = d.site_inverse * g.offset;
    d.site_reach[rigid] = (in_site.R * g.centre + in_site.p).norm() + g.radius;
    d.site_static_pairs.emplace_back(rigid, fa == 0 ? a : b);
  }
  measure_anchor_range(d);
  return robot;
}

Frame RobotModel::fk(const double* q) const {
  Frame frames[kMaxFrames];
  d_->frames(q, frames);
  return frames[d_->site_frame] * d_->site_offset;
}

Frame RobotModel::fk_jacobian(const double* q, Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, 16>& J) const {
  Frame frames[kMaxFrames];
  d_->frames(q, frames);
  const Frame site = frames[d_->site_frame] * d_->site_offset;
  J.setZero(6, d_->dof);
  const std::uint64_t mask = d_->ancestors[d_->site_frame];
  for (int i = 0; i < d_->dof; ++i) {
    if (!(mask >> i & 1)) continue;
    const Vec3 z = frames[i + 1].R.col(2);
    J.block<3, 1>(0, i) = z.cross(site.p - frames[i + 1].p);
    J.block<3, 1>(3, i) = z;
  }
  return site;
}

Frame RobotModel::fk_reference(const double* q) const {
  const mjModel* m = d_->model.get();
  mjData* data = mj_makeData(m);
  mju_copy(data->qpos, m->qpos0, m->nq);
  for (int i = 0; i < d_->dof; ++i) data->qpos[d_->joints[i].qposadr] = q[i];
  mj_kinematics(m, data);
  Frame out;
  const int s = d_->site;
  out.p = Vec3(data->site_xpos[3 * s], data->site_xpos[3 * s + 1], data->site_xpos[3 * s + 2]);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) out.R(r, c) = data->site_xmat[9 * s + 3 * r + c];
  mj_deleteData(data);
  return out;
}

bool RobotModel::within_limits(const double* q) const {
  for (int i = 0; i < d_->dof; ++i) {
    if (!(q[i] >= d_->lower[i] && q[i] <= d_->upper[i])) return false;
  }
  return true;
}

namespace {

//! True when two oriented boxes overlap (separating-axis test over the 15 candidate axes).
//! Box a: rotation Ra, centre ca, half extents ha; likewise b.
bool boxes_overlap(const Mat3& Ra, const Vec3& ca, const Vec3& ha, const Mat3& Rb, const Vec3& cb,
                   const Vec3& hb) {
  const Mat3 C = Ra.transpose() * Rb;  // b's axes in a's frame
  const Vec3 t = Ra.transpose() * (cb - ca);
  Mat3 A = C.cwiseAbs();
  A.array() += 1e-12;
  for (int i = 0; i < 3; ++i) {
    if (std::fabs(t[i]) > ha[i] + A.row(i).dot(hb)) return false;
  }
  for (int j = 0; j < 3; ++j) {
    if (std::fabs(t.dot(C.col(j))) > A.col(j).dot(ha) + hb[j]) return false;
  }
  for (int i = 0; i < 3; ++i) {
    const int i1 = (i + 1) % 3, i2 = (i + 2) % 3;
    for (int j = 0; j < 3; ++j) {
      const int j1 = (j + 1) % 3, j2 = (j + 2) % 3;
      const double ra = ha[i1] * A(i2, j) + ha[i2] * A(i1, j);
      const double rb = hb[j1] * A(i, j2) + hb[j2] * A(i, j1);
      if (std::fabs(t[i2] * C(i1, j) - t[i1] * C(i2, j)) > ra + rb) return false;
    }
  }
  return true;
}

fcl::Transform3d to_fcl(const Frame& f) {
  fcl::Transform3d t = fcl::Transform3d::Identity();
  t.linear() = f.R;
  t.translation() = f.p;
  return t;
}

}  // namespace

namespace {

//! World poses of the collision geoms at a configuration, computed on demand.
class GeomPoses {
 public:
  GeomPoses(const ModelData& d, const double* q) : d_(d) { d.frames(q, frames_); }
  const Frame& operator()(int g) {
    if (!ready_[g]) {
      world_[g] = frames_[d_.geoms[g].frame] * d_.geoms[g].offset;
      ready_[g] = true;
    }
    return world_[g];
  }

 private:
  static constexpr int kMaxGeoms = 256;  // load() refuses more
  const ModelData& d_;
  Frame frames_[kMaxFrames];
  Frame world_[kMaxGeoms];
  bool ready_[kMaxGeoms] = {};
};

//! The broad phase of two placed geoms: false when their bounding spheres overlap by no more
//! than `depth` (m) or their oriented bounding boxes are apart, so that they cannot
//! interpenetrate deeper than `depth` (0: cannot touch).
bool may_overlap(const CollisionGeom& ga, const Frame& fa, const CollisionGeom& gb, const Frame& fb,
                 double depth) {
  const Vec3 ca = fa.R * ga.centre + fa.p;
  const Vec3 cb = fb.R * gb.centre + fb.p;
  const double r = ga.radius + gb.radius - depth;
  if (r < 0 || (ca - cb).squaredNorm() > r * r) return false;
  return boxes_overlap(fa.R, ca, ga.half, fb.R, cb, gb.half);
}

//! 0: culled by the broad phase; 1: FCL says apart; 2: FCL says in collision.
int test_pair(const ModelData& d, GeomPoses& pose, int a, int b) {
  const CollisionGeom& ga = d.geoms[a];
  const CollisionGeom& gb = d.geoms[b];
  const Frame& fa = pose(a);
  const Frame& fb = pose(b);
  if (!may_overlap(ga, fa, gb, fb, 0.0)) return 0;
  fcl::CollisionRequestd request(1, false);
  fcl::CollisionResultd result;
  fcl::collide(ga.shape.get(), to_fcl(fa), gb.shape.get(), to_fcl(fb), request, result);
  return result.isCollision() ? 2 : 1;
}

//! The MoveIt-style "never in collision" filter: a pair that reaches the narrow phase in at
//! least a fifth of `samples` random configurations within the limits but never collides is
//! dropped (such pairs, like neighbouring wrist links, would otherwise cost a GJK call on
//! nearly every check). The pairs that remain are ordered by how often they collided, so that
//! a colliding configuration is found early. Deterministic (a fixed random stream).
void prune_pairs(ModelData& d, int samples) {
  const std::size_t n = d.all_pairs.size();
  std::vector<int> tested(n, 0), hits(n, 0);
  keypose::detail::Rng rng(0x5eed, 0x9a);
  std::vector<double> q(d.dof);
  for (int s = 0; s < samples; ++s) {
    for (int i = 0; i < d.dof; ++i) q[i] = rng.uniform(d.lower[i], d.upper[i]);
    GeomPoses pose(d, q.data());
    for (std::size_t p = 0; p < n; ++p) {
      const int r = test_pair(d, pose, d.all_pairs[p].first, d.all_pairs[p].second);
      tested[p] += r > 0;
      hits[p] += r == 2;
    }
  }
  std::vector<std::size_t> order;
  d.pairs.clear();
  for (std::size_t p = 0; p < n; ++p) {
    const bool never_collides = samples > 0 && hits[p] == 0 && tested[p] * 5 >= samples;
    if (!never_collides) order.push_back(p);
  }
  std::stable_sort(order.begin(), order.end(),
                   [&](std::size_t x, std::size_t y) { return hits[x] > hits[y]; });
  for (std::size_t p : order) d.pairs.push_back(d.all_pairs[p]);
}

//! The smallest and largest anchor distance over the joint limits: the extremes of 100,000
//! uniform configurations, each then improved by a coordinate search (steps from 0.2 down to
//! 1e-4 rad) from the 8 best samples. Deterministic (a fixed random stream).
void measure_anchor_range(ModelData& d) {
  constexpr int kSamples = 100000, kStarts = 8;
  const Frame first = d.joints[0].offset;  // the first joint's frame at its zero (z: its axis)
  const Vec3 axis = first.R.col(2);
  const bool chain = d.dof > 1 && d.joints[1].parent == 1;
  const Vec3 second = chain ? (first * d.joints[1].offset).p : first.p;
  d.shoulder = first.p + axis * axis.dot(second - first.p);
  // The joint before the last sits at -R^T p in the last joint's frame (offset R, p from it);
  // turning the last joint swings it about z, keeping its z.
  const Frame& last = d.joints[d.site_frame - 1].offset;
  d.anchor = Vec3(0, 0, -(last.R.transpose() * last.p).z());
  keypose::detail::Rng rng(0xa7c4, 0x11);
  std::vector<double> q(d.dof);
  // The best starts, (signed distance, configuration), for the minimum (sign -1, index 0) and
  // the maximum (+1, index 1), from one stream of samples.
  std::vector<std::pair<double, std::vector<double>>> starts[2];
  for (int s = 0; s < kSamples; ++s) {
    for (int i = 0; i < d.dof; ++i) q[i] = rng.uniform(d.lower[i], d.upper[i]);
    const double distance = d.anchor_distance(q.data());
    for (int k = 0; k < 2; ++k) {
      auto& best = starts[k];
      const double v = k == 0 ? -distance : distance;
      if (best.size() < kStarts || v > best.back().first) {
        best.emplace_back(v, q);
        std::sort(best.begin(), best.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
        if (best.size() > kStarts) best.pop_back();
      }
    }
  }
  for (int k = 0; k < 2; ++k) {
    const double sign = k == 0 ? -1.0 : 1.0;
    auto& best = starts[k];
    double extreme = best.front().first;
    for (auto& [value, x] : best) {
      for (double step = 0.2; step >= 1e-4; step *= 0.5) {
        for (bool moved = true; moved;) {
          moved = false;
          for (int i = 0; i < d.dof; ++i) {
            for (const double dir : {-1.0, 1.0}) {
              const double keep = x[i];
              x[i] = std::min(d.upper[i], std::max(d.lower[i], keep + dir * step));
              const double v = sign * d.anchor_distance(x.data());
              if (v > value + 1e-12) {
                value = v;
                moved = true;
              } else {
                x[i] = keep;
              }
            }
          }
        }
      }
      extreme = std::max(extreme, value);
    }
    (sign < 0 ? d.anchor_min : d.anchor_max) = sign * extreme;
  }
}

}  // namespace

bool RobotModel::in_collision(const double* q) const {
  const ModelData& d = *d_;
  GeomPoses pose(d, q);
  for (const auto& [a, b] : d.pairs) {
    if (test_pair(d, pose, a, b) == 2) return true;
  }
  return false;
}

bool RobotModel::site_pose_blocked(const Frame& site, double position_tolerance,
                                   double orientation_tolerance) const {
  const ModelData& d = *d_;
  const Frame carrier = site * d.site_inverse;  // the frame the site hangs on, placed there
  for (const auto& [a, b] : d.site_static_pairs) {
    const CollisionGeom& g = d.geoms[a];
    const CollisionGeom& e = d.geoms[b];
    const Frame fg = carrier * g.offset;
    const Frame& fe = e.offset;  // static geoms hang on the world frame
    // Any site pose within the tolerances moves each point of g by at most this much.
    const double slack = position_tolerance + orientation_tolerance * d.site_reach[a];
    if (!may_overlap(g, fg, e, fe, slack)) continue;
    fcl::CollisionRequestd request(1, true);
    fcl::CollisionResultd result;
    fcl::collide(g.shape.get(), to_fcl(fg), e.shape.get(), to_fcl(fe), request, result);
    if (result.isCollision() && result.getContact(0).penetration_depth > slack) return true;
  }
  return false;
}

double RobotModel::anchor_min_distance() const {
  return d_->anchor_min;
}
double RobotModel::anchor_max_distance() const {
  return d_->anchor_max;
}

bool RobotModel::site_pose_out_of_reach(const Frame& site, double position_tolerance,
                                        double orientation_tolerance) const {
  const ModelData& d = *d_;
  const Frame carrier = site * d.site_inverse;  // the frame the site hangs on, placed there
  const double distance = (carrier.R * d.anchor + carrier.p - d.shoulder).norm();
  // A site pose within the tolerances moves the anchor by at most this much.
  const double slack =
      position_tolerance + orientation_tolerance * (d.anchor - d.site_offset.p).norm() + kAnchorMargin;
  return distance > d.anchor_max + slack || distance < d.anchor_min - slack;
}

bool RobotModel::in_collision_reference(const double* q, double depth) const {
  const ModelData& d = *d_;
  const mjModel* m = d.model.get();
  mjData* data = mj_makeData(m);
  mju_copy(data->qpos, m->qpos0, m->nq);
  for (int i = 0; i < d.dof; ++i) data->qpos[d.joints[i].qposadr] = q[i];
  mj_fwdPosition(m, data);
  // The pairs of the adjacency and contype filters (including pruned ones), as geom ids.
  bool hit = false;
  for (int c = 0; c < data->ncon && !hit; ++c) {
    const mjContact& con = data->contact[c];
    if (!(con.dist < -depth)) continue;
    for (const auto& [a, b] : d.all_pairs) {
      const int ga = d.geoms[a].mj_geom, gb = d.geoms[b].mj_geom;
      if ((con.geom1 == ga && con.geom2 == gb) || (con.geom1 == gb && con.geom2 == ga)) {
        hit = true;
        break;
      }
    }
  }
  mj_deleteData(data);
  return hit;
}

}  // namespace keypose::reach
