// Strong components and the period, each checked against an independent, obviously-correct
// oracle on small random graphs, plus the large and degenerate shapes that break naive code.
#include "perron/connectivity.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <deque>
#include <map>
#include <numeric>
#include <random>
#include <regex>
#include <set>
#include <string>
#include <vector>

#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

std::vector<std::string> numbered_ids(int n) { return testing::numbered_ids(n, "v"); }

// Out-adjacency lists (j -> i) from the graph, built without the library's transpose.
std::vector<std::vector<NodeIndex>> out_lists(const Graph& g) {
  std::vector<std::vector<NodeIndex>> out(static_cast<std::size_t>(g.num_nodes()));
  for (const Link& l : g.links()) out[static_cast<std::size_t>(l.source)].push_back(l.target);
  return out;
}

// reach[s][t]: t is reachable from s along links (s reaches itself).
std::vector<std::vector<char>> reachability(const Graph& g) {
  const auto out = out_lists(g);
  const auto n = out.size();
  std::vector<std::vector<char>> reach(n, std::vector<char>(n, 0));
  for (std::size_t s = 0; s < n; ++s) {
    std::deque<NodeIndex> queue{static_cast<NodeIndex>(s)};
    reach[s][s] = 1;
    while (!queue.empty()) {
      const auto v = static_cast<std::size_t>(queue.front());
      queue.pop_front();
      for (NodeIndex w : out[v]) {
        if (!reach[s][static_cast<std::size_t>(w)]) {
          reach[s][static_cast<std::size_t>(w)] = 1;
          queue.push_back(w);
        }
      }
    }
  }
  return reach;
}

bool reaches(const Graph& g, NodeIndex from, NodeIndex to) {
  return reachability(g)[static_cast<std::size_t>(from)][static_cast<std::size_t>(to)] != 0;
}

Graph random_digraph(int n, double density, std::mt19937_64& rng) {
  std::bernoulli_distribution coin(density);
  std::vector<Link> links;
  for (NodeIndex s = 0; s < n; ++s) {
    for (NodeIndex t = 0; t < n; ++t) {
      if (s != t && coin(rng)) links.push_back({s, t});
    }
  }
  std::shuffle(links.begin(), links.end(), rng);
  return Graph::from_links(numbered_ids(n), links);
}

Graph ring(int n) {
  std::vector<Link> links;
  for (NodeIndex i = 0; i < n; ++i) links.push_back({i, static_cast<NodeIndex>((i + 1) % n)});
  return Graph::from_links(numbered_ids(n), links);
}

// Two partitions are equal when "same component" agrees for every pair; the labels may differ.
void expect_same_partition(const StrongComponents& c, const std::vector<std::vector<char>>& reach) {
  const auto n = reach.size();
  ASSERT_EQ(c.component.size(), n);
  std::set<NodeIndex> labels(c.component.begin(), c.component.end());
  EXPECT_EQ(static_cast<NodeIndex>(labels.size()), c.count);
  for (NodeIndex label : labels) {
    EXPECT_GE(label, 0);
    EXPECT_LT(label, c.count);
  }
  for (std::size_t a = 0; a < n; ++a) {
    for (std::size_t b = 0; b < n; ++b) {
      const bool oracle = reach[a][b] && reach[b][a];
      ASSERT_EQ(c.component[a] == c.component[b], oracle) << "nodes " << a << ", " << b;
    }
  }
}

TEST(Connectivity, TarjanMatchesBfsOracle) {
  for (std::uint64_t seed = 1; seed <= 50; ++seed) {
    std::mt19937_64 rng(seed);
    const int n = 1 + static_cast<int>(rng() % 30);
    // Sparse graphs have many components, dense ones few: vary the density per seed.
    const double density = std::uniform_real_distribution<double>(0.0, 3.0 / n)(rng);
    const Graph g = random_digraph(n, density, rng);
    SCOPED_TRACE("seed " + std::to_string(seed));
    expect_same_partition(strongly_connected_components(g), reachability(g));
  }
}

TEST(Connectivity, LargeRingIsOneComponentWithoutStackOverflow) {
  const Graph g = ring(1000000);
  const StrongComponents c = strongly_connected_components(g);
  EXPECT_EQ(c.count, 1);
  EXPECT_TRUE(c.strongly_connected());
  EXPECT_NO_THROW(require_strongly_connected(g, "ring.csv"));
  EXPECT_EQ(graph_period(g), 1000000);
}

TEST(Connectivity, LargePathHasOneComponentPerNode) {
  const int n = 1000000;
  std::vector<Link> links;
  for (NodeIndex i = 0; i + 1 < n; ++i) links.push_back({i, i + 1});
  const Graph g = Graph::from_links(numbered_ids(n), links);
  const StrongComponents c = strongly_connected_components(g);
  EXPECT_EQ(c.count, n);
}

TEST(Connectivity, SmallPathHasNComponents) {
  for (int n = 1; n <= 6; ++n) {
    std::vector<Link> links;
    for (NodeIndex i = 0; i + 1 < n; ++i) links.push_back({i, i + 1});
    const Graph g = Graph::from_links(numbered_ids(n), links);
    const StrongComponents c = strongly_connected_components(g);
    EXPECT_EQ(c.count, n);
    expect_same_partition(c, reachability(g));
  }
}

// "agent X cannot reach agent Y" must name a pair that really cannot reach.
void expect_true_unreachable_pair(const Graph& g) {
  const StrongComponents c = strongly_connected_components(g);
  const std::string text = describe_components(g, c);
  EXPECT_NE(text.find(std::to_string(c.count) + " strongly connected components"),
            std::string::npos)
      << text;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(text, m, std::regex("agent (\\S+) cannot reach agent (\\S+)")))
      << text;
  const auto from = g.find(m[1].str());
  const auto to = g.find(m[2].str());
  ASSERT_TRUE(from && to) << text;
  EXPECT_FALSE(reaches(g, *from, *to)) << text;
}

TEST(Connectivity, DescribeComponentsNamesMembersAndAnUnreachablePair) {
  // Two rings {a,b} and {c,d} joined by b -> c: c and d cannot get back to a or b.
  const Graph g = Graph::from_links({"a", "b", "c", "d"},
                                    std::vector<Link>{{0, 1}, {1, 0}, {2, 3}, {3, 2}, {1, 2}});
  const StrongComponents c = strongly_connected_components(g);
  ASSERT_EQ(c.count, 2);
  const std::string text = describe_components(g, c);
  EXPECT_TRUE(text.find("{a,b}") != std::string::npos || text.find("{b,a}") != std::string::npos)
      << text;
  EXPECT_TRUE(text.find("{c,d}") != std::string::npos || text.find("{d,c}") != std::string::npos)
      << text;
  expect_true_unreachable_pair(g);
}

TEST(Connectivity, DescribedPairIsUnreachableOnRandomGraphs) {
  for (std::uint64_t seed = 100; seed < 150; ++seed) {
    std::mt19937_64 rng(seed);
    const int n = 2 + static_cast<int>(rng() % 25);
    const Graph g =
        random_digraph(n, std::uniform_real_distribution<double>(0.0, 2.0 / n)(rng), rng);
    if (strongly_connected_components(g).strongly_connected()) continue;
    SCOPED_TRACE("seed " + std::to_string(seed));
    expect_true_unreachable_pair(g);
  }
}

TEST(Connectivity, RequireStronglyConnectedThrowsWithFile) {
  const Graph g = Graph::from_links({"a", "b"}, std::vector<Link>{{0, 1}});
  try {
    require_strongly_connected(g, "g.csv");
    FAIL() << "expected InputError";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "g.csv");
    EXPECT_NE(std::string(e.what()).find("not strongly connected"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("agent b cannot reach agent a"), std::string::npos)
        << e.what();
  }
}

// Oracle: the period is the gcd of all k <= 2n for which some closed walk of length k exists,
// i.e. A^k has a positive diagonal entry (every simple cycle has length <= n).
NodeIndex period_oracle(const Graph& g) {
  const int n = g.num_nodes();
  Eigen::MatrixXi a = Eigen::MatrixXi::Zero(n, n);
  for (const Link& l : g.links()) a(l.source, l.target) = 1;
  Eigen::MatrixXi power = Eigen::MatrixXi::Identity(n, n);
  NodeIndex period = 0;
  for (int k = 1; k <= 2 * n; ++k) {
    power = (power * a).unaryExpr([](int x) { return x > 0 ? 1 : 0; });
    if (power.diagonal().maxCoeff() > 0) period = std::gcd(period, k);
  }
  return period;
}

TEST(Connectivity, PeriodOfRingIsItsLength) {
  for (int n = 2; n <= 12; ++n) {
    EXPECT_EQ(graph_period(ring(n)), n);
    EXPECT_EQ(period_oracle(ring(n)), n);
  }
}

// Issue 6: graph_period of a lone agent returned 0 (and perron_root then took `% 0`). It has one
// cyclic class, so its period is 1 by definition; a graph without agents is an error.
TEST(Connectivity, PeriodOfASingleAgentIsOne) {
  EXPECT_EQ(graph_period(Graph::from_links({"solo"}, std::vector<Link>{})), 1);
  EXPECT_THROW(graph_period(Graph{}), InputError);
}

TEST(Connectivity, RingWithCoprimeChordIsPrimitive) {
  // Ring 0->1->...->5->0 (length 6) plus the chord 4 -> 0 closes a cycle 0..4 of length 5.
  std::vector<Link> links;
  for (NodeIndex i = 0; i < 6; ++i) links.push_back({i, static_cast<NodeIndex>((i + 1) % 6)});
  links.push_back({4, 0});
  const Graph g = Graph::from_links(numbered_ids(6), links);
  EXPECT_EQ(graph_period(g), 1);
  EXPECT_EQ(period_oracle(g), 1);
}

TEST(Connectivity, BipartiteGraphHasPeriodTwo) {
  // Complete bipartite both ways between {0,1} and {2,3,4}: every cycle alternates sides.
  std::vector<Link> links;
  for (NodeIndex a : {0, 1}) {
    for (NodeIndex b : {2, 3, 4}) {
      links.push_back({a, b});
      links.push_back({b, a});
    }
  }
  const Graph g = Graph::from_links(numbered_ids(5), links);
  EXPECT_EQ(graph_period(g), 2);
  EXPECT_EQ(period_oracle(g), 2);
}

TEST(Connectivity, PeriodMatchesMatrixPowerOracle) {
  int tested = 0;
  std::map<NodeIndex, int> periods_seen;
  for (std::uint64_t seed = 1; tested < 300 && seed < 20000; ++seed) {
    std::mt19937_64 rng(seed);
    const int n = 2 + static_cast<int>(rng() % 9);
    // Nodes get a layer mod p and links mostly go from layer l to l + 1, so that periods > 1
    // are common; an occasional off-layer link makes the period drop.
    const int p = 1 + static_cast<int>(rng() % 4);
    std::vector<int> layer(static_cast<std::size_t>(n));
    for (auto& l : layer) l = static_cast<int>(rng() % static_cast<std::uint64_t>(p));
    std::bernoulli_distribution dense(0.5), stray(0.03);
    std::vector<Link> links;
    for (NodeIndex s = 0; s < n; ++s) {
      for (NodeIndex t = 0; t < n; ++t) {
        if (s == t) continue;
        const bool on_layer =
            (layer[static_cast<std::size_t>(s)] + 1) % p == layer[static_cast<std::size_t>(t)];
        if (on_layer ? dense(rng) : stray(rng)) links.push_back({s, t});
      }
    }
    const Graph g = Graph::from_links(numbered_ids(n), links);
    if (!strongly_connected_components(g).strongly_connected()) continue;
    ++tested;
    const NodeIndex expected = period_oracle(g);
    ++periods_seen[expected];
    ASSERT_EQ(graph_period(g), expected) << "seed " << seed;
  }
  EXPECT_EQ(tested, 300);
  // The generator must actually exercise non-trivial periods.
  EXPECT_GE(periods_seen.size(), 3u);
}

}  // namespace
}  // namespace perron
