#pragma once
// Perron root and vector of a non-negative irreducible matrix A stored on a graph's pattern:
// A_ij = weights[k] for the link k = (j -> i) (or 1 when `weights` is empty, i.e. A = Z).
//
// Certificate: for any positive x the Collatz-Wielandt bounds
//     min_i (Ax)_i / x_i  <=  rho(A)  <=  max_i (Ax)_i / x_i
// bracket the root; the result reports them for the returned vector. The method converges on
// imprimitive graphs (a directed ring has period n and plain power iteration on A oscillates),
// nearly imprimitive ones (a ring with one chord, a feeder) and slowly mixing ones: see
// perron_root.cc for the iterations used. Eigen is its only dependency.
#include <span>
#include <string>
#include <vector>

#include "perron/graph.hpp"

namespace perron {

struct PerronOptions {
  double tolerance = 1e-12;  // stop when (upper - lower) <= tolerance * upper
  // One budget shared by every stage: operator applications (power and Arnoldi steps) plus
  // sparse solves (Noda steps) together never exceed it.
  int max_iterations = 200000;
  // Set to false only when the caller has already established strong connectivity (e.g. from
  // strongly_connected_components): the check costs an O(n + m) pass, a third of the solve on
  // a well-mixing 10^6-agent graph. On a graph that is not strongly connected the result is
  // then meaningless.
  bool check_strong_connectivity = true;
  // Throws InputError naming the violated constraint.
  void validate() const;
};

struct PerronResult {
  double root = 0.0;           // estimate of rho(A), inside [lower_bound, upper_bound]
  std::vector<double> vector;  // positive, unit 2-norm, graph node order (right vector: Ax = rho x)
  double lower_bound = 0.0;    // Collatz-Wielandt bounds of `vector`
  double upper_bound = 0.0;
  int iterations = 0;
  bool converged = false;  // relative gap <= tolerance; never use `root` when false
  bool primitive = false;  // graph period == 1 and n >= 2 (a lone agent, A = [0], is nilpotent)
  double relative_gap() const {
    return upper_bound > 0 ? (upper_bound - lower_bound) / upper_bound : 0.0;
  }
};

// Right Perron vector: (A x)_i = sum_{k in row i} weights[k] x_{in_neighbours[k]}.
// Requires a strongly connected graph (throws InputError otherwise) and, when given, weights
// of size num_links(), all finite and > 0.
PerronResult perron_root(const Graph& graph, std::span<const double> weights = {},
                         const PerronOptions& options = {});

// The root of a result that converged; throws RunFailure otherwise, naming `what` (e.g. "Perron
// root of the graph"), the bracket and the relative gap reached. For callers that cannot go on
// without the value (a default eigenvalue lambda = rho(Z), for instance).
double converged_root(const PerronResult& result, const std::string& what = "Perron root");

// Left Perron vector y (y^T A = rho y^T), positive, scaled so that y . right = 1 for the given
// right vector (so that the leaderless consensus value of x' = (A/rho - I) x is
// right * (y . x0)).
PerronResult left_perron_vector(const Graph& graph, std::span<const double> weights,
                                std::span<const double> right, const PerronOptions& options = {});

}  // namespace perron
