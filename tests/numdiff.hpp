// tests/numdiff.hpp: central finite differences and seeded random draws for the tests.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <random>

#include <Eigen/Core>
#include <ceres/jet.h>

#include <insta_dm/tensor.hpp>

namespace insta_dm::test {

/// Central difference of f: R^n -> R^m at x, step h (double precision; error O(h^2)).
template <class F>
Eigen::MatrixXd numeric_jacobian(F&& f, const Eigen::VectorXd& x, double h = 1e-6) {
  const Eigen::VectorXd f0 = f(x);
  Eigen::MatrixXd J(f0.size(), x.size());
  for (Eigen::Index k = 0; k < x.size(); ++k) {
    Eigen::VectorXd xp = x, xm = x;
    xp(k) += h;
    xm(k) -= h;
    J.col(k) = (f(xp) - f(xm)) / (2 * h);
  }
  return J;
}

/// Relative error |a - b| / max(1, |b|) in the max norm.
inline double relative_error(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return (a - b).cwiseAbs().maxCoeff() / std::max(1.0, b.cwiseAbs().maxCoeff());
}

/// Seeded generator: every test draws from a fixed seed so failures reproduce.
struct Rng {
  explicit Rng(std::uint64_t seed) : engine(seed) {}
  double uniform(double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(engine); }
  template <int N>
  Eigen::Matrix<double, N, 1> vector(double lo, double hi) {
    Eigen::Matrix<double, N, 1> v;
    for (int i = 0; i < N; ++i) v(i) = uniform(lo, hi);
    return v;
  }
  std::mt19937_64 engine;
};

/// A tensor of independent uniform draws in [lo, hi) from a fixed seed.
template <class T, int N = 4>
Tensor<T, N> random_tensor(const std::array<Index, N>& shape, std::uint64_t seed, double lo, double hi) {
  Tensor<T, N> t(shape);
  Rng rng(seed);
  for (auto& v : t.storage()) v = T(rng.uniform(lo, hi));
  return t;
}

/// Central difference of the scalar f() in the entry x (restored afterwards).
template <class F>
double central(double& x, F&& f, double h = 1e-6) {
  const double x0 = x;
  x = x0 + h;
  const double lp = f();
  x = x0 - h;
  const double lm = f();
  x = x0;
  return (lp - lm) / (2 * h);
}

/// A (B, 1, H, W) depth in [2, 6) whose neighbour differences are all at least 0.02 away from 0
/// (the kink of |.| in L_s's reference form), so that finite differences see a smooth function.
inline Tensor<double, 4> kinkless_depth(Index B, Index H, Index W, std::uint64_t seed) {
  Rng rng(seed);
  Tensor<double, 4> D({B, 1, H, W});
  for (bool ok = false; !ok;) {
    for (auto& v : D.storage()) v = rng.uniform(2, 6);
    ok = true;
    for (Index k = 0; k < B; ++k)
      for (Index y = 0; y < H; ++y)
        for (Index x = 0; x < W; ++x) {
          if (x > 0 && std::abs(D(k, 0, y, x) - D(k, 0, y, x - 1)) < 0.02) ok = false;
          if (y > 0 && std::abs(D(k, 0, y, x) - D(k, 0, y - 1, x)) < 0.02) ok = false;
        }
  }
  return D;
}

/// Seeds Jet inputs: x(i) gets derivative e_{offset + i}.
template <int N, int M>
Eigen::Matrix<ceres::Jet<double, N>, M, 1> make_jets(const Eigen::Matrix<double, M, 1>& x, int offset = 0) {
  Eigen::Matrix<ceres::Jet<double, N>, M, 1> j;
  for (int i = 0; i < M; ++i) j(i) = ceres::Jet<double, N>(x(i), offset + i);
  return j;
}

/// The derivative part of a Jet vector as a matrix (rows = outputs).
template <int N, int M>
Eigen::Matrix<double, M, N> jet_jacobian(const Eigen::Matrix<ceres::Jet<double, N>, M, 1>& y) {
  Eigen::Matrix<double, M, N> J;
  for (int i = 0; i < M; ++i) J.row(i) = y(i).v.transpose();
  return J;
}

template <int N, int M>
Eigen::Matrix<double, M, 1> jet_values(const Eigen::Matrix<ceres::Jet<double, N>, M, 1>& y) {
  Eigen::Matrix<double, M, 1> v;
  for (int i = 0; i < M; ++i) v(i) = y(i).a;
  return v;
}

}  // namespace insta_dm::test
