// Tests of perron_root / left_perron_vector. They state mathematics: Perron-Frobenius
// (A x = rho x, x > 0), Collatz-Wielandt bracketing, and closed forms where one is known
// (ring, weighted ring, K_n, two cycles sharing a path). A dense Eigen::EigenSolver is the
// independent oracle on small graphs. Every random generator is seeded.
#include "perron/perron_root.hpp"

#include <gtest/gtest.h>
#include <rapidcheck/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/generators.hpp"
#include "perron/graph.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

std::vector<std::string> make_ids(int n) { return testing::numbered_ids(n, "a"); }

Graph random_strong_graph(int n, int extra, std::mt19937_64& rng) {
  return testing::random_strong_graph(n, extra, rng, "a");
}

Graph ring(int n) {
  std::vector<Link> links;
  for (int i = 0; i < n; ++i) links.push_back({i, (i + 1) % n});
  return Graph::from_links(make_ids(n), links);
}

// Dense A with A(i, j) = weight of link j -> i, read from the links (not from the CSR walk used
// by the solver).
Eigen::MatrixXd dense(const Graph& g, const std::vector<double>& w) {
  const auto n = g.num_nodes();
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(n, n);
  const auto links = g.links();
  for (std::size_t k = 0; k < links.size(); ++k) {
    a(links[k].target, links[k].source) = w.empty() ? 1.0 : w[k];
  }
  return a;
}

struct Oracle {
  double root;
  Eigen::VectorXd vector;  // positive, unit 2-norm
};

Oracle dense_oracle(const Eigen::MatrixXd& a) {
  Eigen::EigenSolver<Eigen::MatrixXd> es(a);
  Eigen::Index best = 0;
  es.eigenvalues().real().maxCoeff(&best);  // the Perron root has the largest real part
  Eigen::VectorXcd z = es.eigenvectors().col(best);
  Eigen::Index big = 0;
  z.cwiseAbs().maxCoeff(&big);
  z *= std::conj(z(big)) / std::abs(z(big));
  Eigen::VectorXd x = z.real();
  x /= x.norm();
  return {es.eigenvalues()(best).real(), x};
}

std::vector<double> random_weights(const Graph& g, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(0.1, 10.0);
  std::vector<double> w(static_cast<std::size_t>(g.num_links()));
  for (double& e : w) e = u(rng);
  return w;
}

void expect_matches_oracle(const Graph& g, const std::vector<double>& w, const std::string& what) {
  SCOPED_TRACE(what);
  const PerronResult r = perron_root(g, w);
  const Oracle o = dense_oracle(dense(g, w));
  ASSERT_TRUE(r.converged) << "gap " << r.relative_gap() << " after " << r.iterations;
  EXPECT_LE(r.relative_gap(), 1e-12);
  EXPECT_NEAR(r.root, o.root, 1e-10 * o.root);
  // Collatz-Wielandt bracket (slack for the oracle's own rounding).
  EXPECT_LE(r.lower_bound, o.root * (1 + 1e-12));
  EXPECT_GE(r.upper_bound, o.root * (1 - 1e-12));
  EXPECT_LE(r.lower_bound, r.root);
  EXPECT_GE(r.upper_bound, r.root);
  ASSERT_EQ(r.vector.size(), static_cast<std::size_t>(g.num_nodes()));
  double norm2 = 0.0;
  for (std::size_t i = 0; i < r.vector.size(); ++i) {
    EXPECT_GT(r.vector[i], 0.0);
    EXPECT_NEAR(r.vector[i], o.vector(static_cast<Eigen::Index>(i)), 1e-8);
    norm2 += r.vector[i] * r.vector[i];
  }
  EXPECT_NEAR(norm2, 1.0, 1e-13);
  EXPECT_EQ(r.primitive, graph_period(g) == 1);
}

TEST(PerronRoot, MatchesDenseOracleOnRandomStronglyConnectedDigraphs) {
  for (std::uint64_t seed = 1; seed <= 50; ++seed) {
    std::mt19937_64 rng(seed);
    const int n = std::uniform_int_distribution<int>(3, 200)(rng);
    // From a bare Hamiltonian cycle (imprimitive) to ~4 extra links per node.
    const int extra = std::uniform_int_distribution<int>(0, 4 * n)(rng);
    const Graph g = random_strong_graph(n, extra, rng);
    expect_matches_oracle(g, {}, "unweighted seed " + std::to_string(seed));
    expect_matches_oracle(g, random_weights(g, rng), "weighted seed " + std::to_string(seed));
  }
}

TEST(PerronRoot, PeriodicGraphsWithLargeClasses) {
  // Layered graph with period 3: every link goes from layer r to layer r+1 mod 3, so the
  // spectrum is invariant under rotation by 2 pi / 3 and power iteration on A would oscillate.
  for (std::uint64_t seed = 1; seed <= 10; ++seed) {
    std::mt19937_64 rng(100 + seed);
    const int layer = 20, n = 3 * layer;
    std::set<std::pair<NodeIndex, NodeIndex>> seen;
    std::vector<Link> links;
    std::uniform_int_distribution<int> pick(0, layer - 1);
    for (int r = 0; r < 3; ++r) {
      for (int a = 0; a < layer; ++a) {  // a ring through the layers keeps it strongly connected
        const NodeIndex s = r * layer + a;
        const NodeIndex t = r == 2 ? static_cast<NodeIndex>((a + 1) % layer) : (r + 1) * layer + a;
        seen.insert({s, t});
        links.push_back({s, t});
      }
      for (int e = 0; e < 3 * layer; ++e) {
        const NodeIndex s = r * layer + pick(rng), t = ((r + 1) % 3) * layer + pick(rng);
        if (seen.insert({s, t}).second) links.push_back({s, t});
      }
    }
    const Graph g = Graph::from_links(make_ids(n), links);
    ASSERT_EQ(graph_period(g), 3);
    expect_matches_oracle(g, {}, "layered seed " + std::to_string(seed));
    expect_matches_oracle(g, random_weights(g, rng), "layered weighted " + std::to_string(seed));
    EXPECT_FALSE(perron_root(g).primitive);
  }
}

TEST(PerronRoot, DirectedRingHasRootOneAndUniformVector) {
  const int n = 1000;
  const PerronResult r = perron_root(ring(n));
  EXPECT_TRUE(r.converged);
  EXPECT_FALSE(r.primitive);
  EXPECT_EQ(r.root, 1.0);
  EXPECT_EQ(r.lower_bound, 1.0);
  EXPECT_EQ(r.upper_bound, 1.0);
  for (double x : r.vector) EXPECT_NEAR(x, 1.0 / std::sqrt(double(n)), 1e-15);
}

TEST(PerronRoot, WeightedRingRootIsGeometricMeanOfWeights) {
  // A^n = (prod_k w_k) I on a directed cycle, so rho = (prod w)^(1/n).
  for (int n : {2, 7, 1000, 10000}) {
    std::mt19937_64 rng(static_cast<std::uint64_t>(n));
    const Graph g = ring(n);
    const std::vector<double> w = random_weights(g, rng);
    double log_sum = 0.0;
    for (double e : w) log_sum += std::log(e);
    const double rho = std::exp(log_sum / n);
    const PerronResult r = perron_root(g, w);
    EXPECT_TRUE(r.converged) << n;
    EXPECT_FALSE(r.primitive);
    EXPECT_NEAR(r.root, rho, 1e-12 * rho) << n;
    EXPECT_LE(r.relative_gap(), 1e-12);
  }
}

TEST(PerronRoot, TwoCyclesSharingAPathSolveTheirCharacteristicEquation) {
  // A ring of n plus the chord a -> b makes a second cycle of length L; no two cycles are
  // disjoint, so det(lambda I - Z) = lambda^n - lambda^(n - L) - 1 and rho is its positive root.
  struct Case {
    int n, a, b;
  };
  for (const Case c : {Case{50, 0, 25}, Case{200, 10, 7}, Case{1000, 0, 998}, Case{1000, 0, 500}}) {
    std::vector<Link> links;
    for (int i = 0; i < c.n; ++i) links.push_back({i, (i + 1) % c.n});
    links.push_back({c.a, c.b});
    const Graph g = Graph::from_links(make_ids(c.n), links);
    const int len = ((c.a - c.b) % c.n + c.n) % c.n + 1;
    const PerronResult r = perron_root(g);
    SCOPED_TRACE("n " + std::to_string(c.n) + " L " + std::to_string(len));
    EXPECT_EQ(r.primitive, std::gcd(c.n, len) == 1);
    ASSERT_TRUE(r.converged) << r.relative_gap() << " after " << r.iterations;
    const double rho = r.root;
    // f(rho) = rho^n - rho^(n-L) - 1 in scaled form: 1 - rho^-L - rho^-n = 0.
    // |f'| <= (n + L) / rho and rho carries a relative error <= the CW gap.
    EXPECT_NEAR(1.0 - std::pow(rho, -len) - std::pow(rho, -c.n), 0.0, (c.n + len) * 1e-12);
    if (c.n <= 200) expect_matches_oracle(g, {}, "oracle");
  }
}

TEST(PerronRoot, CompleteDigraphHasRootNMinusOne) {
  for (int n = 2; n <= 30; ++n) {
    std::vector<Link> links;
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        if (i != j) links.push_back({j, i});
      }
    }
    const PerronResult r = perron_root(Graph::from_links(make_ids(n), links));
    EXPECT_TRUE(r.converged);
    EXPECT_EQ(r.primitive, n >= 3);  // K_2 is a 2-cycle
    EXPECT_NEAR(r.root, n - 1.0, 1e-12 * n);
    for (double x : r.vector) EXPECT_NEAR(x, 1.0 / std::sqrt(double(n)), 1e-14);
  }
}

TEST(PerronRoot, NetworkxConventionCentralitySumsOverInLinks) {
  // The notes' 4-agent example, links j -> i: 1->2, 2->3, 3->4, 4->1, 1->3. networkx's
  // eigenvector_centrality on these edges (source -> target) satisfies
  //     rho x_i = sum over in-links j -> i of x_j,
  // checked here on the edge list itself. Cycles of lengths 4 and 3 share a path, so
  // rho^4 = rho + 1 (rho = 1.2207...).
  const std::vector<std::pair<int, int>> edges{{1, 2}, {2, 3}, {3, 4}, {4, 1}, {1, 3}};
  std::vector<Link> links;
  for (auto [j, i] : edges) links.push_back({j - 1, i - 1});
  const Graph g = Graph::from_links({"1", "2", "3", "4"}, links);
  const PerronResult r = perron_root(g);
  ASSERT_TRUE(r.converged);
  EXPECT_TRUE(r.primitive);
  // The contract is a relative CW gap <= 1e-12, so compare at that level.
  EXPECT_NEAR(std::pow(r.root, 4), r.root + 1.0, 4e-12);
  EXPECT_NEAR(r.root, 1.2207, 1e-4);
  std::vector<double> in_sum(4, 0.0);
  for (auto [j, i] : edges)
    in_sum[static_cast<std::size_t>(i - 1)] += r.vector[static_cast<std::size_t>(j - 1)];
  for (std::size_t i = 0; i < 4; ++i)
    EXPECT_NEAR(in_sum[i], r.root * r.vector[i], 1e-12 * r.root * r.vector[i]);
  // Agent 3 hears from 1 and 2, so it is the most central.
  EXPECT_EQ(std::max_element(r.vector.begin(), r.vector.end()) - r.vector.begin(), 2);
}

TEST(PerronRoot, SlowlyMixingTwoClusterGraphStillConverges) {
  // Two dense random clusters joined by one link each way: lambda_2 is close to rho, so plain
  // power iteration needs many sweeps (this exercises the Arnoldi stage).
  for (std::uint64_t seed = 1; seed <= 5; ++seed) {
    std::mt19937_64 rng(700 + seed);
    const int half = 100, n = 2 * half;
    std::set<std::pair<NodeIndex, NodeIndex>> seen;
    std::vector<Link> links;
    std::uniform_int_distribution<int> pick(0, half - 1);
    for (int c = 0; c < 2; ++c) {
      for (int a = 0; a < half; ++a) {
        const NodeIndex s = c * half + a, t = c * half + (a + 1) % half;
        seen.insert({s, t});
        links.push_back({s, t});
      }
      for (int e = 0; e < 8 * half; ++e) {
        const NodeIndex s = c * half + pick(rng), t = c * half + pick(rng);
        if (s != t && seen.insert({s, t}).second) links.push_back({s, t});
      }
    }
    links.push_back({0, half});
    links.push_back({half, 0});
    const Graph g = Graph::from_links(make_ids(n), links);
    expect_matches_oracle(g, {}, "two clusters seed " + std::to_string(seed));
  }
}

TEST(PerronRoot, TwoNearlyIdenticalLargeClustersConverge) {
  // Two copies of one random cluster (6000 agents each), a bridge each way and two extra links
  // in the first copy: lambda_2 is close to rho and the graph is too large for the sparse-LU
  // stage, so this goes through the Arnoldi stage.
  std::mt19937_64 rng(701);
  const int half = 6000;
  std::set<std::pair<NodeIndex, NodeIndex>> seen;
  std::vector<Link> one, links;
  std::uniform_int_distribution<int> pick(0, half - 1);
  for (int a = 0; a < half; ++a) {
    seen.insert({a, (a + 1) % half});
    one.push_back({a, (a + 1) % half});
  }
  for (int e = 0; e < 4 * half; ++e) {
    const NodeIndex s = pick(rng), t = pick(rng);
    if (s != t && seen.insert({s, t}).second) one.push_back({s, t});
  }
  for (int c = 0; c < 2; ++c) {
    for (const Link l : one) links.push_back({l.source + c * half, l.target + c * half});
  }
  links.push_back({0, half});
  links.push_back({half, 0});
  for (const Link l : {Link{half / 2, half / 3}, Link{half / 3 + 1, half / 2 + 1}}) {
    if (seen.insert({l.source, l.target}).second) links.push_back(l);
  }
  const Graph g = Graph::from_links(make_ids(2 * half), links);
  const PerronResult r = perron_root(g);
  ASSERT_TRUE(r.converged) << r.relative_gap();
  std::vector<double> ax(r.vector.size(), 0.0);
  for (const Link& l : g.links()) {
    ax[static_cast<std::size_t>(l.target)] += r.vector[static_cast<std::size_t>(l.source)];
  }
  for (std::size_t i = 0; i < ax.size(); ++i) {
    ASSERT_GT(r.vector[i], 0.0);
    EXPECT_NEAR(ax[i], r.root * r.vector[i], 1e-12 * r.root * r.vector[i]);
  }
}

TEST(PerronRoot, LargeRandomGraphCertifiesItself) {
  std::mt19937_64 rng(4242);
  const int n = 100000;
  const Graph g = random_strong_graph(n, 4 * n, rng);
  const PerronResult r = perron_root(g);
  EXPECT_TRUE(r.converged);
  EXPECT_LE(r.relative_gap(), 1e-12);
  EXPECT_TRUE(r.primitive);
  // The eigen-equation residual, componentwise, recomputed from the link list.
  std::vector<double> ax(static_cast<std::size_t>(n), 0.0);
  for (const Link& l : g.links())
    ax[static_cast<std::size_t>(l.target)] += r.vector[static_cast<std::size_t>(l.source)];
  double worst = 0.0;
  for (std::size_t i = 0; i < ax.size(); ++i) {
    ASSERT_GT(r.vector[i], 0.0);
    worst = std::max(worst, std::abs(ax[i] - r.root * r.vector[i]) / (r.root * r.vector[i]));
  }
  EXPECT_LE(worst, 1e-12);
}

TEST(PerronRoot, SingleAgentHasRootZero) {
  const PerronResult r = perron_root(Graph::from_links({"solo"}, std::vector<Link>{}));
  EXPECT_EQ(r.root, 0.0);
  ASSERT_EQ(r.vector.size(), 1u);
  EXPECT_EQ(r.vector[0], 1.0);
  EXPECT_TRUE(r.converged);
}

TEST(LeftPerronVector, SolvesTransposedEquationAndIsScaledAgainstRight) {
  for (std::uint64_t seed = 1; seed <= 20; ++seed) {
    std::mt19937_64 rng(300 + seed);
    const int n = std::uniform_int_distribution<int>(3, 150)(rng);
    const Graph g = random_strong_graph(n, std::uniform_int_distribution<int>(0, 3 * n)(rng), rng);
    const std::vector<double> w = random_weights(g, rng);
    const PerronResult right = perron_root(g, w);
    const PerronResult left = left_perron_vector(g, w, right.vector);
    ASSERT_TRUE(left.converged);
    EXPECT_NEAR(left.root, right.root, 1e-11 * right.root);
    // (y^T A)_j = sum over links j -> i of w y_i, straight from the link list.
    std::vector<double> ya(static_cast<std::size_t>(n), 0.0);
    const auto links = g.links();
    for (std::size_t k = 0; k < links.size(); ++k) {
      ya[static_cast<std::size_t>(links[k].source)] +=
          w[k] * left.vector[static_cast<std::size_t>(links[k].target)];
    }
    double dot = 0.0;
    for (std::size_t j = 0; j < ya.size(); ++j) {
      EXPECT_GT(left.vector[j], 0.0);
      EXPECT_NEAR(ya[j], right.root * left.vector[j], 1e-11 * right.root * left.vector[j]);
      dot += left.vector[j] * right.vector[j];
    }
    EXPECT_NEAR(dot, 1.0, 1e-13);
    // The dense oracle's left vector (right eigenvector of A^T), scaled the same way.
    const Oracle o = dense_oracle(dense(g, w).transpose());
    const double scale =
        1.0 / o.vector.dot(Eigen::Map<const Eigen::VectorXd>(right.vector.data(), n));
    for (int j = 0; j < n; ++j) {
      EXPECT_NEAR(left.vector[static_cast<std::size_t>(j)], scale * o.vector(j), 1e-8 * scale);
    }
  }
}

TEST(PerronRootErrors, InvalidInputThrowsInputErrorNamingTheValue) {
  const Graph g = ring(4);
  auto message = [&](auto&& f) {
    try {
      f();
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("no InputError");
  };
  EXPECT_NE(message([&] {
              perron_root(g, std::vector<double>{1, 2, 3});
            }).find("3"),
            std::string::npos);
  const std::string neg = message([&] { perron_root(g, std::vector<double>{1, -2, 1, 1}); });
  EXPECT_NE(neg.find("-2"), std::string::npos) << neg;
  // weights[1] is the second CSR entry: row 1 (agent a1) hears a0, i.e. the link a0 -> a1.
  EXPECT_NE(neg.find("'a0' -> 'a1'"), std::string::npos) << neg;
  const std::string nan = message([&] { perron_root(g, std::vector<double>{1, 1, NAN, 1}); });
  EXPECT_NE(nan.find("nan"), std::string::npos) << nan;
  EXPECT_THROW(perron_root(g, std::vector<double>{1, 1, 1, 0}), InputError);
  EXPECT_THROW(perron_root(g, std::vector<double>{1, 1, 1, INFINITY}), InputError);
  // A path is not strongly connected.
  const Graph path = Graph::from_links(make_ids(3), std::vector<Link>{{0, 1}, {1, 2}});
  EXPECT_NE(message([&] { perron_root(path); }).find("not strongly connected"), std::string::npos);
  EXPECT_THROW(left_perron_vector(path, {}, std::vector<double>{1, 1, 1}), InputError);
  EXPECT_THROW(left_perron_vector(g, {}, std::vector<double>{1, 1, 1}), InputError);
  EXPECT_THROW(left_perron_vector(g, {}, std::vector<double>{1, 1, 0, 1}), InputError);
  PerronOptions bad;
  bad.tolerance = -1;
  EXPECT_THROW(perron_root(g, {}, bad), InputError);
  bad.tolerance = 1e-12;
  bad.max_iterations = 0;
  EXPECT_THROW(perron_root(g, {}, bad), InputError);
}

TEST(PerronRoot, NonConvergenceIsAValueNotAnException) {
  // One power step cannot certify a random graph to 1e-12.
  std::mt19937_64 rng(9);
  const Graph g = random_strong_graph(500, 2000, rng);
  PerronOptions o;
  o.max_iterations = 1;
  PerronResult r;
  ASSERT_NO_THROW(r = perron_root(g, {}, o));
  EXPECT_FALSE(r.converged);
  EXPECT_LE(r.lower_bound, r.upper_bound);
  // The bracket is still a valid certificate.
  const Oracle oracle = dense_oracle(dense(g, {}));
  EXPECT_LE(r.lower_bound, oracle.root * (1 + 1e-12));
  EXPECT_GE(r.upper_bound, oracle.root * (1 - 1e-12));
}

}  // namespace
}  // namespace perron

namespace perron {
namespace {

// Skipping the connectivity check (for callers that established it) changes nothing else.
TEST(PerronRoot, SkippingTheConnectivityCheckGivesTheSameResult) {
  std::mt19937_64 rng(77);
  const Graph g = testing::random_strong_graph(3000, 9000, rng);
  PerronOptions unchecked;
  unchecked.check_strong_connectivity = false;
  const PerronResult a = perron_root(g), b = perron_root(g, {}, unchecked);
  EXPECT_EQ(a.root, b.root);
  EXPECT_EQ(a.vector, b.vector);
  EXPECT_EQ(a.iterations, b.iterations);
}

}  // namespace
}  // namespace perron

// ---- Hard spectra: nearly imprimitive and slowly mixing graphs (issue 6) --------------------
namespace perron {
namespace {

// A directed ring 0 -> 1 -> ... -> n-1 -> 0 plus the chord a -> b.
Graph ring_with_chord(int n, int a, int b) {
  std::vector<Link> links;
  for (int i = 0; i < n; ++i) links.push_back({i, (i + 1) % n});
  links.push_back({a, b});
  return Graph::from_links(make_ids(n), links);
}

// Bidirectional star: centre `centre` and `leaves` leaves (the other ids).
Graph star(int leaves, int centre) {
  std::vector<Link> links;
  for (int i = 0; i <= leaves; ++i) {
    if (i == centre) continue;
    links.push_back({centre, i});
    links.push_back({i, centre});
  }
  return Graph::from_links(make_ids(leaves + 1), links);
}

// The Collatz-Wielandt bracket of the returned vector, recomputed from the link list (not from
// the solver's CSR loops): an independent certificate of rho.
std::pair<double, double> recomputed_bracket(const Graph& g, const std::vector<double>& x) {
  std::vector<double> ax(x.size(), 0.0);
  for (const Link& l : g.links()) {
    ax[static_cast<std::size_t>(l.target)] += x[static_cast<std::size_t>(l.source)];
  }
  double lo = INFINITY, hi = 0.0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    lo = std::min(lo, ax[i] / x[i]);
    hi = std::max(hi, ax[i] / x[i]);
  }
  return {lo, hi};
}

// The reported root lies inside a bracket of relative width <= 1e-10 that the test certifies
// itself; returns the root.
double expect_certified(const Graph& g, const std::string& what) {
  SCOPED_TRACE(what);
  const PerronResult r = perron_root(g);
  EXPECT_TRUE(r.converged) << "gap " << r.relative_gap() << " after " << r.iterations;
  EXPECT_EQ(r.vector.size(), static_cast<std::size_t>(g.num_nodes()));
  for (double x : r.vector) {
    if (!(x > 0.0)) {
      ADD_FAILURE() << "vector entry " << x << " is not positive";
      return r.root;
    }
  }
  const auto [lo, hi] = recomputed_bracket(g, r.vector);
  // The test's own rounding (a sum per row) may differ from the solver's by a few ulps.
  const double slack = 1e-14 * hi;
  EXPECT_LE(lo, r.root + slack);
  EXPECT_GE(hi, r.root - slack);
  EXPECT_LE(hi - lo, 1e-10 * hi) << "[" << lo << ", " << hi << "]";
  return r.root;
}

// Issue 6: these exited 0 with rho = 1.5 (true 1.0000347...) or took minutes. The chord 0 -> 2
// closes a cycle of length n - 1 beside the ring's n: primitive, but every eigenvalue lies near
// the circle |z| = rho. Closed form: no two cycles are disjoint, so
//     det(lambda I - Z) = lambda^n - lambda^(n - L) - 1,  L = n - 1.
TEST(PerronRootHard, LongRingWithOneChordMatchesItsCharacteristicEquation) {
  for (const int n : {20000, 100000}) {
    const Graph g = ring_with_chord(n, 0, 2);
    const double rho = expect_certified(g, "ring " + std::to_string(n));
    const int len = n - 1;
    // f(rho) = 1 - rho^-L - rho^-n; |f'(rho)| ~ (n + L) / rho, so a relative error e in rho
    // shows as ~(n + L) e in f.
    EXPECT_NEAR(1.0 - std::pow(rho, -len) - std::pow(rho, -n), 0.0, (n + len) * 1e-12) << n;
  }
}

TEST(PerronRootHard, BidirectionalStarHasRootSqrtLeaves) {
  // Z^2 restricted to the leaves is the all-ones matrix J (rank one), on the centre it is
  // [leaves]: rho = sqrt(leaves). The centre first (class of agent 0 is the centre) and last.
  for (const int leaves : {100000, 199999}) {
    for (const int centre : {0, leaves}) {
      const double rho =
          expect_certified(star(leaves, centre),
                           "star " + std::to_string(leaves) + " centre " + std::to_string(centre));
      EXPECT_NEAR(rho, std::sqrt(double(leaves)), 1e-10 * rho);
    }
  }
}

TEST(PerronRootHard, FeedersConvergeInsideACertifiedBracket) {
  // Feeders: a bipartite tree plus n/20 one-way chords. -rho is nearly an eigenvalue (the Perron
  // vector is localised on a hub, where the graph looks bipartite), and the vector spans ~20
  // decades, so every component must be accurate to relative precision. Issue 6: at 10^5 agents
  // the old solver exited 0 with rho = 3.2747 (true 3.005893..., scipy).
  for (const std::uint64_t seed : {1u, 2u}) {
    GeneratorOptions o;
    o.family = GraphFamily::kFeeder;
    o.nodes = 20000;
    o.seed = seed;
    expect_certified(generate_graph(o), "feeder seed " + std::to_string(seed));
  }
}

TEST(PerronRootHard, LargeRandomGraphsStayOnTheFastPath) {
  GeneratorOptions o;
  o.family = GraphFamily::kRandom;
  o.nodes = 200000;
  o.degree = 5;
  const Graph g = generate_graph(o);
  expect_certified(g, "random 2e5");
  // Power iteration alone (no factorisation, no Krylov space): a few tens of sweeps.
  EXPECT_LE(perron_root(g).iterations, 100);
}

// The property: on small graphs of every hard family, the reported rho lies inside a certified
// bracket of relative width <= 1e-10 and agrees with a dense eigen-solver.
RC_GTEST_PROP(PerronRootProperty, CertifiedAndEqualToTheDenseOracle, ()) {
  const int family = *rc::gen::inRange(0, 5);
  const int n = *rc::gen::inRange(3, 160);
  const auto seed = *rc::gen::inRange<std::uint64_t>(1, 1u << 30);
  Graph g;
  std::string what;
  switch (family) {
    case 0: {
      GeneratorOptions o;
      o.family = GraphFamily::kFeeder;
      o.nodes = n;
      o.seed = seed;
      g = generate_graph(o);
      what = "feeder";
      break;
    }
    case 1: {
      const int b = *rc::gen::inRange(2, n);  // 0 -> 1 is a ring link already
      g = ring_with_chord(n, 0, b);
      what = "ring with chord 0 -> " + std::to_string(b);
      break;
    }
    case 2:
      g = star(n - 1, *rc::gen::inRange(0, n));
      what = "star";
      break;
    case 3: {
      GeneratorOptions o;
      o.family = GraphFamily::kRandom;
      o.nodes = n;
      o.degree = *rc::gen::inRange(1, std::min(n - 1, 6));
      o.seed = seed;
      g = generate_graph(o);
      what = "random";
      break;
    }
    default: {
      GeneratorOptions o;
      o.family = GraphFamily::kSmallWorld;
      o.nodes = n;
      o.degree = *rc::gen::inRange(1, std::min(n - 1, 4));
      o.seed = seed;
      g = generate_graph(o);
      what = "small world";
      break;
    }
  }
  RC_TAG(what);
  const PerronResult r = perron_root(g);
  RC_ASSERT(r.converged);
  const auto [lo, hi] = recomputed_bracket(g, r.vector);
  RC_ASSERT(lo <= r.root * (1 + 1e-14));
  RC_ASSERT(hi >= r.root * (1 - 1e-14));
  RC_ASSERT(hi - lo <= 1e-10 * hi);
  const Oracle o = dense_oracle(dense(g, {}));
  RC_ASSERT(std::abs(r.root - o.root) <= 1e-10 * o.root);
  if (family == 2) RC_ASSERT(std::abs(r.root - std::sqrt(double(n - 1))) <= 1e-10 * r.root);
}

// Issue 6: graph_period of a lone agent was 0, and perron_root took `% period` with the
// connectivity check off; a graph that is not strongly connected then left agents without a
// cyclic class (out-of-range indices). Both are now clear errors or defined values.
TEST(PerronRoot, SkippedConnectivityCheckOnABadGraphIsAClearError) {
  PerronOptions unchecked;
  unchecked.check_strong_connectivity = false;
  // A path: no cycle at all (period 0 before).
  const Graph path = Graph::from_links(make_ids(3), std::vector<Link>{{0, 1}, {1, 2}});
  const InputError e = testing::expect_input_error([&] { perron_root(path, {}, unchecked); });
  EXPECT_NE(std::string(e.what()).find("not strongly connected"), std::string::npos) << e.what();
  // Agent 2 hears agent 0 but no agent hears agent 2: 2 gets no cyclic class from agent 0
  // (out-of-range indices before).
  const Graph tail = Graph::from_links(make_ids(3), std::vector<Link>{{0, 1}, {1, 0}, {0, 2}});
  EXPECT_THROW(perron_root(tail, {}, unchecked), InputError);
  // A lone agent: period 1 by definition, root 0, not primitive (A = [0] is nilpotent).
  const Graph solo = Graph::from_links({"solo"}, std::vector<Link>{});
  const PerronResult r = perron_root(solo, {}, unchecked);
  EXPECT_TRUE(r.converged);
  EXPECT_FALSE(r.primitive);
  EXPECT_EQ(r.root, 0.0);
}

TEST(PerronRoot, ConvergedRootRefusesAnUnconvergedResult) {
  std::mt19937_64 rng(9);
  const Graph g = random_strong_graph(500, 2000, rng);
  PerronOptions o;
  o.max_iterations = 1;
  const PerronResult r = perron_root(g, {}, o);
  ASSERT_FALSE(r.converged);
  try {
    converged_root(r, "Perron root of g");
    ADD_FAILURE() << "an unconverged root was returned";
  } catch (const RunFailure& e) {
    EXPECT_NE(std::string(e.what()).find("Perron root of g did not converge"), std::string::npos)
        << e.what();
  }
  const PerronResult ok = perron_root(g);
  ASSERT_TRUE(ok.converged);
  EXPECT_EQ(converged_root(ok), ok.root);
}

}  // namespace
}  // namespace perron
