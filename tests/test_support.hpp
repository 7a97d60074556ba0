#pragma once
// Shared helpers for the test suite: seeded random graphs and small dense oracles.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "perron/error.hpp"
#include "perron/graph.hpp"

namespace perron::testing {

inline std::vector<std::string> numbered_ids(int n, const std::string& prefix = "a") {
  std::vector<std::string> ids;
  ids.reserve(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) ids.push_back(prefix + std::to_string(i));
  return ids;
}

// A random strongly connected digraph: a random Hamiltonian cycle plus up to `extra` random
// links (repeats and self-loops are drawn and dropped). Ids are prefix + index.
inline Graph random_strong_graph(int n, int extra, std::mt19937_64& rng,
                                 const std::string& prefix = "a") {
  std::vector<NodeIndex> perm(static_cast<std::size_t>(n));
  std::iota(perm.begin(), perm.end(), 0);
  std::shuffle(perm.begin(), perm.end(), rng);
  std::set<std::pair<NodeIndex, NodeIndex>> seen;
  std::vector<Link> links;
  for (int i = 0; i < n; ++i) {
    const Link l{perm[static_cast<std::size_t>(i)], perm[static_cast<std::size_t>((i + 1) % n)]};
    if (seen.insert({l.source, l.target}).second) links.push_back(l);
  }
  std::uniform_int_distribution<NodeIndex> node(0, n - 1);
  const long long max_links = static_cast<long long>(n) * (n - 1);
  for (int e = 0; e < extra && static_cast<long long>(links.size()) < max_links; ++e) {
    const NodeIndex s = node(rng), t = node(rng);
    if (s != t && seen.insert({s, t}).second) links.push_back({s, t});
  }
  return Graph::from_links(numbered_ids(n, prefix), links);
}

// Runs `f`, which must throw InputError, and returns the error (a test failure otherwise).
template <typename F>
InputError expect_input_error(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e;
  }
  ADD_FAILURE() << "expected InputError";
  return InputError("none");
}

// The 4-agent example of the theory notes: links 1->2, 2->3, 3->4, 4->1, 1->3.
inline Graph example_graph() {
  return Graph::from_links({"1", "2", "3", "4"},
                           std::vector<Link>{{0, 1}, {1, 2}, {2, 3}, {3, 0}, {0, 2}});
}

// Dense matrix with A(i, j) = values[k] for the link k = j -> i.
inline Eigen::MatrixXd dense(const Graph& g, const std::vector<double>& values) {
  const auto n = g.num_nodes();
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(n, n);
  const auto offsets = g.row_offsets();
  const auto nbrs = g.in_neighbours();
  for (NodeIndex i = 0; i < n; ++i) {
    for (LinkIndex k = offsets[static_cast<std::size_t>(i)];
         k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      a(i, nbrs[static_cast<std::size_t>(k)]) = values[static_cast<std::size_t>(k)];
    }
  }
  return a;
}

}  // namespace perron::testing
