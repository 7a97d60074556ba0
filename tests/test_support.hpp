#pragma once
// Shared helpers for the test suite: seeded random graphs and small dense oracles.
#include <Eigen/Dense>
#include <algorithm>
#include <numeric>
#include <random>
#include <string>
#include <vector>

#include "perron/graph.hpp"

namespace perron::testing {

// A random strongly connected digraph: a random Hamiltonian cycle plus `extra` random links.
inline Graph random_strong_graph(int n, int extra, std::mt19937_64& rng) {
  std::vector<NodeIndex> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  std::vector<Link> links;
  std::vector<std::vector<char>> present(static_cast<std::size_t>(n), std::vector<char>(static_cast<std::size_t>(n), 0));
  auto add = [&](NodeIndex s, NodeIndex t) {
    if (s == t || present[static_cast<std::size_t>(s)][static_cast<std::size_t>(t)]) return;
    present[static_cast<std::size_t>(s)][static_cast<std::size_t>(t)] = 1;
    links.push_back({s, t});
  };
  for (int k = 0; k < n; ++k) add(order[static_cast<std::size_t>(k)], order[static_cast<std::size_t>((k + 1) % n)]);
  std::uniform_int_distribution<NodeIndex> pick(0, n - 1);
  for (int k = 0; k < extra; ++k) add(pick(rng), pick(rng));
  std::vector<std::string> ids;
  for (int i = 0; i < n; ++i) ids.push_back("a" + std::to_string(i));
  return Graph::from_links(ids, links);
}

// The 4-agent example of the theory notes: links 1->2, 2->3, 3->4, 4->1, 1->3.
inline Graph example_graph() {
  return Graph::from_links({"1", "2", "3", "4"}, std::vector<Link>{{0, 1}, {1, 2}, {2, 3}, {3, 0}, {0, 2}});
}

// Dense matrix with A(i, j) = values[k] for the link k = j -> i.
inline Eigen::MatrixXd dense(const Graph& g, const std::vector<double>& values) {
  const auto n = g.num_nodes();
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(n, n);
  const auto offsets = g.row_offsets();
  const auto nbrs = g.in_neighbours();
  for (NodeIndex i = 0; i < n; ++i) {
    for (LinkIndex k = offsets[static_cast<std::size_t>(i)]; k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      a(i, nbrs[static_cast<std::size_t>(k)]) = values[static_cast<std::size_t>(k)];
    }
  }
  return a;
}

}  // namespace perron::testing
