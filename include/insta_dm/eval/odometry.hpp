// insta_dm/eval/odometry.hpp: visual-odometry metrics for the Ego-PoseNet (paper §4.5, the ATE
// table): KITTI odometry pose files, trajectories from relative pose vectors and back, snippet ATE
// as SfMLearner defines it, full-trajectory ATE after Umeyama alignment (as evo_ape), RPE per frame
// pair (as evo_rpe) and over distance windows (the KITTI odometry devkit). Every choice is an
// option whose value the result repeats. Conventions: docs/conventions.md, "Poses" and
// "Trajectories and odometry metrics".
//
// A trajectory is a list of camera-to-world motions T_i = T_{w <- c_i} (X_w = R_i X_i + t_i), the
// rows of a KITTI pose file; camera i's centre is t_i. Relative pose vectors are our 6-vectors
// P_{i->i+1} = T_{i+1}^{-1} T_i, what Ego-PoseNet(I_i, I_{i+1}) regresses (examples/train/nets.hpp).
//
// Snippet ATE (Zhou et al., SfMLearner, kitti_eval/pose_evaluation_utils.py compute_ate, used by
// the paper's table with 3-frame snippets and by SfMLearner with 5): for every window of n
// consecutive frames, both snippets are expressed in their first frame (camera k's centre in
// camera 0: the translation of T_0^{-1} T_k), the prediction is scaled by the least-squares
//   s = sum_k g_k . p_k / sum_k p_k . p_k,
// and the error is sqrt(sum_k ||s p_k - g_k||^2) / n (SfMLearner divides the root of the sum by n,
// not the sum: SnippetErrorNorm::sfmlearner; SnippetErrorNorm::rmse takes sqrt(sum / n)). The
// result is the mean and the (population, numpy) standard deviation over the snippets.
//
// Full-trajectory ATE (evo_ape, translation part): the predicted centres aligned to the ground
// truth by Umeyama's least-squares similarity (Umeyama 1991, eq. 40-42) in SE(3) (evo_ape -a) or
// Sim(3) (-as), or only its scale (-s), or not at all; errors ||g_i - (s R p_i + t)||; RMSE, mean,
// median, std, min, max.
//
// RPE (evo_rpe): E = (G_i^{-1} G_j)^{-1} (P_i^{-1} P_j) for pairs (i, j = i + delta), translation
// ||t(E)|| and rotation angle(E); over distance windows (KITTI devkit, evaluate_odometry.cpp): from
// every step-th frame, the first frame whose ground-truth path length exceeds each window length,
// errors divided by the length (t_err in %, r_err in deg / 100 m). RPE ignores a rigid alignment;
// only the alignment's scale acts on it.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <numeric>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/LU>
#include <Eigen/SVD>

#include "../detail/check.hpp"
#include "../io/kitti_vis.hpp"
#include "../se3.hpp"

namespace insta_dm::eval {

using Pose = RigidMotion<double>;  ///< camera-to-world T_{w <- c}
using Trajectory = std::vector<Pose>;
using Vector3d = Eigen::Vector3d;
using PoseVector = Vector6<double>;

/// read_trajectory refuses a rotation block R with max |R^T R - I| above this (a 3x4 that is not a
/// pose). Files printed with 6 significant digits (KITTI's) are orthonormal to ~1e-6, with 4
/// decimals to ~1e-4.
constexpr double kRotationTolerance = 1e-3;
/// umeyama refuses point sets whose cross-covariance has its second singular value below this times
/// the first: collinear (or coincident) points, about whose line the rotation is undetermined.
constexpr double kCollinearEpsilon = 1e-10;
constexpr double kPi = 3.14159265358979323846;

// ------------------------------------------------------------------------------------------------
// Files

/// Reads a KITTI odometry pose file (one pose a line, the 12 numbers of the row-major 3x4
/// camera-to-world [R | t]; the parser of insta_dm/io/kitti_vis.hpp). io::FormatError naming the
/// file and the line for a wrong count, a non-number, a non-finite value, a rotation block that is
/// not orthonormal (kRotationTolerance), or a file without poses.
inline Trajectory read_trajectory(const std::string& path) {
  const std::vector<io::Matrix34d> M = io::read_poses(path);
  if (M.empty()) throw io::FormatError("'" + path + "': holds no pose (expected lines of 12 numbers)");
  // The line of each pose, the same rule as read_poses (non-empty after the comment is stripped).
  const auto line_of = [&](std::size_t k) {
    std::ifstream f(path);
    std::string line;
    std::vector<double> v;
    std::size_t seen = 0;
    for (int lineno = 1; std::getline(f, line); ++lineno) {
      io::detail::parse_numbers(io::detail::strip_comment(line), v);
      if (!v.empty() && seen++ == k) return lineno;
    }
    return -1;
  };
  Trajectory T;
  for (std::size_t k = 0; k < M.size(); ++k) {
    if (!M[k].allFinite())
      throw io::FormatError("'" + path + "': line " + std::to_string(line_of(k)) + " holds a non-finite value");
    const Eigen::Matrix3d R = M[k].leftCols<3>();
    const double off = (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
    if (off > kRotationTolerance || R.determinant() < 0)
      throw io::FormatError("'" + path + "': line " + std::to_string(line_of(k)) +
                            " is not a pose: its rotation block is not orthonormal with determinant 1 (max |R^T R - I| = " +
                            std::to_string(off) + ")");
    T.push_back(Pose::from_matrix(M[k]));
  }
  return T;
}

/// Writes a trajectory as a KITTI odometry pose file (full double precision). std::invalid_argument
/// for a non-finite pose.
inline void write_trajectory(const std::string& path, const Trajectory& T) {
  std::vector<io::Matrix34d> M;
  for (std::size_t k = 0; k < T.size(); ++k) {
    if (!T[k].matrix().allFinite())
      detail::fail("write_trajectory", "argument 'T' holds a non-finite pose at index " + std::to_string(k));
    M.push_back(T[k].matrix());
  }
  io::write_poses(path, M);
}

/// Reads relative pose vectors, one a line: the 6 numbers [tx, ty, tz, rx, ry, rz] of P_{i->i+1}
/// (docs/conventions.md, "Poses"); blank lines and '#' comments are skipped. io::FormatError naming
/// the file and the line for a wrong count, a non-number or a non-finite value.
inline std::vector<PoseVector> read_pose_vectors(const std::string& path) {
  std::ifstream f = io::detail::open_text(path, "read_pose_vectors");
  std::vector<PoseVector> out;
  std::vector<double> v;
  std::string line;
  for (int lineno = 1; std::getline(f, line); ++lineno) {
    const std::string where = "line " + std::to_string(lineno);
    if (!io::detail::parse_numbers(io::detail::strip_comment(line), v)) io::detail::text_format_error(path, where + " holds a non-number");
    if (v.empty()) continue;
    if (v.size() != 6)
      io::detail::text_format_error(path, where + " holds " + std::to_string(v.size()) +
                                              " numbers, expected 6 (a pose vector tx ty tz rx ry rz)");
    PoseVector xi;
    for (int k = 0; k < 6; ++k) xi(k) = v[static_cast<std::size_t>(k)];
    if (!xi.allFinite()) io::detail::text_format_error(path, where + " holds a non-finite value");
    out.push_back(xi);
  }
  if (out.empty()) io::detail::text_format_error(path, "holds no pose vector (expected lines of 6 numbers)");
  return out;
}

/// Writes pose vectors, one a line (full double precision).
inline void write_pose_vectors(const std::string& path, const std::vector<PoseVector>& xi) {
  std::string s;
  for (const PoseVector& x : xi)
    for (int k = 0; k < 6; ++k) s += io::detail::format_double(x(k)) + (k == 5 ? "\n" : " ");
  io::detail::write_text(path, s, "write_pose_vectors");
}

// ------------------------------------------------------------------------------------------------
// Relative poses

/// The relative pose vectors of a trajectory: P_{i->i+1} = T_{i+1}^{-1} T_i (N - 1 of them).
inline std::vector<PoseVector> relative_pose_vectors(const Trajectory& T) {
  std::vector<PoseVector> xi;
  for (std::size_t i = 0; i + 1 < T.size(); ++i) xi.push_back((T[i + 1].inverse() * T[i]).pose_vector());
  return xi;
}

/// The trajectory of relative pose vectors P_{i->i+1}: T_0 = `first`, T_{i+1} = T_i P_{i->i+1}^{-1}
/// (N + 1 poses). std::invalid_argument for a non-finite vector.
inline Trajectory trajectory_from_relative(const std::vector<PoseVector>& xi, const Pose& first = Pose()) {
  Trajectory T = {first};
  for (std::size_t i = 0; i < xi.size(); ++i) {
    if (!xi[i].allFinite())
      detail::fail("trajectory_from_relative", "argument 'xi' holds a non-finite pose vector at index " + std::to_string(i));
    T.push_back(T.back() * Pose::from_pose_vector(xi[i]).inverse());
  }
  return T;
}

/// The camera centres t_i.
inline std::vector<Vector3d> positions(const Trajectory& T) {
  std::vector<Vector3d> p;
  for (const Pose& P : T) p.push_back(P.t);
  return p;
}

/// The rotation angle of R in radians, atan2(|vee(R - R^T)|, tr R - 1) (= acos((tr R - 1) / 2),
/// accurate near 0 and pi).
inline double rotation_angle(const Eigen::Matrix3d& R) {
  const Vector3d w(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  return std::atan2(w.norm(), R.trace() - 1.0);
}

// ------------------------------------------------------------------------------------------------
// Alignment

/// x -> s R x + t.
struct Similarity {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Vector3d t = Vector3d::Zero();
  double s = 1.0;
  Vector3d operator*(const Vector3d& x) const { return s * (R * x) + t; }
  /// The pose moved by this similarity: [R R_P | s R t_P + t].
  Pose apply(const Pose& P) const { return {R * P.R, s * (R * P.t) + t}; }
};

/// Umeyama's least-squares similarity (eq. 40-42): minimises sum_i ||target_i - (s R source_i + t)||^2
/// over R in SO(3), t, and s > 0 when `with_scale` (else s = 1). std::invalid_argument for fewer than
/// 3 points, different counts, non-finite points, or collinear / coincident points (kCollinearEpsilon).
inline Similarity umeyama(const std::vector<Vector3d>& source, const std::vector<Vector3d>& target, bool with_scale) {
  const char* fn = "umeyama";
  if (source.size() != target.size())
    detail::fail(fn, "arguments 'source' and 'target' must hold as many points, got " + std::to_string(source.size()) +
                         " and " + std::to_string(target.size()));
  if (source.size() < 3) detail::fail(fn, "needs at least 3 points, got " + std::to_string(source.size()));
  const double n = static_cast<double>(source.size());
  Vector3d mx = Vector3d::Zero(), my = Vector3d::Zero();
  for (std::size_t i = 0; i < source.size(); ++i) {
    if (!source[i].allFinite() || !target[i].allFinite())
      detail::fail(fn, "point " + std::to_string(i) + " is not finite");
    mx += source[i];
    my += target[i];
  }
  mx /= n;
  my /= n;
  Eigen::Matrix3d Sigma = Eigen::Matrix3d::Zero();
  double var_x = 0;
  for (std::size_t i = 0; i < source.size(); ++i) {
    Sigma += (target[i] - my) * (source[i] - mx).transpose();
    var_x += (source[i] - mx).squaredNorm();
  }
  Sigma /= n;
  var_x /= n;
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(Sigma, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Vector3d d = svd.singularValues();
  if (!(d(0) > 0) || !(d(1) > kCollinearEpsilon * d(0))) {
    char buf[200];
    std::snprintf(buf, sizeof buf, "%.3g, %.3g, %.3g", d(0), d(1), d(2));
    detail::fail(fn, std::string("the points are collinear or coincide (singular values of the cross-covariance ") +
                         buf + "): the rotation is undetermined");
  }
  Eigen::Matrix3d S = Eigen::Matrix3d::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) S(2, 2) = -1;
  Similarity sim;
  sim.R = svd.matrixU() * S * svd.matrixV().transpose();
  sim.s = with_scale ? d.dot(S.diagonal()) / var_x : 1.0;
  sim.t = my - sim.s * (sim.R * mx);
  return sim;
}

enum class Alignment {
  none,   ///< the prediction as it is (evo_ape without -a / -s; the KITTI devkit)
  se3,    ///< Umeyama without scale (evo_ape -a)
  sim3,   ///< Umeyama with scale (evo_ape -as): monocular predictions (default)
  scale,  ///< only the scale of the Sim(3) alignment, about the world origin (evo_ape -s)
};

inline const char* to_string(Alignment a) {
  switch (a) {
    case Alignment::none: return "none";
    case Alignment::se3: return "se3";
    case Alignment::sim3: return "sim3";
    case Alignment::scale: return "scale";
  }
  return "?";
}
inline Alignment parse_alignment(const std::string& s) {
  for (Alignment a : {Alignment::none, Alignment::se3, Alignment::sim3, Alignment::scale})
    if (s == to_string(a)) return a;
  throw std::invalid_argument("parse_alignment: expected none, se3, sim3 or scale, got '" + s + "'");
}

/// The similarity that aligns `pred` to `gt` by `a` (identity for none).
inline Similarity align(const Trajectory& gt, const Trajectory& pred, Alignment a) {
  if (a == Alignment::none) return {};
  Similarity sim = umeyama(positions(pred), positions(gt), a != Alignment::se3);
  if (a == Alignment::scale) {
    sim.R.setIdentity();
    sim.t.setZero();
  }
  return sim;
}

// ------------------------------------------------------------------------------------------------
// Statistics

/// evo's statistics of a list of errors (std: the population one, numpy's default).
struct ErrorStats {
  double rmse = 0, mean = 0, median = 0, std = 0, min = 0, max = 0;
  std::int64_t count = 0;
};

inline ErrorStats error_stats(std::vector<double> e) {
  ErrorStats s;
  s.count = static_cast<std::int64_t>(e.size());
  if (e.empty()) return s;
  const double n = static_cast<double>(e.size());
  double sum = 0, sq = 0;
  for (double v : e) sum += v, sq += v * v;
  s.mean = sum / n;
  s.rmse = std::sqrt(sq / n);
  double var = 0;
  for (double v : e) var += (v - s.mean) * (v - s.mean);
  s.std = std::sqrt(var / n);
  std::sort(e.begin(), e.end());
  s.min = e.front();
  s.max = e.back();
  s.median = e.size() % 2 ? e[e.size() / 2] : 0.5 * (e[e.size() / 2 - 1] + e[e.size() / 2]);
  return s;
}

}  // namespace insta_dm::eval

namespace insta_dm::detail {
inline void check_same_length(const char* fn, const eval::Trajectory& gt, const eval::Trajectory& pred,
                              std::size_t at_least) {
  if (gt.size() != pred.size())
    insta_dm::detail::fail(fn, "arguments 'gt' and 'pred' must hold as many poses, got " + std::to_string(gt.size()) +
                                   " and " + std::to_string(pred.size()));
  if (gt.size() < at_least)
    insta_dm::detail::fail(fn, "needs at least " + std::to_string(at_least) + " poses, got " + std::to_string(gt.size()));
  for (std::size_t i = 0; i < gt.size(); ++i)
    if (!gt[i].matrix().allFinite() || !pred[i].matrix().allFinite())
      insta_dm::detail::fail(fn, "pose " + std::to_string(i) + " is not finite");
}
}  // namespace insta_dm::detail

namespace insta_dm::eval {

// ------------------------------------------------------------------------------------------------
// Full-trajectory ATE

struct AteOptions {
  Alignment alignment = Alignment::sim3;
};

struct AteResult {
  ErrorStats stats;           ///< of the per-pose translation errors (metres of the ground truth)
  std::vector<double> errors; ///< ||g_i - (s R p_i + t)||
  Similarity alignment;       ///< applied to the prediction
  Trajectory aligned;         ///< the aligned prediction
  AteOptions options;
};

/// ATE of `pred` against `gt` (same length; at least 3 poses when aligning, 1 otherwise).
inline AteResult absolute_trajectory_error(const Trajectory& gt, const Trajectory& pred, const AteOptions& options = {}) {
  detail::check_same_length("absolute_trajectory_error", gt, pred, options.alignment == Alignment::none ? 1 : 3);
  AteResult r;
  r.options = options;
  r.alignment = align(gt, pred, options.alignment);
  for (std::size_t i = 0; i < gt.size(); ++i) {
    r.aligned.push_back(r.alignment.apply(pred[i]));
    r.errors.push_back((gt[i].t - r.aligned.back().t).norm());
  }
  r.stats = error_stats(r.errors);
  return r;
}

// ------------------------------------------------------------------------------------------------
// Snippet ATE

enum class SnippetErrorNorm {
  sfmlearner,  ///< sqrt(sum_k ||e_k||^2) / n, SfMLearner's compute_ate (default)
  rmse,        ///< sqrt(sum_k ||e_k||^2 / n)
};
inline const char* to_string(SnippetErrorNorm n) { return n == SnippetErrorNorm::sfmlearner ? "sfmlearner" : "rmse"; }

struct SnippetAteOptions {
  int length = 3;  ///< frames per snippet: 3 in the paper's table, 5 in SfMLearner's
  int stride = 1;  ///< a snippet starts at every stride-th frame (SfMLearner: every frame)
  bool scale = true;  ///< the least-squares scale per snippet (false: the prediction as it is)
  SnippetErrorNorm norm = SnippetErrorNorm::sfmlearner;
};

struct SnippetAteResult {
  double mean = 0, std = 0;     ///< over the snippets (population std, numpy's np.std)
  std::int64_t snippets = 0;
  std::vector<double> errors;   ///< per snippet
  std::vector<double> scales;   ///< the scale applied to each snippet
  SnippetAteOptions options;
};

/// The error of one snippet (gt and pred of `length` poses, any world frame; see the file comment).
/// `scale_out` receives the scale applied.
inline double snippet_error(const Trajectory& gt, const Trajectory& pred, const SnippetAteOptions& options = {},
                            double* scale_out = nullptr) {
  detail::check_same_length("snippet_error", gt, pred, 2);
  const Pose g0 = gt.front().inverse(), p0 = pred.front().inverse();
  std::vector<Vector3d> g, p;
  double gp = 0, pp = 0;
  for (std::size_t k = 0; k < gt.size(); ++k) {
    g.push_back((g0 * gt[k]).t);
    p.push_back((p0 * pred[k]).t);
    gp += g.back().dot(p.back());
    pp += p.back().squaredNorm();
  }
  // A prediction without motion (pp = 0) has the same error at every scale: 0 is as good as any.
  const double s = !options.scale ? 1.0 : (pp > 0 ? gp / pp : 0.0);
  double sq = 0;
  for (std::size_t k = 0; k < g.size(); ++k) sq += (s * p[k] - g[k]).squaredNorm();
  if (scale_out) *scale_out = s;
  const double n = static_cast<double>(g.size());
  return options.norm == SnippetErrorNorm::sfmlearner ? std::sqrt(sq) / n : std::sqrt(sq / n);
}

/// Snippet ATE over several sequences (pairs gt[q], pred[q] of equal length): the snippets of all
/// sequences pooled. A sequence shorter than the snippet contributes none; no snippet at all is an error.
inline SnippetAteResult snippet_ate(const std::vector<Trajectory>& gt, const std::vector<Trajectory>& pred,
                                    const SnippetAteOptions& options = {}) {
  const char* fn = "snippet_ate";
  if (options.length < 2) insta_dm::detail::fail(fn, "option 'length' must be >= 2, got " + std::to_string(options.length));
  if (options.stride < 1) insta_dm::detail::fail(fn, "option 'stride' must be >= 1, got " + std::to_string(options.stride));
  if (gt.size() != pred.size())
    insta_dm::detail::fail(fn, "arguments 'gt' and 'pred' must hold as many sequences, got " + std::to_string(gt.size()) +
                                   " and " + std::to_string(pred.size()));
  SnippetAteResult r;
  r.options = options;
  const std::size_t n = static_cast<std::size_t>(options.length);
  for (std::size_t q = 0; q < gt.size(); ++q) {
    detail::check_same_length(fn, gt[q], pred[q], 1);
    for (std::size_t i = 0; i + n <= gt[q].size(); i += static_cast<std::size_t>(options.stride)) {
      const Trajectory gs(gt[q].begin() + static_cast<std::ptrdiff_t>(i), gt[q].begin() + static_cast<std::ptrdiff_t>(i + n));
      const Trajectory ps(pred[q].begin() + static_cast<std::ptrdiff_t>(i),
                          pred[q].begin() + static_cast<std::ptrdiff_t>(i + n));
      double s = 1;
      r.errors.push_back(snippet_error(gs, ps, options, &s));
      r.scales.push_back(s);
    }
  }
  if (r.errors.empty())
    insta_dm::detail::fail(fn, "no sequence has " + std::to_string(options.length) + " or more poses");
  const ErrorStats st = error_stats(r.errors);
  r.mean = st.mean;
  r.std = st.std;
  r.snippets = st.count;
  return r;
}

/// Snippet ATE of one sequence.
inline SnippetAteResult snippet_ate(const Trajectory& gt, const Trajectory& pred, const SnippetAteOptions& options = {}) {
  return snippet_ate(std::vector<Trajectory>{gt}, std::vector<Trajectory>{pred}, options);
}

// ------------------------------------------------------------------------------------------------
// RPE

struct RpeOptions {
  int delta = 1;           ///< pairs (i, i + delta), in frames (evo_rpe --delta 1 --delta_unit f)
  bool all_pairs = false;  ///< every i (true) or i = 0, delta, 2 delta, ... (evo's default)
  Alignment alignment = Alignment::sim3;  ///< only its scale acts on RPE
};

struct RpeResult {
  ErrorStats translation;   ///< ||t(E)|| (metres of the ground truth)
  ErrorStats rotation_deg;  ///< angle(E) in degrees
  double scale = 1;         ///< the alignment's scale applied to the prediction
  RpeOptions options;
};

/// RPE per frame pair (see the file comment).
inline RpeResult relative_pose_error(const Trajectory& gt, const Trajectory& pred, const RpeOptions& options = {}) {
  const char* fn = "relative_pose_error";
  if (options.delta < 1) insta_dm::detail::fail(fn, "option 'delta' must be >= 1, got " + std::to_string(options.delta));
  detail::check_same_length(fn, gt, pred, options.alignment == Alignment::none ? std::size_t(options.delta) + 1 : 3);
  if (gt.size() <= static_cast<std::size_t>(options.delta))
    insta_dm::detail::fail(fn, "needs more than 'delta' = " + std::to_string(options.delta) + " poses, got " +
                                   std::to_string(gt.size()));
  RpeResult r;
  r.options = options;
  r.scale = align(gt, pred, options.alignment).s;
  std::vector<double> te, re;
  const std::size_t d = static_cast<std::size_t>(options.delta), step = options.all_pairs ? 1 : d;
  for (std::size_t i = 0; i + d < gt.size(); i += step) {
    Pose dp = pred[i].inverse() * pred[i + d];
    dp.t *= r.scale;
    const Pose E = (gt[i].inverse() * gt[i + d]).inverse() * dp;
    te.push_back(E.t.norm());
    re.push_back(rotation_angle(E.R) * 180.0 / kPi);
  }
  r.translation = error_stats(te);
  r.rotation_deg = error_stats(re);
  return r;
}

struct SegmentErrorOptions {
  std::vector<double> lengths = {100, 200, 300, 400, 500, 600, 700, 800};  ///< metres (the devkit's)
  int step = 10;  ///< a segment starts at every step-th frame (the devkit's step_size)
  Alignment alignment = Alignment::sim3;  ///< only its scale acts; the devkit itself: none
};

struct SegmentErrorResult {
  double t_err_percent = 0;         ///< mean over segments of ||t(E)|| / length x 100
  double r_err_deg_per_100m = 0;    ///< mean over segments of angle(E) / length, in deg / 100 m
  std::int64_t segments = 0;
  /// Per window length: (length, t_err %, r_err deg / 100 m, segments); lengths without a segment
  /// are listed with 0 segments.
  struct PerLength {
    double length = 0, t_err_percent = 0, r_err_deg_per_100m = 0;
    std::int64_t segments = 0;
  };
  std::vector<PerLength> per_length;
  double scale = 1;
  SegmentErrorOptions options;
};

/// The KITTI devkit's relative errors over distance windows (see the file comment). A trajectory
/// shorter than every window gives 0 segments (not an error; the result says so).
inline SegmentErrorResult segment_errors(const Trajectory& gt, const Trajectory& pred, const SegmentErrorOptions& options = {}) {
  const char* fn = "segment_errors";
  if (options.step < 1) insta_dm::detail::fail(fn, "option 'step' must be >= 1, got " + std::to_string(options.step));
  for (double L : options.lengths) insta_dm::detail::check_positive_finite(fn, "lengths", L);
  detail::check_same_length(fn, gt, pred, options.alignment == Alignment::none ? 2 : 3);
  SegmentErrorResult r;
  r.options = options;
  r.scale = align(gt, pred, options.alignment).s;
  std::vector<double> dist = {0.0};
  for (std::size_t i = 1; i < gt.size(); ++i) dist.push_back(dist.back() + (gt[i].t - gt[i - 1].t).norm());
  double t_sum = 0, r_sum = 0;
  for (double L : options.lengths) r.per_length.push_back({L, 0, 0, 0});
  for (std::size_t first = 0; first < gt.size(); first += static_cast<std::size_t>(options.step))
    for (std::size_t l = 0; l < options.lengths.size(); ++l) {
      const double L = options.lengths[l];
      std::size_t last = first;
      while (last < gt.size() && !(dist[last] > dist[first] + L)) ++last;
      if (last == gt.size()) continue;
      Pose dp = pred[first].inverse() * pred[last];
      dp.t *= r.scale;
      const Pose E = dp.inverse() * (gt[first].inverse() * gt[last]);  // the devkit's order
      const double t = E.t.norm() / L, a = rotation_angle(E.R) / L;
      t_sum += t, r_sum += a;
      r.segments += 1;
      auto& pl = r.per_length[l];
      pl.t_err_percent += t, pl.r_err_deg_per_100m += a, pl.segments += 1;
    }
  const double to_deg100 = 180.0 / kPi * 100.0;
  if (r.segments > 0) {
    r.t_err_percent = 100.0 * t_sum / static_cast<double>(r.segments);
    r.r_err_deg_per_100m = to_deg100 * r_sum / static_cast<double>(r.segments);
  }
  for (auto& pl : r.per_length)
    if (pl.segments > 0) {
      pl.t_err_percent *= 100.0 / static_cast<double>(pl.segments);
      pl.r_err_deg_per_100m *= to_deg100 / static_cast<double>(pl.segments);
    }
  return r;
}

// ------------------------------------------------------------------------------------------------
// JSON

inline std::string error_stats_json(const ErrorStats& s) {
  char buf[300];
  std::snprintf(buf, sizeof buf,
                "{\"rmse\": %.9g, \"mean\": %.9g, \"median\": %.9g, \"std\": %.9g, \"min\": %.9g, \"max\": %.9g, "
                "\"count\": %lld}",
                s.rmse, s.mean, s.median, s.std, s.min, s.max, static_cast<long long>(s.count));
  return buf;
}

inline std::string ate_json(const AteResult& r) {
  char buf[200];
  std::snprintf(buf, sizeof buf, "\"alignment\": \"%s\", \"scale\": %.9g", to_string(r.options.alignment), r.alignment.s);
  return std::string("{") + buf + ", \"stats\": " + error_stats_json(r.stats) + "}";
}

inline std::string snippet_ate_json(const SnippetAteResult& r) {
  char buf[300];
  std::snprintf(buf, sizeof buf,
                "{\"length\": %d, \"stride\": %d, \"scale\": \"%s\", \"norm\": \"%s\", \"mean\": %.9g, \"std\": %.9g, "
                "\"snippets\": %lld}",
                r.options.length, r.options.stride, r.options.scale ? "least_squares" : "none", to_string(r.options.norm),
                r.mean, r.std, static_cast<long long>(r.snippets));
  return buf;
}

inline std::string rpe_json(const RpeResult& r) {
  char buf[200];
  std::snprintf(buf, sizeof buf, "{\"delta\": %d, \"all_pairs\": %s, \"alignment\": \"%s\", \"scale\": %.9g",
                r.options.delta, r.options.all_pairs ? "true" : "false", to_string(r.options.alignment), r.scale);
  return std::string(buf) + ", \"translation\": " + error_stats_json(r.translation) +
         ", \"rotation_deg\": " + error_stats_json(r.rotation_deg) + "}";
}

inline std::string segment_errors_json(const SegmentErrorResult& r) {
  char buf[300];
  std::snprintf(buf, sizeof buf,
                "{\"step\": %d, \"alignment\": \"%s\", \"scale\": %.9g, \"t_err_percent\": %.9g, "
                "\"r_err_deg_per_100m\": %.9g, \"segments\": %lld, \"per_length\": [",
                r.options.step, to_string(r.options.alignment), r.scale, r.t_err_percent, r.r_err_deg_per_100m,
                static_cast<long long>(r.segments));
  std::string s = buf;
  for (std::size_t i = 0; i < r.per_length.size(); ++i) {
    const auto& p = r.per_length[i];
    std::snprintf(buf, sizeof buf, "%s{\"length\": %.9g, \"t_err_percent\": %.9g, \"r_err_deg_per_100m\": %.9g, \"segments\": %lld}",
                  i ? ", " : "", p.length, p.t_err_percent, p.r_err_deg_per_100m, static_cast<long long>(p.segments));
    s += buf;
  }
  return s + "]}";
}

}  // namespace insta_dm::eval
