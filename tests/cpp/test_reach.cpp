// The reach suite: every kernel against an independent slow reference, on the small test arm
// of tests/cpp/data/reach_arm.xml (seeded random trials).
#include <doctest/doctest.h>

#include "keypose/crc32.hpp"
#include "keypose/reach.hpp"

#include <mujoco/mujoco.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include <omp.h>

using namespace keypose::reach;

namespace {

const std::string kData = KEYPOSE_REACH_TEST_DATA;
const std::string kArm = kData + "/reach_arm.xml";
constexpr double kPi = 3.14159265358979323846;

const RobotModel& arm() {
  static const RobotModel model = RobotModel::load(kArm);
  return model;
}

std::vector<double> random_q(const RobotModel& r, std::mt19937_64& rng) {
  std::vector<double> q(r.dof());
  for (int i = 0; i < r.dof(); ++i) {
    q[i] = std::uniform_real_distribution<double>(r.lower()[i], r.upper()[i])(rng);
  }
  return q;
}

std::vector<double> random_quat(std::mt19937_64& rng) {
  std::normal_distribution<double> n;
  std::vector<double> q(4);
  double s = 0;
  for (double& v : q) {
    v = n(rng);
    s += v * v;
  }
  for (double& v : q) v /= std::sqrt(s);
  return q;
}

double rotation_angle(const Mat3& a, const Mat3& b) {
  const double c = std::min(1.0, std::max(-1.0, ((a.transpose() * b).trace() - 1) / 2));
  return std::acos(c);
}

//! The orientation bin written out from the definition in docs/reach.md (atan, floor).
int reference_bin(const double* q, int n) {
  int k = 0;
  for (int i = 1; i < 4; ++i) {
    if (std::fabs(q[i]) > std::fabs(q[k])) k = i;
  }
  int idx = k;
  for (int i = 0; i < 4; ++i) {
    if (i == k) continue;
    const double t = std::atan(q[i] / q[k]);
    int c = static_cast<int>(std::floor((t + kPi / 4) / (kPi / 2) * n));
    c = std::min(n - 1, std::max(0, c));
    idx = idx * n + c;
  }
  return idx;
}

std::string temp_path(const std::string& name) {
  return (std::string(std::getenv("TMPDIR") ? std::getenv("TMPDIR") : "/tmp")) + "/keypose_reach_test_" +
         name;
}

std::vector<char> read_all(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<char>((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void write_all(const std::string& path, const std::vector<char>& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

BuildOptions small_build() {
  BuildOptions o;
  o.resolution = 0.1;
  o.bounds = {-0.3, -0.3, 0.8, 0.2, 0.3, 1.1};
  o.orientation_n = 3;
  o.fk_samples = 400000;
  o.ik_rounds = 6;
  o.seed = 11;
  o.threads = 1;
  return o;
}

const ReachMap& small_map() {
  static const ReachMap map = build_map(arm(), small_build());
  return map;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const ReachError& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST_SUITE("reach") {
  TEST_CASE("model loading reads the custom entries and rejects bad input") {
    const RobotModel& r = arm();
    CHECK(r.dof() == 6);
    CHECK(r.info().robot == "TestArm");
    CHECK(r.info().site == "grip_site");
    CHECK(r.info().has_bounds);
    CHECK(r.info().home.size() == 6);
    // j1 has no limits: [-pi, pi].
    CHECK(r.lower()[0] == doctest::Approx(-kPi));
    CHECK(r.upper()[1] == doctest::Approx(1.8));
    CHECK(error_of([] { RobotModel::load(kData + "/no_such_file.xml"); }).find("no such file") !=
          std::string::npos);
    const std::string bad = temp_path("bad.xml");
    write_all(bad, {'<', 'm', 'u', 'j', 'o', 'c', 'o', '>'});
    CHECK(error_of([&] { RobotModel::load(bad); }).find("MuJoCo cannot load it") != std::string::npos);
    std::remove(bad.c_str());
    CHECK(error_of([] { RobotModel::load(kArm, {"nope", {}}); }).find("no site named nope") !=
          std::string::npos);
    CHECK(error_of([] { RobotModel::load(kArm, {"", {"j1", "j9"}}); }).find("no joint named j9") !=
          std::string::npos);
    CHECK(error_of([] { RobotModel::load(kArm, {"", {"j2", "j1"}}); }).find("base outwards") !=
          std::string::npos);
  }

  TEST_CASE("forward kinematics matches MuJoCo's mj_kinematics") {
    const RobotModel& r = arm();
    std::mt19937_64 rng(1);
    double worst = 0;
    for (int t = 0; t < 300; ++t) {
      const auto q = random_q(r, rng);
      const Frame a = r.fk(q.data());
      const Frame b = r.fk_reference(q.data());
      worst = std::max(worst, (a.p - b.p).norm() + (a.R - b.R).norm());
    }
    CHECK(worst < 1e-9);
  }

  TEST_CASE("the Jacobian matches finite differences of the FK") {
    const RobotModel& r = arm();
    std::mt19937_64 rng(2);
    Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, 16> J(6, r.dof());
    const double h = 1e-6;
    double worst = 0;
    for (int t = 0; t < 50; ++t) {
      auto q = random_q(r, rng);
      const Frame f = r.fk_jacobian(q.data(), J);
      for (int i = 0; i < r.dof(); ++i) {
        auto qp = q;
        qp[i] += h;
        const Frame g = r.fk(qp.data());
        const Vec3 dp = (g.p - f.p) / h;
        const Eigen::AngleAxisd aa(g.R * f.R.transpose());
        const Vec3 dw = aa.axis() * aa.angle() / h;
        worst = std::max(worst, (dp - J.block<3, 1>(0, i)).norm());
        worst = std::max(worst, (dw - J.block<3, 1>(3, i)).norm());
      }
    }
    CHECK(worst < 1e-4);
  }

  TEST_CASE("FCL collision agrees with MuJoCo's mj_collision") {
    const RobotModel& r = arm();
    std::mt19937_64 rng(3);
    int agree = 0, fcl_missed_deep = 0, hits = 0;
    const int n = 600;
    for (int t = 0; t < n; ++t) {
      const auto q = random_q(r, rng);
      const bool f = r.in_collision(q.data());
      agree += f == r.in_collision_reference(q.data());
      fcl_missed_deep += !f && r.in_collision_reference(q.data(), 1e-3);
      hits += f;
    }
    CHECK(hits > n / 10);      // the trial exercises collisions
    CHECK(hits < 9 * n / 10);  // and collision-free configurations
    // MuJoCo 2.2's box-capsule test misses some deep crossings that FCL reports, so the two
    // may differ where FCL says "collision"; a penetration MuJoCo sees, FCL must see too.
    CHECK(fcl_missed_deep == 0);
    CHECK(agree >= n * 97 / 100);
    CHECK_FALSE(r.in_collision(r.info().home.data()));
  }

  TEST_CASE("a pose the gripper alone blocks is reached by no collision-free configuration") {
    // site_pose_blocked judges a site pose with no configuration: the hand mesh, placed so
    // that the site is there, sinks into a static geom (the table, the arm's own base) deeper
    // than the IK's tolerances could lift it. The property: every configuration whose site is
    // within the tolerances of a blocked pose collides (FCL and MuJoCo's own mj_collision say
    // so). The independent check of the depth: MuJoCo's contacts of the hand with the static
    // geoms at that configuration.
    const RobotModel& r = arm();
    mjModel* m = mj_loadXML(kArm.c_str(), nullptr, nullptr, 0);
    REQUIRE(m != nullptr);
    mjData* data = mj_makeData(m);
    const int hand = mj_name2id(m, mjOBJ_GEOM, "hand_col");
    const int table = mj_name2id(m, mjOBJ_GEOM, "table_top"), base = mj_name2id(m, mjOBJ_GEOM, "base_col");
    auto mujoco_hand_depth = [&](const std::vector<double>& q) {
      mju_copy(data->qpos, m->qpos0, m->nq);
      for (int i = 0; i < r.dof(); ++i) data->qpos[i] = q[i];  // the test arm's joints are qpos 0..5
      mj_fwdPosition(m, data);
      double depth = 0;
      for (int c = 0; c < data->ncon; ++c) {
        const mjContact& con = data->contact[c];
        const int other = con.geom1 == hand ? con.geom2 : con.geom2 == hand ? con.geom1 : -1;
        if (other == table || other == base) depth = std::max(depth, -con.dist);
      }
      return depth;
    };
    const double tol_p = 1e-3, tol_r = 0.01;
    std::mt19937_64 rng(31);
    std::normal_distribution<double> nudge(0.0, 2e-4);
    int blocked = 0, colliding_not_blocked = 0, deep = 0, deep_blocked = 0, nudged = 0;
    for (int t = 0; t < 4000; ++t) {
      const auto q = random_q(r, rng);
      const Frame f = r.fk(q.data());
      const bool b = r.site_pose_blocked(f, tol_p, tol_r);
      const double depth = mujoco_hand_depth(q);
      // The hand's slack is at most 1 mm + 0.01 x 0.12 m (its bounding sphere seen from the
      // site): a contact about 3 mm deeper than that must be called blocked.
      if (depth > 5e-3) {
        ++deep;
        deep_blocked += b;
      }
      if (!b) {
        colliding_not_blocked += r.in_collision(q.data());
        continue;
      }
      ++blocked;
      CHECK(r.in_collision(q.data()));
      CHECK(r.in_collision_reference(q.data()));
      CHECK(depth > 0);
      // Configurations nearby that keep the site within the tolerances collide as well.
      for (int k = 0; k < 5; ++k) {
        std::vector<double> q2 = q;
        for (double& v : q2) v += nudge(rng);
        if (!r.within_limits(q2.data())) continue;
        const Frame f2 = r.fk(q2.data());
        if ((f2.p - f.p).norm() > tol_p || rotation_angle(f2.R, f.R) > tol_r) continue;
        ++nudged;
        CHECK(r.in_collision(q2.data()));
      }
    }
    MESSAGE(blocked << " of 4000 random poses blocked, " << colliding_not_blocked
                    << " colliding but not blocked, " << deep_blocked << " of " << deep
                    << " with the hand 5 mm into the table or base blocked, " << nudged
                    << " nudged configurations");
    CHECK(blocked > 50);  // the trial exercises the check
    CHECK(colliding_not_blocked >
          100);  // it is not in_collision: arm-table and self contacts are not its business
    CHECK(deep > 50);
    CHECK(deep_blocked == deep);
    CHECK(nudged > 100);
    // Far above the table nothing is blocked.
    Frame up;
    up.p = Vec3(0, 0, 1.5);
    CHECK_FALSE(r.site_pose_blocked(up, tol_p, tol_r));
    mj_deleteData(data);
    mj_deleteModel(m);
  }

  TEST_CASE("the reach screen: every configuration's site pose passes, far poses do not") {
    // On the test arm the wrist anchor is the origin of l5 (l6 sits 7 cm along j6's axis) and
    // the shoulder that of l2 (on j1's axis): their distance by MuJoCo's own mj_kinematics over
    // random configurations must stay inside the measured range and come near its ends.
    const RobotModel& r = arm();
    mjModel* m = mj_loadXML(kArm.c_str(), nullptr, nullptr, 0);
    REQUIRE(m != nullptr);
    mjData* data = mj_makeData(m);
    const int l2 = mj_name2id(m, mjOBJ_BODY, "l2"), l5 = mj_name2id(m, mjOBJ_BODY, "l5");
    const double lo = r.anchor_min_distance(), hi = r.anchor_max_distance();
    std::mt19937_64 rng(41);
    double seen_lo = 1e9, seen_hi = 0;
    int screened = 0;
    for (int t = 0; t < 20000; ++t) {
      const auto q = random_q(r, rng);
      for (int i = 0; i < r.dof(); ++i) data->qpos[i] = q[i];
      mj_kinematics(m, data);
      Vec3 d;
      for (int a = 0; a < 3; ++a) d[a] = data->xpos[3 * l5 + a] - data->xpos[3 * l2 + a];
      seen_lo = std::min(seen_lo, d.norm());
      seen_hi = std::max(seen_hi, d.norm());
      screened += r.site_pose_out_of_reach(r.fk(q.data()), 0.0, 0.0);
    }
    MESSAGE("anchor range " << lo << " - " << hi << " m; MuJoCo's samples " << seen_lo << " - " << seen_hi);
    CHECK(screened == 0);
    CHECK(seen_lo >= lo - 1e-9);
    CHECK(seen_hi <= hi + 1e-9);
    CHECK(seen_lo < lo + 0.02);
    CHECK(seen_hi > hi - 0.02);
    // Straight out and up the arm reaches l2 + 0.75 m (l2 to l3 0.4, l3 to l4 0.35) to l4's
    // centre; l5 is 6 cm further: the stretched distance is 0.81 m.
    CHECK(hi == doctest::Approx(0.81).epsilon(1e-3));
    // Pointing up, the site is 17 cm above the anchor (l6 7 cm above l5, the site 10 cm above
    // l6). The anchor 1 cm beyond the stretched distance is screened (the slack: 1 mm + 0.01 x
    // 0.17 m + the margin); 1 cm inside it is not.
    const double slack = 1e-3 + 0.01 * 0.17 + kAnchorMargin;
    REQUIRE(slack < 0.01);
    Frame far;
    far.p = Vec3(-0.5, 0.0, 1.05 + hi + 0.17 + 0.01);
    CHECK(r.site_pose_out_of_reach(far, 1e-3, 0.01));
    far.p.z() -= 0.02;
    CHECK_FALSE(r.site_pose_out_of_reach(far, 1e-3, 0.01));
    mj_deleteData(data);
    mj_deleteModel(m);
  }

  TEST_CASE("IK reaches FK poses of collision-free configurations") {
    const RobotModel& r = arm();
    std::mt19937_64 rng(4);
    int tried = 0, solved = 0;
    IkOptions o;
    o.max_iterations = 100;
    while (tried < 60) {
      const auto q = random_q(r, rng);
      if (r.in_collision(q.data())) continue;
      ++tried;
      const Frame target = r.fk(q.data());
      const IkResult res = solve_ik_multistart(r, target, {}, 32, tried, o);
      if (!res.success) continue;
      ++solved;
      const Frame got = r.fk(res.q.data());
      CHECK((got.p - target.p).norm() <= o.position_tolerance + 1e-12);
      CHECK(rotation_angle(got.R, target.R) <= o.orientation_tolerance + 1e-9);
      CHECK(r.within_limits(res.q.data()));
      CHECK_FALSE(r.in_collision(res.q.data()));
    }
    CHECK(solved >= tried * 9 / 10);
    // A target far outside the arm's reach fails.
    Frame far;
    far.p = Vec3(3, 0, 1);
    CHECK_FALSE(solve_ik_multistart(r, far, {}, 4, 0, o).success);
  }

  TEST_CASE("region IK ends anywhere inside the target cell") {
    const RobotModel& r = arm();
    const OrientationGrid grid(8);
    std::mt19937_64 rng(10);
    std::normal_distribution<double> noise(0.0, 0.15);
    int tried = 0, solved = 0;
    IkOptions o;
    o.max_iterations = 60;
    while (tried < 60) {
      const auto q = random_q(r, rng);
      if (r.in_collision(q.data())) continue;
      ++tried;
      const Frame f = r.fk(q.data());
      double fq[4];
      matrix_to_quat(f.R, fq);
      CellRegion c;
      c.grid = &grid;
      c.bin = grid.bin(fq);
      grid.centre(c.bin, c.centre);
      for (int a = 0; a < 3; ++a) {
        c.lo[a] = std::floor(f.p[a] / 0.05) * 0.05;
        c.hi[a] = c.lo[a] + 0.05;
      }
      auto seed = q;
      for (double& v : seed) v += noise(rng);
      const IkResult res = solve_ik_region(r, c, seed.data(), o);
      if (!res.success) continue;
      ++solved;
      const Frame g = r.fk(res.q.data());
      double gq[4];
      matrix_to_quat(g.R, gq);
      for (int a = 0; a < 3; ++a) {
        CHECK(g.p[a] >= c.lo[a]);
        CHECK(g.p[a] < c.hi[a]);
      }
      CHECK(grid.bin(gq) == c.bin);
      CHECK_FALSE(r.in_collision(res.q.data()));
    }
    CHECK(solved >= tried * 8 / 10);
  }

  TEST_CASE("orientation bins follow the documented formula") {
    for (int n : {1, 3, 8}) {
      const OrientationGrid g(n);
      CHECK(g.count() == 4 * n * n * n);
      std::mt19937_64 rng(5 + n);
      for (int t = 0; t < 3000; ++t) {
        auto q = random_quat(rng);
        const int b = g.bin(q.data());
        REQUIRE(b == reference_bin(q.data(), n));
        double neg[4], scaled[4];
        for (int i = 0; i < 4; ++i) {
          neg[i] = -q[i];
          scaled[i] = 3.5 * q[i];
        }
        CHECK(g.bin(neg) == b);
        CHECK(g.bin(scaled) == b);
        double c[4];
        g.centre(b, c);
        const double dot = std::fabs(c[0] * q[0] + c[1] * q[1] + c[2] * q[2] + c[3] * q[3]);
        CHECK(2 * std::acos(std::min(1.0, dot)) <= g.max_bin_radius() + 1e-9);
      }
      for (int b = 0; b < g.count(); ++b) {
        double c[4];
        g.centre(b, c);
        REQUIRE(g.bin(c) == b);
        for (int nb : g.neighbours(b)) {
          const auto& back = g.neighbours(nb);
          REQUIRE(std::find(back.begin(), back.end(), b) != back.end());
        }
      }
    }
    CHECK(OrientationGrid(8).max_bin_radius() * 180 / kPi == doctest::Approx(19.4).epsilon(0.01));
    CHECK(error_of([] { OrientationGrid g(0); }).find("steps per axis") != std::string::npos);
  }

  TEST_CASE("map queries match a slow reference and reject bad poses") {
    const ReachMap& map = small_map();
    const MapHeader& h = map.header();
    CHECK(h.dims[0] == 5);
    CHECK(h.dims[1] == 6);
    CHECK(h.dims[2] == 3);
    std::size_t reached = 0;
    for (auto v : map.cells()) reached += v > 0;
    CHECK(reached > map.size() / 10);
    std::mt19937_64 rng(6);
    const int n = 5000;
    std::vector<double> pos(3 * n), quat(4 * n);
    for (int i = 0; i < n; ++i) {
      for (int a = 0; a < 3; ++a) {
        // A margin outside the box so that out-of-grid poses are tested too.
        pos[3 * i + a] = std::uniform_real_distribution<double>(
            h.origin[a] - 0.05, h.origin[a] + h.dims[a] * h.resolution + 0.05)(rng);
      }
      const auto q = random_quat(rng);
      std::copy(q.begin(), q.end(), quat.begin() + 4 * i);
    }
    std::vector<std::uint8_t> ok(n);
    std::vector<float> score(n);
    map.query(pos.data(), quat.data(), n, ok.data(), score.data());
    int outside = 0;
    for (int i = 0; i < n; ++i) {
      // Reference: explicit voxel indices and the formula bin.
      int v[3];
      bool in = true;
      for (int a = 0; a < 3; ++a) {
        const double x = (pos[3 * i + a] - h.origin[a]) / h.resolution;
        v[a] = static_cast<int>(std::floor(x));
        in = in && v[a] >= 0 && v[a] < h.dims[a];
      }
      std::uint8_t value = 0;
      if (in) {
        const std::size_t voxel = (std::size_t(v[0]) * h.dims[1] + v[1]) * h.dims[2] + v[2];
        value = map.cells()[voxel * map.grid().count() + reference_bin(&quat[4 * i], h.orientation_n)];
      } else {
        ++outside;
      }
      REQUIRE(ok[i] == ((value & kScoreMask) > 0));
      REQUIRE(score[i] == doctest::Approx((value & kScoreMask) / 127.0));
    }
    CHECK(outside > 0);
    // min_score demands a higher score; the centre rule needs the centre bit.
    std::vector<std::uint8_t> strict(n), centre(n);
    map.query(pos.data(), quat.data(), n, strict.data(), nullptr, 100);
    for (int i = 0; i < n; ++i) REQUIRE(strict[i] == (score[i] * 127 >= 99.5f));
    map.query(pos.data(), quat.data(), n, centre.data(), nullptr, 1, CellRule::centre);
    int centre_only = 0, any_only = 0;
    for (int i = 0; i < n; ++i) {
      REQUIRE((!centre[i] || ok[i]));  // a reachable centre makes the cell reachable
      centre_only += centre[i];
      any_only += ok[i] && !centre[i];
    }
    CHECK(centre_only > 0);
    CHECK(any_only > 0);
    // Bad poses name the pose.
    pos[3 * 7 + 1] = std::nan("");
    CHECK(error_of([&] {
            map.query(pos.data(), quat.data(), n, ok.data(), nullptr);
          }).find("pose 7 is not finite") != std::string::npos);
    pos[3 * 7 + 1] = 0;
    for (int a = 0; a < 4; ++a) quat[4 * 9 + a] = 0;
    CHECK(error_of([&] {
            map.query(pos.data(), quat.data(), n, ok.data(), nullptr);
          }).find("pose 9 has a zero quaternion") != std::string::npos);
    CHECK(error_of([&] {
            map.query_interpolated(pos.data(), quat.data(), n, ok.data(), nullptr);
          }).find("pose 9") != std::string::npos);
  }

  TEST_CASE("interpolated queries reproduce the cells at their centres") {
    const ReachMap& map = small_map();
    std::mt19937_64 rng(7);
    const int n = 2000;
    std::vector<double> pos(3 * n), quat(4 * n);
    std::vector<std::uint8_t> expected(n);
    for (int i = 0; i < n; ++i) {
      const auto cell = static_cast<std::int64_t>(rng() % map.size());
      map.cell_centre(cell, &pos[3 * i], &quat[4 * i]);
      expected[i] = (map.cells()[cell] & kCentreBit) != 0;
    }
    std::vector<std::uint8_t> ok(n);
    std::vector<float> score(n);
    map.query_interpolated(pos.data(), quat.data(), n, ok.data(), score.data());
    for (int i = 0; i < n; ++i) {
      REQUIRE(ok[i] == expected[i]);
      REQUIRE(score[i] == doctest::Approx(expected[i]).epsilon(1e-6));
    }
  }

  TEST_CASE("the centre bits agree with careful IK at cell centres") {
    const RobotModel& r = arm();
    const ReachMap& map = small_map();
    std::mt19937_64 rng(8);
    const int n = 300;
    std::vector<double> pos(3 * n), quat(4 * n);
    std::vector<std::int64_t> cells(n);
    for (int i = 0; i < n; ++i) {
      cells[i] = static_cast<std::int64_t>(rng() % map.size());
      map.cell_centre(cells[i], &pos[3 * i], &quat[4 * i]);
    }
    std::vector<std::uint8_t> truth(n);
    IkOptions o;
    o.max_iterations = 100;
    ground_truth(r, pos.data(), quat.data(), n, 32, 3, o, truth.data());
    int agree = 0, truth_reachable = 0;
    int missed_any = 0;
    for (int i = 0; i < n; ++i) {
      const std::uint8_t v = map.cells()[cells[i]];
      agree += truth[i] == ((v & kCentreBit) != 0);
      missed_any += truth[i] && (v & kScoreMask) == 0;  // a reachable centre, cell unreached
      truth_reachable += truth[i];
    }
    CHECK(truth_reachable > n / 10);
    CHECK(agree >= n * 95 / 100);
    CHECK(missed_any <= n / 50);
  }

  TEST_CASE("FK samples of collision-free configurations land in reachable cells") {
    // The "any" rule: a cell is reachable when some pose in it is.
    const RobotModel& r = arm();
    const ReachMap& map = small_map();
    std::mt19937_64 rng(8);
    int inside = 0, found = 0;
    while (inside < 400) {
      const auto q = random_q(r, rng);
      if (r.in_collision(q.data())) continue;
      const Frame f = r.fk(q.data());
      double qq[4];
      matrix_to_quat(f.R, qq);
      const std::int64_t c = map.cell_of(f.p.data(), qq);
      if (c < 0) continue;
      ++inside;
      found += map.cells()[c] > 0;
    }
    CHECK(found >= inside * 97 / 100);
  }

  TEST_CASE("builds are deterministic for a seed, whatever the thread count") {
    BuildOptions o = small_build();
    o.threads = 2;
    o.fk_samples = 30000;
    const ReachMap a = build_map(arm(), o);
    o.threads = 1;
    const ReachMap b = build_map(arm(), o);
    CHECK(a.cells() == b.cells());
    o.seed = 12;
    const ReachMap c = build_map(arm(), o);
    CHECK(a.cells() != c.cells());
    o.bounds[3] = o.bounds[0];
    CHECK(error_of([&] { build_map(arm(), o); }).find("lo < hi") != std::string::npos);
  }

  TEST_CASE("map files round-trip and bad files are clear errors") {
    const ReachMap& map = small_map();
    const std::string path = temp_path("map.kpreach");
    map.save(path);
    const ReachMap back = ReachMap::load(path);
    CHECK(back.cells() == map.cells());
    CHECK(back.header().robot == "TestArm");
    CHECK(back.header().joints == map.header().joints);
    CHECK(back.header().dims == map.header().dims);
    CHECK(back.header().base_pose == map.header().base_pose);
    CHECK(back.header().seed == map.header().seed);
    CHECK(back.seeds().q == map.seeds().q);
    CHECK(back.seeds().lower == map.seeds().lower);
    const std::vector<char> bytes = read_all(path);
    // The trailer is the CRC-32 of everything before it.
    std::uint32_t stored;
    std::memcpy(&stored, bytes.data() + bytes.size() - 4, 4);
    CHECK(stored == keypose::crc32(bytes.data(), bytes.size() - 4));

    const std::string bad = temp_path("bad.kpreach");
    auto expect = [&](std::vector<char> b, const std::string& what) {
      write_all(bad, b);
      const std::string e = error_of([&] { ReachMap::load(bad); });
      CHECK_MESSAGE(e.find(what) != std::string::npos, e);
    };
    expect(std::vector<char>(bytes.begin(), bytes.begin() + bytes.size() / 2), "truncated");
    expect(std::vector<char>(bytes.begin(), bytes.begin() + 10), "truncated");
    auto flipped = bytes;
    flipped[bytes.size() / 2] ^= 0x40;
    expect(flipped, "checksum");
    auto magic = bytes;
    magic[0] = 'X';
    expect(magic, "wrong magic");
    auto version = bytes;
    version[8] = 1;
    expect(version, "format version 1");
    auto seed_cut = bytes;  // one seed value short: the size no longer matches the cells
    seed_cut.erase(seed_cut.end() - 6, seed_cut.end() - 4);
    expect(seed_cut, "truncated");
    auto extra = bytes;
    extra.push_back(0);
    expect(extra, "unexpected bytes");
    CHECK(error_of([&] { ReachMap::load(temp_path("missing.kpreach")); }).find("no such file") !=
          std::string::npos);
    std::remove(bad.c_str());
    std::remove(path.c_str());
  }

  TEST_CASE("every reached cell stores a configuration that reaches it") {
    const RobotModel& r = arm();
    const ReachMap& map = small_map();
    std::vector<double> q(r.dof());
    std::int64_t reached = 0, inside = 0;
    for (std::int64_t c = 0; c < static_cast<std::int64_t>(map.size()); ++c) {
      const bool has = map.cell_seed(c, q.data());
      CHECK(has == (map.cells()[c] != 0));
      if (!has) continue;
      ++reached;
      // 16-bit quantisation moves the site by well under a millimetre: still in its cell unless
      // the build's pose was right at the cell's border.
      const Frame f = r.fk(q.data());
      double qq[4];
      matrix_to_quat(f.R, qq);
      inside += map.cell_of(f.p.data(), qq) == c;
    }
    CHECK(reached > 100);
    CHECK(inside >= reached * 95 / 100);
  }

  TEST_CASE("exact queries agree with the careful multi-start IK") {
    // The reference: ground_truth (64 random restarts, no map). Poses: FK of collision-free
    // configurations moved by a few centimetres and degrees (reachable or just not: the
    // boundary, where a cell holds both answers) and far poses.
    const RobotModel& r = arm();
    const ReachMap& map = small_map();
    std::mt19937_64 rng(21);
    std::normal_distribution<double> shift(0.0, 0.15), turn(0.0, 1.0);
    std::vector<double> pos, quat;
    while (pos.size() < 3 * 300) {
      const auto q = random_q(r, rng);
      if (r.in_collision(q.data())) continue;
      Frame f = r.fk(q.data());
      f.p += Vec3(shift(rng), shift(rng), shift(rng));
      f.R = f.R * Eigen::AngleAxisd(turn(rng), Vec3::UnitZ()).toRotationMatrix() *
            Eigen::AngleAxisd(turn(rng), Vec3::UnitX()).toRotationMatrix();
      double qq[4];
      matrix_to_quat(f.R, qq);
      if (map.cell_of(f.p.data(), qq) < 0) continue;  // outside the map: both say no
      pos.insert(pos.end(), f.p.data(), f.p.data() + 3);
      quat.insert(quat.end(), qq, qq + 4);
    }
    const std::size_t n = pos.size() / 3;
    std::vector<std::uint8_t> truth(n), exact(n), any(n);
    ground_truth(r, pos.data(), quat.data(), n, 64, 5, IkOptions{}, truth.data());
    map.query_exact(r, pos.data(), quat.data(), n, exact.data(), nullptr);
    map.query(pos.data(), quat.data(), n, any.data(), nullptr);
    int agree = 0, agree_any = 0, positives = 0;
    for (std::size_t i = 0; i < n; ++i) {
      agree += exact[i] == truth[i];
      agree_any += any[i] == truth[i];
      positives += truth[i];
    }
    MESSAGE("exact agrees on " << agree << ", any on " << agree_any << " of " << n << " (" << positives
                               << " reachable)");
    CHECK(positives > static_cast<int>(n) / 5);
    CHECK(positives < static_cast<int>(n) * 4 / 5);
    CHECK(agree >= static_cast<int>(n) * 97 / 100);
    CHECK(agree > agree_any);
    // Threads do not change the answers.
    ExactOptions two;
    two.threads = 2;
    std::vector<std::uint8_t> exact2(n);
    map.query_exact(r, pos.data(), quat.data(), n, exact2.data(), nullptr, two);
    CHECK(exact2 == exact);
    // Giving up after colliding seeds can only turn answers into "no": with no limit, every
    // default positive stays positive.
    ExactOptions unlimited;
    unlimited.colliding_seeds = 0;
    std::vector<std::uint8_t> exact_all(n);
    map.query_exact(r, pos.data(), quat.data(), n, exact_all.data(), nullptr, unlimited);
    int gained = 0;
    for (std::size_t i = 0; i < n; ++i) {
      CHECK((exact[i] == 0 || exact_all[i] == 1));
      gained += exact_all[i] > exact[i];
    }
    MESSAGE("with no limit on colliding seeds " << gained << " more reachable");
    // The screens only skip IK that could not succeed: the same answers without them.
    ExactOptions no_check;
    no_check.blocked_check = false;
    no_check.reach_check = false;
    std::vector<std::uint8_t> exact_unchecked(n);
    map.query_exact(r, pos.data(), quat.data(), n, exact_unchecked.data(), nullptr, no_check);
    CHECK(exact_unchecked == exact);
    // A map without configurations, or another arm, is a clear error.
    const ReachMap bare(map.header(), map.cells());
    CHECK(error_of([&] {
            bare.query_exact(r, pos.data(), quat.data(), 1, exact.data(), nullptr);
          }).find("no cell configurations") != std::string::npos);
  }

  TEST_CASE("ground truth accepts reachable poses and rejects unreachable ones") {
    const RobotModel& r = arm();
    std::mt19937_64 rng(9);
    std::vector<double> pos, quat;
    while (pos.size() < 3 * 40) {
      const auto q = random_q(r, rng);
      if (r.in_collision(q.data())) continue;
      const Frame f = r.fk(q.data());
      double qq[4];
      matrix_to_quat(f.R, qq);
      pos.insert(pos.end(), f.p.data(), f.p.data() + 3);
      quat.insert(quat.end(), qq, qq + 4);
    }
    // Ten poses out of reach.
    for (int i = 0; i < 10; ++i) {
      pos.insert(pos.end(), {2.0 + i, 0.0, 1.0});
      quat.insert(quat.end(), {0.0, 0.0, 0.0, 1.0});
    }
    const std::size_t n = pos.size() / 3;
    std::vector<std::uint8_t> ok(n);
    IkOptions o;
    o.max_iterations = 100;
    ground_truth(r, pos.data(), quat.data(), n, 32, 1, o, ok.data());
    int reachable = 0;
    for (std::size_t i = 0; i < 40; ++i) reachable += ok[i];
    CHECK(reachable >= 36);
    for (std::size_t i = 40; i < n; ++i) CHECK(ok[i] == 0);
    pos[4] = std::numeric_limits<double>::infinity();
    CHECK(error_of([&] { ground_truth(r, pos.data(), quat.data(), n, 2, 1, o, ok.data()); }).find("pose 1") !=
          std::string::npos);
  }
}
