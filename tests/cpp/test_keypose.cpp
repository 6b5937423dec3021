#include <doctest/doctest.h>

#include "keypose/keypose.hpp"

#include <Eigen/Geometry>

#include <cmath>
#include <random>

using namespace keypose;

TEST_SUITE("keypose") {
  TEST_CASE("6-D rotation round-trips random rotations") {
    std::mt19937 rng(3);
    std::normal_distribution<double> g(0.0, 1.0);
    for (int trial = 0; trial < 200; ++trial) {
      Eigen::Vector4d q(g(rng), g(rng), g(rng), g(rng));
      q.normalize();
      if (q[3] < 0) q = -q;
      const Eigen::Matrix3d r = quat_to_matrix(q);
      CHECK((r.transpose() * r - Eigen::Matrix3d::Identity()).norm() < 1e-12);
      CHECK(r.determinant() == doctest::Approx(1.0));
      const Eigen::Matrix<double, 6, 1> r6 = matrix_to_r6d(r);
      CHECK((r6d_to_matrix(r6) - r).norm() < 1e-12);
      CHECK((matrix_to_quat(r6d_to_matrix(r6)) - q).norm() < 1e-10);
    }
  }

  TEST_CASE("the 6-D rotation is the first two columns; Gram-Schmidt fixes a skewed input") {
    const Eigen::Matrix3d rz = Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    const Eigen::Matrix<double, 6, 1> r6 = matrix_to_r6d(rz);
    CHECK(r6[0] == doctest::Approx(std::cos(0.3)));
    CHECK(r6[1] == doctest::Approx(std::sin(0.3)));
    CHECK(r6[3] == doctest::Approx(-std::sin(0.3)));
    Eigen::Matrix<double, 6, 1> skewed;
    skewed << 2, 0, 0, 1, 3, 0;  // x scaled, y leaning on x
    CHECK((r6d_to_matrix(skewed) - Eigen::Matrix3d::Identity()).norm() < 1e-12);
  }

  TEST_CASE("keyposes, stages and neighbours follow the event frames") {
    const int n = 10;
    Eigen::Matrix<double, Eigen::Dynamic, 3, Eigen::RowMajor> positions(n, 3);
    GripperQpos qpos(n, 2);
    QuatMatrix quats(n, 4);
    for (int t = 0; t < n; ++t) {
      positions.row(t).setConstant(t);
      qpos.row(t) << 0.001 * t, -0.001 * t;
      quats.row(t) << 0, 0, std::sin(0.05 * t), std::cos(0.05 * t);  // yaw of 0.1 t rad
    }
    const Keyposes k = extract_keyposes({2, 6}, positions, quats, qpos, RowMatrix(n, 0));
    CHECK(k.poses.rows() == 2);
    CHECK(k.poses(1, 0) == 6);
    CHECK(k.poses(1, 3) == doctest::Approx(std::cos(0.6)));  // first column of the rotation
    CHECK(k.poses(1, 4) == doctest::Approx(std::sin(0.6)));
    CHECK(k.poses(1, 9) == doctest::Approx(0.006));
    CHECK(k.quats(1, 3) == doctest::Approx(std::cos(0.3)));
    const std::vector<int> expected_stage = {0, 0, 1, 1, 1, 1, 1, 1, 1, 1};
    CHECK(k.stage == expected_stage);
    const KeyposeMatrix next = neighbour_keyposes(k, false), prev = neighbour_keyposes(k, true);
    CHECK(next(0, 0) == 2);
    CHECK(prev(0, 0) == 0);  // frame 0's pose before the first keypose
    CHECK(next(2, 0) == 6);
    CHECK(prev(2, 0) == 2);
    CHECK(next(9, 0) == 6);  // after the last keypose it stays the target
    CHECK_THROWS_AS(extract_keyposes({6, 2}, positions, quats, qpos, RowMatrix(n, 0)), std::invalid_argument);
  }

  TEST_CASE("normalisation maps to [-1, 1] and guards constant channels") {
    KeyposeMatrix k(3, kKeyposeDim);
    k.setZero();
    k.col(0) << 0.0, 0.5, 1.0;
    k.col(1) << 2.0, 2.0, 2.0;  // constant
    const MinMax norm = fit_normaliser(k);
    const KeyposeMatrix x = normalise(norm, k);
    CHECK(x(0, 0) == doctest::Approx(-1.0));
    CHECK(x(1, 0) == doctest::Approx(0.0));
    CHECK(x(2, 0) == doctest::Approx(1.0));
    CHECK(x(0, 1) == doctest::Approx(0.0));
    CHECK((denormalise(norm, x) - k).norm() < 1e-12);
  }
}
