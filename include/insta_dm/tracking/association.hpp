// insta_dm/tracking/association.hpp: the IoU table between the instance masks of two adjacent
// frames after carrying one frame's masks along the optical flow, and the matching of the table
// with the threshold tau (paper §4.2: "If the maximal IoU in the adjacent frame is above a
// threshold (tau = 0.5), then the instance is assumed as tracked").
//
// Masks are stacks (N, H, W) of 0/1 floats (a value > 0.5 is "on"); they may overlap.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "../detail/check.hpp"
#include "../tensor.hpp"
#include "flow_consistency.hpp"

namespace insta_dm::tracking {

/// Pixels of each mask of a stack (N, H, W).
inline std::vector<Index> mask_areas(const Tensor<float, 3>& masks) {
  const Index N = masks.shape()[0], HW = masks.shape()[1] * masks.shape()[2];
  std::vector<Index> a(static_cast<std::size_t>(std::max<Index>(N, 0)), 0);
  for (Index k = 0; k < N; ++k)
    for (Index i = 0; i < HW; ++i) a[static_cast<std::size_t>(k)] += masks.data()[k * HW + i] > 0.5f;
  return a;
}

/// The IoU table (Na, Nb) of two stacks on the same pixels: |a_i & b_j| / |a_i | b_j| (0 when
/// both are empty).
inline Tensor<double, 2> mask_iou(const Tensor<float, 3>& a, const Tensor<float, 3>& b) {
  constexpr const char* fn = "mask_iou";
  const Index Na = a.shape()[0], Nb = b.shape()[0], H = a.shape()[1], W = a.shape()[2];
  if (b.shape()[1] != H || b.shape()[2] != W)
    insta_dm::detail::fail(fn, "arguments 'a' " + shape_string(a.shape()) + " and 'b' " + shape_string(b.shape()) +
                                   " must have the same H, W");
  const Index HW = H * W;
  std::vector<double> inter(static_cast<std::size_t>(Na * Nb), 0.0);
  std::vector<Index> on_a, on_b;
  for (Index p = 0; p < HW; ++p) {
    on_a.clear();
    on_b.clear();
    for (Index i = 0; i < Na; ++i)
      if (a.data()[i * HW + p] > 0.5f) on_a.push_back(i);
    if (on_a.empty()) continue;
    for (Index j = 0; j < Nb; ++j)
      if (b.data()[j * HW + p] > 0.5f) on_b.push_back(j);
    for (Index i : on_a)
      for (Index j : on_b) inter[static_cast<std::size_t>(i * Nb + j)] += 1;
  }
  const std::vector<Index> area_a = mask_areas(a), area_b = mask_areas(b);
  Tensor<double, 2> iou({Na, Nb});
  for (Index i = 0; i < Na; ++i)
    for (Index j = 0; j < Nb; ++j) {
      const double in = inter[static_cast<std::size_t>(i * Nb + j)];
      const double un = double(area_a[static_cast<std::size_t>(i)] + area_b[static_cast<std::size_t>(j)]) - in;
      iou(i, j) = un > 0 ? in / un : 0.0;
    }
  return iou;
}

/// The IoU table (Nt, Nr) between the target frame's masks and the reference frame's masks carried
/// into the target frame along flow_tr (2, H, W; target -> reference, on the target's pixels):
/// the carried reference mask at target pixel p is the reference mask at round(p + flow_tr(p))
/// (nearest pixel). Only pixels with consistent(p) != 0 (flow_consistency(flow_tr, flow_rt))
/// count, for both areas and intersections, so occluded and disoccluded regions are left out.
inline Tensor<double, 2> carried_iou(const Tensor<float, 3>& target_masks, const Tensor<float, 3>& reference_masks,
                                     const Tensor<float, 3>& flow_tr, const Tensor<float, 2>& consistent) {
  constexpr const char* fn = "carried_iou";
  const Index Nt = target_masks.shape()[0], H = target_masks.shape()[1], W = target_masks.shape()[2];
  const Index Nr = reference_masks.shape()[0];
  if (reference_masks.shape()[1] != H || reference_masks.shape()[2] != W)
    insta_dm::detail::fail(fn, "argument 'reference_masks' has shape " + shape_string(reference_masks.shape()) +
                                   ", expected (*, " + std::to_string(H) + ", " + std::to_string(W) +
                                   ") like 'target_masks'");
  detail::check_flow(fn, "flow_tr", flow_tr, H, W);
  if (consistent.shape()[0] != H || consistent.shape()[1] != W)
    insta_dm::detail::fail(fn, "argument 'consistent' has shape " + shape_string(consistent.shape()) + ", expected (" +
                                   std::to_string(H) + ", " + std::to_string(W) + ")");
  std::vector<double> inter(static_cast<std::size_t>(Nt * Nr), 0.0), area_t(static_cast<std::size_t>(Nt), 0.0),
      area_r(static_cast<std::size_t>(Nr), 0.0);
  std::vector<Index> on_t, on_r;
  const Index HW = H * W;
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) {
      if (consistent(y, x) == 0.0f) continue;
      const double fx = std::round(double(x) + flow_tr(0, y, x)), fy = std::round(double(y) + flow_tr(1, y, x));
      if (!std::isfinite(fx) || !std::isfinite(fy)) continue;  // no defined carried value
      const Index xs = static_cast<Index>(std::clamp(fx, 0.0, double(W - 1)));
      const Index ys = static_cast<Index>(std::clamp(fy, 0.0, double(H - 1)));
      on_t.clear();
      on_r.clear();
      for (Index i = 0; i < Nt; ++i)
        if (target_masks.data()[i * HW + y * W + x] > 0.5f) on_t.push_back(i);
      for (Index j = 0; j < Nr; ++j)
        if (reference_masks.data()[j * HW + ys * W + xs] > 0.5f) on_r.push_back(j);
      for (Index i : on_t) area_t[static_cast<std::size_t>(i)] += 1;
      for (Index j : on_r) area_r[static_cast<std::size_t>(j)] += 1;
      for (Index i : on_t)
        for (Index j : on_r) inter[static_cast<std::size_t>(i * Nr + j)] += 1;
    }
  Tensor<double, 2> iou({Nt, Nr});
  for (Index i = 0; i < Nt; ++i)
    for (Index j = 0; j < Nr; ++j) {
      const double in = inter[static_cast<std::size_t>(i * Nr + j)];
      const double un = area_t[static_cast<std::size_t>(i)] + area_r[static_cast<std::size_t>(j)] - in;
      iou(i, j) = un > 0 ? in / un : 0.0;
    }
  return iou;
}

/// How an IoU table is turned into one-to-one matches.
enum class MatchRule {
  greedy,     ///< the paper's rule as the authors' loader applies it: pairs with IoU > tau by
              ///< decreasing IoU (ties: lower row, then lower column first), each mask at most once
  hungarian,  ///< the one-to-one matching of pairs with IoU > tau that maximises the summed IoU
};

inline const char* to_string(MatchRule r) { return r == MatchRule::greedy ? "greedy" : "hungarian"; }
inline MatchRule match_rule_from_string(const std::string& s) {
  if (s == "greedy") return MatchRule::greedy;
  if (s == "hungarian") return MatchRule::hungarian;
  insta_dm::detail::fail("match_rule_from_string", "expected 'greedy' or 'hungarian', got '" + s + "'");
}

namespace detail {

/// Maximum-weight assignment of a square cost matrix (n x n, row-major), minimising cost with the
/// potentials method (Kuhn-Munkres, O(n^3)). Returns the column of each row.
inline std::vector<Index> hungarian_min(const std::vector<double>& cost, Index n) {
  const double inf = std::numeric_limits<double>::infinity();
  std::vector<double> u(static_cast<std::size_t>(n + 1), 0.0), v(static_cast<std::size_t>(n + 1), 0.0);
  std::vector<Index> p(static_cast<std::size_t>(n + 1), 0), way(static_cast<std::size_t>(n + 1), 0);
  for (Index i = 1; i <= n; ++i) {
    p[0] = i;
    Index j0 = 0;
    std::vector<double> minv(static_cast<std::size_t>(n + 1), inf);
    std::vector<char> used(static_cast<std::size_t>(n + 1), 0);
    do {
      used[static_cast<std::size_t>(j0)] = 1;
      const Index i0 = p[static_cast<std::size_t>(j0)];
      double delta = inf;
      Index j1 = 0;
      for (Index j = 1; j <= n; ++j) {
        if (used[static_cast<std::size_t>(j)]) continue;
        const double cur = cost[static_cast<std::size_t>((i0 - 1) * n + (j - 1))] - u[static_cast<std::size_t>(i0)] -
                           v[static_cast<std::size_t>(j)];
        if (cur < minv[static_cast<std::size_t>(j)]) {
          minv[static_cast<std::size_t>(j)] = cur;
          way[static_cast<std::size_t>(j)] = j0;
        }
        if (minv[static_cast<std::size_t>(j)] < delta) {
          delta = minv[static_cast<std::size_t>(j)];
          j1 = j;
        }
      }
      for (Index j = 0; j <= n; ++j) {
        if (used[static_cast<std::size_t>(j)]) {
          u[static_cast<std::size_t>(p[static_cast<std::size_t>(j)])] += delta;
          v[static_cast<std::size_t>(j)] -= delta;
        } else {
          minv[static_cast<std::size_t>(j)] -= delta;
        }
      }
      j0 = j1;
    } while (p[static_cast<std::size_t>(j0)] != 0);
    do {
      const Index j1 = way[static_cast<std::size_t>(j0)];
      p[static_cast<std::size_t>(j0)] = p[static_cast<std::size_t>(j1)];
      j0 = j1;
    } while (j0);
  }
  std::vector<Index> col(static_cast<std::size_t>(n), -1);
  for (Index j = 1; j <= n; ++j)
    if (p[static_cast<std::size_t>(j)] > 0) col[static_cast<std::size_t>(p[static_cast<std::size_t>(j)] - 1)] = j - 1;
  return col;
}

}  // namespace detail

/// For each row of `iou` (Nr, Nc), the matched column or -1: one-to-one, only pairs with
/// IoU > tau, by `rule`. With disjoint masks and tau >= 0.5 a mask overlaps at most one other mask
/// by more than tau, so both rules (and the paper's per-instance maximum) agree; they differ for
/// overlapping masks or tau < 0.5.
inline std::vector<int> match_iou(const Tensor<double, 2>& iou, double tau, MatchRule rule = MatchRule::greedy) {
  constexpr const char* fn = "match_iou";
  if (!(tau >= 0 && tau < 1)) insta_dm::detail::fail(fn, "argument 'tau' must be in [0, 1), got " + std::to_string(tau));
  const Index R = iou.shape()[0], C = iou.shape()[1];
  std::vector<int> match(static_cast<std::size_t>(R), -1);
  if (R == 0 || C == 0) return match;
  if (rule == MatchRule::greedy) {
    struct Pair {
      double iou;
      Index i, j;
    };
    std::vector<Pair> pairs;
    for (Index i = 0; i < R; ++i)
      for (Index j = 0; j < C; ++j)
        if (iou(i, j) > tau) pairs.push_back({iou(i, j), i, j});
    std::sort(pairs.begin(), pairs.end(), [](const Pair& a, const Pair& b) {
      return a.iou != b.iou ? a.iou > b.iou : (a.i != b.i ? a.i < b.i : a.j < b.j);
    });
    std::vector<char> used(static_cast<std::size_t>(C), 0);
    for (const Pair& p : pairs) {
      if (match[static_cast<std::size_t>(p.i)] >= 0 || used[static_cast<std::size_t>(p.j)]) continue;
      match[static_cast<std::size_t>(p.i)] = static_cast<int>(p.j);
      used[static_cast<std::size_t>(p.j)] = 1;
    }
    return match;
  }
  const Index n = std::max(R, C);
  std::vector<double> cost(static_cast<std::size_t>(n * n), 0.0);
  for (Index i = 0; i < R; ++i)
    for (Index j = 0; j < C; ++j)
      if (iou(i, j) > tau) cost[static_cast<std::size_t>(i * n + j)] = -iou(i, j);
  const std::vector<Index> col = detail::hungarian_min(cost, n);
  for (Index i = 0; i < R; ++i) {
    const Index j = col[static_cast<std::size_t>(i)];
    if (j >= 0 && j < C && iou(i, j) > tau) match[static_cast<std::size_t>(i)] = static_cast<int>(j);
  }
  return match;
}

}  // namespace insta_dm::tracking
