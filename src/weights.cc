// Weight design (the paper's Lemma 1, eq. Wm): find w_ij > 0 on the links of Z with
//     sum_{j in N_i} w_ij v_j = lambda v_i    for every agent i,
// i.e. W v = lambda v for W = Z o Omega. Written as M w = lambda v, the n x m matrix M has one
// column per link k = (j -> i) with the single non-zero M(i, k) = v_j. The rows of M have
// disjoint supports, so M M^T = diag(s_i), s_i = sum_{k in N_i} v_k^2, and the Moore-Penrose
// solution w = M^T (M M^T)^{-1} lambda v is, link by link,
//     w_ij = lambda v_i v_j / s_i            (min_norm_weights, O(m), one pass over the CSR).
// It needs only agent i's own row (design_row: distributed, and local to a re-design), and is > 0
// whenever v > 0. Since v > 0 is an eigenvector of the irreducible non-negative W, Perron-Frobenius
// makes lambda = rho(W). pinv_weights solves the same system densely (complete orthogonal
// decomposition, whose solve() is the minimum-norm least-squares solution) and serves as an
// independent test oracle.
#include "perron/weights.hpp"

#include <fmt/format.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>

#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/perron_root.hpp"

namespace perron {

namespace {

void validate_target(const Graph& graph, std::span<const double> target, double eigenvalue) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (target.size() != n) {
    throw InputError(
        fmt::format("target has {} values but the graph has {} agents", target.size(), n));
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(target[i]) || target[i] <= 0.0) {
      throw TargetRangeError(
          fmt::format("target value for agent '{}' must be finite and > 0, got {}",
                      printable(graph.id(static_cast<NodeIndex>(i))), target[i]),
          static_cast<NodeIndex>(i));
    }
  }
  if (!std::isfinite(eigenvalue) || eigenvalue <= 0.0) {
    throw InputError(fmt::format("eigenvalue lambda must be finite and > 0, got {}", eigenvalue));
  }
}

// Every quantity of the closed form w_ij = lambda v_i v_j / s_i and of its certificate
// ((W v)_i = lambda v_i) must be a finite, normal double: a subnormal loses precision, an
// overflow or an underflow to 0 breaks W v = lambda v (and w > 0) outright. One O(m) pass.
void validate_range(const Graph& graph, std::span<const double> target, double eigenvalue) {
  constexpr double kMin = std::numeric_limits<double>::min();
  constexpr double kMax = std::numeric_limits<double>::max();
  auto normal = [](double x) { return x >= kMin && x <= kMax; };
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  for (std::size_t i = 0; i < n; ++i) {
    const std::string agent = printable(graph.id(static_cast<NodeIndex>(i)));
    const auto agent_index = static_cast<NodeIndex>(i);
    const double vi = target[i];
    if (!normal(eigenvalue * vi)) {
      throw TargetRangeError(
          fmt::format("target value {} of agent '{}' times the eigenvalue lambda = {} is {}: "
                      "W v = lambda v cannot be represented in double precision",
                      vi, agent, eigenvalue, eigenvalue * vi > kMax ? "an overflow" : "subnormal"),
          agent_index);
    }
    double s = 0.0, vmin = kMax, vmax = 0.0;
    for (auto k = offsets[i]; k < offsets[i + 1]; ++k) {
      const double vj = target[static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)])];
      s += vj * vj;
      vmin = std::min(vmin, vj);
      vmax = std::max(vmax, vj);
    }
    const double c = eigenvalue * vi / s;
    const double wmin = c * vmin, wmax = c * vmax;
    if (!normal(s) || !normal(c) || !normal(wmin) || !normal(wmax)) {
      const char* what = s > kMax      ? "s_i overflows"
                         : s < kMin    ? "s_i underflows"
                         : wmax > kMax ? "the largest weight overflows"
                                       : "the smallest weight underflows";
      throw TargetRangeError(
          fmt::format("weights into agent '{}' are not representable: w_ij = lambda v_i v_j / s_i "
                      "with lambda = {}, v_i = {}, s_i = sum of the in-neighbours' v_j^2 = {}: {} "
                      "(targets between about 1e-150 and 1e150 are safe)",
                      agent, eigenvalue, vi, s, what),
          agent_index);
    }
  }
}

void validate_design(const Graph& graph, std::span<const double> target, double eigenvalue,
                     bool check_strong_connectivity) {
  validate_target(graph, target, eigenvalue);
  if (eigenvalue < std::numeric_limits<double>::min()) {
    throw InputError(
        fmt::format("eigenvalue lambda = {} is subnormal (below {}): every designed weight and the "
                    "certificate would lose precision",
                    eigenvalue, std::numeric_limits<double>::min()));
  }
  if (check_strong_connectivity) require_strongly_connected(graph);
  // A strongly connected graph with n >= 2 gives every agent an in-neighbour (s_i > 0); a lone
  // agent has no link, so W = [0] and W v = lambda v has no solution for lambda > 0.
  if (graph.num_nodes() < 2) {
    throw InputError("weight design needs at least 2 agents (a single agent '" +
                     printable(graph.id(0)) +
                     "' has no links, so W v = lambda v cannot hold for lambda > 0)");
  }
  validate_range(graph, target, eigenvalue);
}

}  // namespace

void min_norm_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                      std::span<double> weights_out) {
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  const auto n = static_cast<std::ptrdiff_t>(graph.num_nodes());
  // Rows are independent (each writes only its own links), so threads do not change the result.
  [[maybe_unused]] const bool parallel = n >= 20000;
#ifdef _OPENMP
#pragma omp parallel if (parallel)
#endif
  {
    std::vector<double> senders;  // v_j of row i's senders, gathered once
#ifdef _OPENMP
#pragma omp for schedule(static)
#endif
    for (std::ptrdiff_t ii = 0; ii < n; ++ii) {
      const auto i = static_cast<std::size_t>(ii);
      const auto b = static_cast<std::size_t>(offsets[i]);
      const auto e = static_cast<std::size_t>(offsets[i + 1]);
      senders.resize(e - b);
      for (std::size_t k = b; k < e; ++k)
        senders[k - b] = target[static_cast<std::size_t>(nbrs[k])];
      design_row(eigenvalue, target[i], senders, weights_out.subspan(b, e - b));
    }
  }
}

std::vector<double> pinv_weights(const Graph& graph, std::span<const double> target,
                                 double eigenvalue) {
  const LinkIndex m = graph.num_links();
  if (m > kPinvMaxLinks) {
    throw InputError(fmt::format(
        "pinv method is limited to {} links (this graph has {}); use min-norm", kPinvMaxLinks, m));
  }
  const auto n = static_cast<Eigen::Index>(graph.num_nodes());
  // M(i, k) = v_j for link k = (j -> i); right-hand side lambda v.
  Eigen::MatrixXd mat = Eigen::MatrixXd::Zero(n, static_cast<Eigen::Index>(m));
  Eigen::VectorXd rhs(n);
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  for (Eigen::Index i = 0; i < n; ++i) {
    rhs(i) = eigenvalue * target[static_cast<std::size_t>(i)];
    for (auto k = offsets[static_cast<std::size_t>(i)];
         k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      mat(i, static_cast<Eigen::Index>(k)) =
          target[static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)])];
    }
  }
  const Eigen::VectorXd w = mat.completeOrthogonalDecomposition().solve(rhs);
  return std::vector<double>(w.data(), w.data() + w.size());
}

WeightCertificate certify_weights(const Graph& graph, std::span<const double> target,
                                  double eigenvalue, std::span<const double> weights,
                                  bool independent_check) {
  validate_target(graph, target, eigenvalue);
  if (weights.size() != static_cast<std::size_t>(graph.num_links())) {
    throw InputError(fmt::format("weights has {} values but the graph has {} links", weights.size(),
                                 graph.num_links()));
  }
  WeightCertificate c;
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  // One pass over W v gives both the residual of the design equation, relative per agent,
  //     |(W v)_i - lambda v_i| / (lambda v_i),
  // and the Collatz-Wielandt bracket with x = v,
  //     min_i (W v)_i / v_i <= rho(W) <= max_i (W v)_i / v_i,
  // which for the designed weights is [lambda, lambda] up to rounding.
  double lo = INFINITY, hi = -INFINITY;
  for (std::size_t i = 0; i < n; ++i) {
    // Compensated (Neumaier) sum: a hub's row has up to n - 1 terms, whose naive sum's rounding
    // (~n eps) would widen the bracket beyond what the design itself is accurate to.
    double wv = 0.0, comp = 0.0;
    for (auto k = offsets[i]; k < offsets[i + 1]; ++k) {
      const auto ku = static_cast<std::size_t>(k);
      const double t = weights[ku] * target[static_cast<std::size_t>(nbrs[ku])];
      const double u = wv + t;
      comp += std::abs(wv) >= std::abs(t) ? (wv - u) + t : (t - u) + wv;
      wv = u;
    }
    wv += comp;
    const double lv = eigenvalue * target[i];
    c.max_residual = std::max(c.max_residual, std::abs(wv - lv) / lv);
    lo = std::min(lo, wv / target[i]);
    hi = std::max(hi, wv / target[i]);
  }
  c.min_weight = weights.empty() ? 0.0 : *std::min_element(weights.begin(), weights.end());
  c.perron_lower = lo;
  c.perron_upper = hi;
  if (!independent_check || graph.num_nodes() > kIndependentCertificateMaxNodes) return c;
  // rho(W) from scratch (not from v): perron_root validates the weights (> 0, finite) and the
  // graph (strongly connected). Its own bounds must agree with the bracket above. Only
  // converged values are reported.
  c.independent_computed = true;
  // A bounded budget: the check must not cost more than a few seconds where the graph is hard
  // (a 10^5-agent feeder); when it runs out, the check reports "did not converge".
  PerronOptions check;
  check.max_iterations = kIndependentCheckMaxIterations;
  const PerronResult right = perron_root(graph, weights, check);
  if (!right.converged) return c;
  // Left Perron vector u (u^T W = lambda u^T), scaled so that u . v = 1: the consensus value of
  // x' = (W / lambda - I) x is v (u . x0).
  PerronResult left = left_perron_vector(graph, weights, target, check);
  if (!left.converged) return c;
  c.independent_converged = true;
  c.perron_root = right.root;
  c.left_vector = std::move(left.vector);
  return c;
}

WeightDesign design_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                            WeightMethod method) {
  DesignOptions options;
  options.method = method;
  return design_weights(graph, target, eigenvalue, options);
}

WeightDesign design_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                            const DesignOptions& options) {
  validate_design(graph, target, eigenvalue, options.check_strong_connectivity);
  WeightDesign d;
  d.target.assign(target.begin(), target.end());
  d.eigenvalue = eigenvalue;
  if (options.method == WeightMethod::kPinv) {
    d.weights = pinv_weights(graph, target, eigenvalue);
  } else {
    d.weights.resize(static_cast<std::size_t>(graph.num_links()));
    min_norm_weights(graph, target, eigenvalue, d.weights);
  }
  d.certificate = certify_weights(graph, target, eigenvalue, d.weights, options.independent_check);
  return d;
}

}  // namespace perron
