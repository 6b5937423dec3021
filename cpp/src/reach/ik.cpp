// Damped-least-squares inverse kinematics to the site pose, single and multi-start.
#include "keypose/reach.hpp"
#include "../rng.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>

namespace keypose::reach {

namespace {

//! Rotation vector (axis * angle, rad) of R.
Vec3 log_rotation(const Mat3& R) {
  const Eigen::AngleAxisd aa(R);
  double angle = aa.angle();
  Vec3 axis = aa.axis();
  if (angle > 3.14159265358979323846) {
    angle = 2 * 3.14159265358979323846 - angle;
    axis = -axis;
  }
  return axis * angle;
}

//! The damped-least-squares update both solvers share: stall detection on a combined error
//! (m, with 0.2 m per rad) that no longer shrinks, then one step along the 6-D error, its
//! largest joint change capped at max_step, clamped to the joint limits.
class DampedStep {
 public:
  DampedStep(const RobotModel& robot, const IkOptions& o)
      : J(6, robot.dof()),
        lo_(robot.lower()),
        hi_(robot.upper()),
        o_(o),
        lambda2_(o.damping * o.damping),
        dq_(robot.dof()) {}

  //! q clamped to the joint limits.
  void clamp(std::vector<double>& q) const {
    for (std::size_t i = 0; i < q.size(); ++i) q[i] = std::min(hi_[i], std::max(lo_[i], q[i]));
  }

  //! False when the error has stalled at iteration it; otherwise moves q one step along e,
  //! with the Jacobian in J.
  bool step(const Eigen::Matrix<double, 6, 1>& e, int it, std::vector<double>& q) {
    const double err = e.head<3>().norm() + 0.2 * e.tail<3>().norm();
    if (o_.stall_ratio > 0 && it >= 4 && err > o_.stall_ratio * before_last_) return false;
    before_last_ = last_;
    last_ = err;
    // A = J J^T + lambda^2 I is symmetric positive definite: Cholesky, no pivoting. Formed
    // with fixed-size loops (J has a run-time column count, which sends Eigen's product and
    // LDLT down their generic paths).
    Eigen::Matrix<double, 6, 6> A;
    const int n = static_cast<int>(J.cols());
    for (int r = 0; r < 6; ++r) {
      for (int c = 0; c <= r; ++c) {
        double sum = 0.0;
        for (int i = 0; i < n; ++i) sum += J(r, i) * J(c, i);
        A(r, c) = A(c, r) = sum;
      }
      A(r, r) += lambda2_;
    }
    const Eigen::Matrix<double, 6, 1> y = A.llt().solve(e);
    for (int i = 0; i < n; ++i) dq_[i] = J.col(i).dot(y);
    const double step = dq_.cwiseAbs().maxCoeff();
    if (step > o_.max_step) dq_ *= o_.max_step / step;
    for (std::size_t i = 0; i < q.size(); ++i) q[i] += dq_[i];
    clamp(q);
    return true;
  }

  // Fixed-capacity matrices: no heap allocation inside the loop.
  Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, 16> J;

 private:
  const std::vector<double>& lo_;
  const std::vector<double>& hi_;
  const IkOptions& o_;
  const double lambda2_;
  Eigen::Matrix<double, Eigen::Dynamic, 1, 0, 16, 1> dq_;
  double before_last_ = 1e300, last_ = 1e300;
};

}  // namespace

IkResult solve_ik(const RobotModel& robot, const Frame& target, const double* seed, const IkOptions& o) {
  DampedStep stepper(robot, o);
  IkResult r;
  r.q.assign(seed, seed + robot.dof());
  stepper.clamp(r.q);
  Eigen::Matrix<double, 6, 1> e;
  for (int it = 0; it <= o.max_iterations; ++it) {
    const Frame f = robot.fk_jacobian(r.q.data(), stepper.J);
    e.head<3>() = target.p - f.p;
    e.tail<3>() = log_rotation(target.R * f.R.transpose());
    r.position_error = e.head<3>().norm();
    r.orientation_error = e.tail<3>().norm();
    r.iterations = it;
    if (r.position_error <= o.position_tolerance && r.orientation_error <= o.orientation_tolerance) {
      r.success = !o.check_collision || !robot.in_collision(r.q.data());
      return r;
    }
    if (it == o.max_iterations || !stepper.step(e, it, r.q)) break;
  }
  r.success = false;
  return r;
}

namespace {

bool in_region(const CellRegion& c, const Vec3& p, const double* q) {
  for (int a = 0; a < 3; ++a) {
    if (!(p[a] >= c.lo[a] && p[a] < c.hi[a])) return false;
  }
  return c.grid->bin(q) == c.bin;
}

}  // namespace

IkResult solve_ik_region(const RobotModel& robot, const CellRegion& c, const double* seed, const IkOptions& o,
                         double margin) {
  if (!c.grid) throw ReachError("solve_ik_region: the region has no orientation grid");
  DampedStep stepper(robot, o);
  IkResult r;
  r.q.assign(seed, seed + robot.dof());
  stepper.clamp(r.q);
  Eigen::Matrix<double, 6, 1> e;
  const Vec3 shrink = margin * (c.hi - c.lo);
  const Vec3 box_lo = c.lo + shrink, box_hi = c.hi - shrink;
  const Eigen::Quaterniond centre(c.centre[3], c.centre[0], c.centre[1], c.centre[2]);
  for (int it = 0; it <= o.max_iterations; ++it) {
    const Frame f = robot.fk_jacobian(r.q.data(), stepper.J);
    Eigen::Quaterniond now(f.R);
    if (now.dot(centre) < 0) now.coeffs() *= -1;
    const double xyzw[4] = {now.x(), now.y(), now.z(), now.w()};
    r.iterations = it;
    if (in_region(c, f.p, xyzw)) {
      r.position_error = r.orientation_error = 0;
      r.success = !o.check_collision || !robot.in_collision(r.q.data());
      return r;
    }
    if (it == o.max_iterations) break;
    e.head<3>() = f.p.cwiseMax(box_lo).cwiseMin(box_hi) - f.p;
    Eigen::Quaterniond aim = now;
    if (c.grid->bin(xyzw) != c.bin) {
      // The smallest step along the great circle to the centre that enters the bin.
      double inside = 1.0, outside = 0.0;
      for (int k = 0; k < 6; ++k) {
        const double mid = 0.5 * (inside + outside);
        const Eigen::Quaterniond s = now.slerp(mid, centre);
        const double sq[4] = {s.x(), s.y(), s.z(), s.w()};
        (c.grid->bin(sq) == c.bin ? inside : outside) = mid;
      }
      aim = now.slerp(std::min(1.0, inside + margin), centre);
    }
    e.tail<3>() = log_rotation(aim.toRotationMatrix() * f.R.transpose());
    r.position_error = e.head<3>().norm();
    r.orientation_error = e.tail<3>().norm();
    if (!stepper.step(e, it, r.q)) break;
  }
  r.success = false;
  return r;
}

IkResult solve_ik_multistart(const RobotModel& robot, const Frame& target,
                             const std::vector<std::vector<double>>& seeds, int restarts,
                             std::uint64_t rng_seed, const IkOptions& options) {
  IkResult best;
  bool have = false;
  auto consider = [&](IkResult r) {
    if (!have || r.success ||
        r.position_error + 0.1 * r.orientation_error < best.position_error + 0.1 * best.orientation_error) {
      best = std::move(r);
      have = true;
    }
  };
  for (const auto& s : seeds) {
    if (static_cast<int>(s.size()) != robot.dof()) {
      throw ReachError("IK seed has " + std::to_string(s.size()) + " values, the robot has " +
                       std::to_string(robot.dof()) + " joints");
    }
    consider(solve_ik(robot, target, s.data(), options));
    if (best.success) return best;
  }
  keypose::detail::Rng rng(rng_seed, 0x1c);
  std::vector<double> q(robot.dof());
  for (int k = 0; k < restarts; ++k) {
    for (int i = 0; i < robot.dof(); ++i) q[i] = rng.uniform(robot.lower()[i], robot.upper()[i]);
    consider(solve_ik(robot, target, q.data(), options));
    if (best.success) return best;
  }
  if (!have) best.q.assign(robot.dof(), 0.0);
  return best;
}

void solve_ik_batch(const RobotModel& robot, const double* pos, const double* quat, std::size_t n,
                    const double* seeds, int restarts, std::uint64_t seed, const IkOptions& options,
                    std::uint8_t* success, double* q) {
  if (restarts < 0) throw ReachError("IK restarts must be >= 0, got " + std::to_string(restarts));
  check_poses(pos, quat, n);
  const int dof = robot.dof();
  for (std::size_t i = 0; i < n; ++i) {
    const Frame target = pose_frame(pos + 3 * i, quat + 4 * i);
    std::vector<std::vector<double>> starts;
    if (seeds) starts.emplace_back(seeds + i * dof, seeds + (i + 1) * dof);
    const IkResult r = solve_ik_multistart(robot, target, starts, restarts, pose_rng_seed(seed, i), options);
    success[i] = r.success ? 1 : 0;
    std::copy(r.q.begin(), r.q.end(), q + i * dof);
  }
}

}  // namespace keypose::reach
