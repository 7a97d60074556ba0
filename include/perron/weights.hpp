#pragma once
// Weight design (the paper's Lemma 1, eq. Wm): weights w_ij > 0 on the links of Z such that
// the weighted adjacency W = Z o Omega has the prescribed positive right eigenvector v for the
// eigenvalue lambda:   sum_{j in N_i} w_ij v_j = lambda v_i   for every i.
//
// The paper's linear system M w = lambda v has one column per link with a single non-zero
// (v_j in row i for link j -> i), so the rows decouple and the Moore-Penrose (minimum 2-norm)
// solution is, row by row,
//     w_ij = lambda v_i v_j / s_i,     s_i = sum_{k in N_i} v_k^2.
// Any positive eigenvector of a non-negative irreducible matrix is its Perron vector, so lambda
// is then rho(W) (Perron-Frobenius).
#include <cstddef>
#include <span>
#include <string>
#include <vector>

#include "perron/error.hpp"
#include "perron/graph.hpp"

namespace perron {

enum class WeightMethod {
  kMinNorm,  // closed form above, O(m)
  kPinv,     // dense Moore-Penrose pseudo-inverse of the n x m matrix M (test oracle)
};

// The dense pinv route is refused above this many links (its cost grows like n m^2 and its
// memory like n m).
inline constexpr LinkIndex kPinvMaxLinks = 4000;

// Above this many agents the certificate skips the independent eigen-solve on W and the left
// Perron vector (each costs seconds at 10^6 agents). What remains is the Collatz-Wielandt
// bracket of v, computed in the same O(m) pass as the residual: it encloses rho(W) up to the
// rounding of that pass, but it is computed from v, the very vector the design was built for,
// so it is a consistency check of the design, not an independent one.
inline constexpr NodeIndex kIndependentCertificateMaxNodes = 200000;
// The budget (PerronOptions::max_iterations) of each independent solve.
inline constexpr int kIndependentCheckMaxIterations = 20000;

struct WeightCertificate {
  double max_residual = 0.0;  // max_i |(W v)_i - lambda v_i| / (lambda v_i)
  double min_weight = 0.0;    // min_k w_k (> 0)
  double perron_lower = 0.0;  // Collatz-Wielandt bounds on rho(W) from x = v (W v computed once)
  double perron_upper = 0.0;
  // The independent check: rho(W) recomputed by perron_root from W alone (not from v), and the
  // left Perron vector. It runs only for n <= kIndependentCertificateMaxNodes
  // (independent_computed). perron_root and left_vector are set only when it converged
  // (independent_converged); otherwise perron_root is 0 and left_vector empty, never an
  // unconverged value.
  bool independent_computed = false;
  bool independent_converged = false;
  double perron_root = 0.0;         // rho(W), equals lambda (when independent_converged)
  std::vector<double> left_vector;  // left Perron vector u of W with u . v = 1 (when converged)
};

// A target that the closed form cannot turn into double-precision weights (a subnormal,
// overflowing or underflowing v_i v_j / s_i): names the agent, so that a caller that read the
// targets from a file can point at the agent's line.
class TargetRangeError : public InputError {
 public:
  TargetRangeError(const std::string& message, NodeIndex agent)
      : InputError(message), agent_(agent) {}
  NodeIndex agent() const { return agent_; }

 private:
  NodeIndex agent_;
};

struct WeightDesign {
  std::vector<double> target;   // v (as given)
  double eigenvalue = 0.0;      // lambda
  std::vector<double> weights;  // aligned with graph.in_neighbours()
  WeightCertificate certificate;
};

// Validates: strongly connected graph with n >= 2, target size n with finite values > 0, lambda
// finite and normal (>= DBL_MIN: a subnormal lambda loses precision in every weight) (throws
// InputError with the offending value otherwise); every s_i = sum_{j in N_i} v_j^2 and every
// weight lambda v_i v_j / s_i finite and normal (TargetRangeError naming the agent otherwise);
// for kPinv, num_links() <= kPinvMaxLinks.
WeightDesign design_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                            WeightMethod method = WeightMethod::kMinNorm);

// For callers that design several loops on one graph (build_closed_loop designs three): the
// graph's strong connectivity, established once by the caller, is not checked again, and the
// independent check of the certificate (two Perron solves on W) can be left out; the residual
// and the Collatz-Wielandt bracket of v (one O(m) pass) are always computed.
struct DesignOptions {
  WeightMethod method = WeightMethod::kMinNorm;
  bool check_strong_connectivity = true;
  bool independent_check = true;
};
WeightDesign design_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                            const DesignOptions& options);

// One agent's row of the closed form, from its own data only:
//     w_ij = lambda v_i v_j / s_i,   s_i = sum_{j in N_i} v_j^2,
// with sender_targets[k] = v_j of the k-th sender (in-neighbour) j and weights_out[k] its
// weight (same order, same size, at least one sender). The rows of M w = lambda v decouple, so
// this is the row of the minimum-norm solution; a re-design after a link appears or vanishes
// recomputes only the rows of the receivers concerned. No validation (see design_weights).
// The row's common factor c_i = lambda v_i / s_i (so that w_ij = c_i v_j).
inline double design_row_scale(double eigenvalue, double own_target,
                               std::span<const double> sender_targets) {
  double s = 0.0;
  for (const double vj : sender_targets) s += vj * vj;
  return eigenvalue * own_target / s;
}
inline void design_row(double eigenvalue, double own_target, std::span<const double> sender_targets,
                       std::span<double> weights_out) {
  const double c = design_row_scale(eigenvalue, own_target, sender_targets);
  for (std::size_t k = 0; k < sender_targets.size(); ++k) weights_out[k] = c * sender_targets[k];
}

// The raw kernels, without validation or certificate. min_norm_weights is design_row for every
// agent (senders = in_neighbours(i), weights aligned with them).
void min_norm_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                      std::span<double> weights_out);
std::vector<double> pinv_weights(const Graph& graph, std::span<const double> target,
                                 double eigenvalue);

// The certificate of a given weight vector (without the independent check when
// `independent_check` is false: independent_computed is then false).
WeightCertificate certify_weights(const Graph& graph, std::span<const double> target,
                                  double eigenvalue, std::span<const double> weights,
                                  bool independent_check = true);

}  // namespace perron
