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
// Perron vector (each costs seconds at 10^6 agents); the Collatz-Wielandt bracket of v, a proof
// that rho(W) lies in [perron_lower, perron_upper], remains.
inline constexpr NodeIndex kIndependentCertificateMaxNodes = 200000;

struct WeightCertificate {
  double max_residual = 0.0;  // max_i |(W v)_i - lambda v_i| / (lambda v_i)
  double min_weight = 0.0;    // min_k w_k (> 0)
  double perron_root = 0.0;   // rho(W) computed independently by perron_root — equals lambda
                              // (above kIndependentCertificateMaxNodes: the bracket's midpoint)
  double perron_lower = 0.0;  // Collatz-Wielandt bounds on rho(W) from x = v
  double perron_upper = 0.0;
  std::vector<double> left_vector;  // left Perron vector u of W with u . v = 1 (empty above
                                    // kIndependentCertificateMaxNodes)
};

struct WeightDesign {
  std::vector<double> target;   // v (as given)
  double eigenvalue = 0.0;      // lambda
  std::vector<double> weights;  // aligned with graph.in_neighbours()
  WeightCertificate certificate;
};

// Validates: strongly connected graph, target size n with finite values > 0, lambda finite > 0
// (throws InputError with the offending value otherwise); for kPinv, num_links() <=
// kPinvMaxLinks.
WeightDesign design_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                            WeightMethod method = WeightMethod::kMinNorm);

// The raw kernels, without validation or certificate.
void min_norm_weights(const Graph& graph, std::span<const double> target, double eigenvalue,
                      std::span<double> weights_out);
std::vector<double> pinv_weights(const Graph& graph, std::span<const double> target,
                                 double eigenvalue);

// The certificate of a given weight vector.
WeightCertificate certify_weights(const Graph& graph, std::span<const double> target,
                                  double eigenvalue, std::span<const double> weights);

}  // namespace perron
