// Tests of the weight design (Lemma 1, eq. Wm): W v = lambda v with w > 0 on the links of Z.
// Every property is recomputed here from the link list, independently of the library's loops:
// the per-agent residual, positivity, rho(W) = lambda (Perron-Frobenius, dense oracle on small
// graphs, Collatz-Wielandt bracket on large ones), the minimum-norm structure (w lies in the row
// space of M, i.e. w_ij / v_j is constant along row i), agreement with the dense pinv oracle,
// and the leaderless consensus value v (u . x0). Every random generator is seeded.
#include "perron/weights.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <functional>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <unsupported/Eigen/MatrixFunctions>
#include <utility>
#include <vector>

#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph.hpp"
#include "perron/perron_root.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

std::vector<std::string> ids_for(int n) { return testing::numbered_ids(n, "B"); }

Graph strong_graph(int n, int extra, std::mt19937_64& rng) {
  return testing::random_strong_graph(n, extra, rng, "B");
}

// Targets spread over two decades (like 1/KQ for droop gains 0.1..10).
std::vector<double> random_target(int n, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> e(-1.0, 1.0);
  std::vector<double> v(static_cast<std::size_t>(n));
  for (double& x : v) x = std::pow(10.0, e(rng));
  return v;
}

// max_i |(W v)_i - lambda v_i| / (lambda v_i), summed over the link list.
double residual(const Graph& g, const std::vector<double>& v, double lambda,
                const std::vector<double>& w) {
  std::vector<double> wv(v.size(), 0.0);
  const auto links = g.links();
  for (std::size_t k = 0; k < links.size(); ++k) {
    wv[static_cast<std::size_t>(links[k].target)] +=
        w[k] * v[static_cast<std::size_t>(links[k].source)];
  }
  double worst = 0.0;
  for (std::size_t i = 0; i < v.size(); ++i) {
    worst = std::max(worst, std::abs(wv[i] - lambda * v[i]) / (lambda * v[i]));
  }
  return worst;
}

Eigen::MatrixXd dense(const Graph& g, const std::vector<double>& w) {
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(g.num_nodes(), g.num_nodes());
  const auto links = g.links();
  for (std::size_t k = 0; k < links.size(); ++k) a(links[k].target, links[k].source) = w[k];
  return a;
}

double dense_spectral_radius(const Eigen::MatrixXd& a) {
  return Eigen::EigenSolver<Eigen::MatrixXd>(a, false).eigenvalues().cwiseAbs().maxCoeff();
}

TEST(DesignWeights, MinNormSatisfiesTheDesignEquationOnRandomGraphs) {
  for (int n : {3, 10, 50, 300, 2000}) {
    for (std::uint64_t seed = 1; seed <= (n <= 300 ? 5u : 2u); ++seed) {
      std::mt19937_64 rng(1000 * static_cast<std::uint64_t>(n) + seed);
      const Graph g = strong_graph(n, std::uniform_int_distribution<int>(0, 4 * n)(rng), rng);
      const std::vector<double> v = random_target(n, rng);
      // The paper's normalisation lambda = rho(Z).
      const double lambda = perron_root(g).root;
      SCOPED_TRACE("n " + std::to_string(n) + " seed " + std::to_string(seed));
      const WeightDesign d = design_weights(g, v, lambda);
      ASSERT_EQ(d.weights.size(), static_cast<std::size_t>(g.num_links()));
      EXPECT_EQ(d.eigenvalue, lambda);
      EXPECT_EQ(d.target, v);
      EXPECT_LE(residual(g, v, lambda, d.weights), 1e-12);
      for (double w : d.weights) EXPECT_GT(w, 0.0);
      // Minimum norm: w = M^T y for some y, i.e. w_ij / v_j is the same for every j in row i.
      const auto links = g.links();
      for (std::size_t k = 1; k < links.size(); ++k) {
        if (links[k].target != links[k - 1].target) continue;
        const double a = d.weights[k] / v[static_cast<std::size_t>(links[k].source)];
        const double b = d.weights[k - 1] / v[static_cast<std::size_t>(links[k - 1].source)];
        EXPECT_NEAR(a, b, 1e-13 * a);
      }
      // Perron-Frobenius: the positive eigenvector v pins lambda as rho(W).
      if (n <= 300) {
        EXPECT_NEAR(dense_spectral_radius(dense(g, d.weights)), lambda, 1e-10 * lambda);
      }
      const WeightCertificate& c = d.certificate;
      EXPECT_LE(c.perron_lower, lambda * (1 + 1e-15));
      EXPECT_GE(c.perron_upper, lambda * (1 - 1e-15));
      EXPECT_LE(c.perron_upper - c.perron_lower, 1e-12 * c.perron_upper);
      EXPECT_NEAR(c.perron_root, lambda, 1e-12 * lambda);
      EXPECT_LE(c.max_residual, 1e-12);
      EXPECT_EQ(c.min_weight, *std::min_element(d.weights.begin(), d.weights.end()));
    }
  }
}

TEST(DesignWeights, PinvOracleAgreesWithClosedForm) {
  for (std::uint64_t seed = 1; seed <= 20; ++seed) {
    std::mt19937_64 rng(50 + seed);
    const int n = std::uniform_int_distribution<int>(3, 250)(rng);
    const int extra = std::uniform_int_distribution<int>(0, std::min(3 * n, 1000 - n))(rng);
    const Graph g = strong_graph(n, extra, rng);
    ASSERT_LE(g.num_links(), 1000);
    const std::vector<double> v = random_target(n, rng);
    const double lambda = std::uniform_real_distribution<double>(0.1, 10.0)(rng);
    const std::vector<double> p = pinv_weights(g, v, lambda);
    std::vector<double> c(static_cast<std::size_t>(g.num_links()));
    min_norm_weights(g, v, lambda, c);
    ASSERT_EQ(p.size(), c.size());
    for (std::size_t k = 0; k < c.size(); ++k) EXPECT_NEAR(p[k], c[k], 1e-10 * c[k]) << k;
    const WeightDesign d = design_weights(g, v, lambda, WeightMethod::kPinv);
    EXPECT_LE(d.certificate.max_residual, 1e-12);
  }
}

TEST(DesignWeights, AnyPositiveEigenvalueWorksAndWeightsScaleLinearly) {
  std::mt19937_64 rng(77);
  const Graph g = strong_graph(40, 120, rng);
  const std::vector<double> v = random_target(40, rng);
  const WeightDesign base = design_weights(g, v, 1.0);
  for (double lambda : {1e-3, 0.5, 7.25, 1e3}) {
    const WeightDesign d = design_weights(g, v, lambda);
    EXPECT_LE(residual(g, v, lambda, d.weights), 1e-12) << lambda;
    EXPECT_NEAR(d.certificate.perron_root, lambda, 1e-12 * lambda);
    for (std::size_t k = 0; k < d.weights.size(); ++k) {
      EXPECT_NEAR(d.weights[k], lambda * base.weights[k], 1e-14 * d.weights[k]);
    }
  }
}

TEST(DesignWeights, LeftVectorAndLeaderlessConsensusValue) {
  for (std::uint64_t seed = 1; seed <= 10; ++seed) {
    std::mt19937_64 rng(900 + seed);
    const int n = std::uniform_int_distribution<int>(3, 12)(rng);
    // seed 1 is a bare directed cycle (imprimitive); the others have extra links
    const Graph g = strong_graph(n, seed == 1 ? 0 : 2 * n, rng);
    const std::vector<double> v = random_target(n, rng);
    const double lambda = std::uniform_real_distribution<double>(0.5, 3.0)(rng);
    const WeightDesign d = design_weights(g, v, lambda);
    const std::vector<double>& u = d.certificate.left_vector;
    ASSERT_EQ(u.size(), static_cast<std::size_t>(n));
    // u^T W = lambda u^T and u . v = 1.
    const Eigen::MatrixXd w = dense(g, d.weights);
    const Eigen::Map<const Eigen::VectorXd> uu(u.data(), n), vv(v.data(), n);
    const Eigen::VectorXd utw = w.transpose() * uu;
    for (int j = 0; j < n; ++j) {
      EXPECT_GT(uu(j), 0.0);
      EXPECT_NEAR(utw(j), lambda * uu(j), 1e-11 * lambda * uu(j));
    }
    EXPECT_NEAR(uu.dot(vv), 1.0, 1e-13);
    // x' = (W / lambda - I) x: every other mode has Re(mu - 1) < 0, so x(t) -> v (u . x0).
    Eigen::VectorXd x0(n);
    std::uniform_real_distribution<double> e(-5.0, 5.0);
    for (int i = 0; i < n; ++i) x0(i) = e(rng);
    const double t = 2000.0;
    const Eigen::MatrixXd l = w / lambda - Eigen::MatrixXd::Identity(n, n);
    const Eigen::MatrixXd flow = (t * l).exp();
    const Eigen::VectorXd x_inf = flow * x0;
    const Eigen::VectorXd expected = vv * uu.dot(x0);
    for (int i = 0; i < n; ++i) {
      EXPECT_NEAR(x_inf(i), expected(i), 1e-8 * (1.0 + std::abs(expected(i)))) << i;
    }
  }
}

TEST(DesignWeights, CertificateDetectsABadWeightVector) {
  std::mt19937_64 rng(5);
  const Graph g = strong_graph(30, 60, rng);
  const std::vector<double> v = random_target(30, rng);
  std::vector<double> w(static_cast<std::size_t>(g.num_links()));
  min_norm_weights(g, v, 2.0, w);
  const std::vector<double> good = w;
  w[3] *= 1.01;
  const WeightCertificate c = certify_weights(g, v, 2.0, w);
  // Only row i = target of link 3 changes: residual_i = 0.01 w_3 v_j / (lambda v_i).
  const Link l = g.links()[3];
  const double expected = 0.01 * good[3] * v[static_cast<std::size_t>(l.source)] /
                          (2.0 * v[static_cast<std::size_t>(l.target)]);
  EXPECT_NEAR(c.max_residual, expected, 1e-9 * expected);
  EXPECT_GT(c.perron_root, 2.0);  // raising one entry of an irreducible matrix raises rho
}

std::string input_error(const std::function<void()>& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "no InputError";
}

TEST(DesignWeightsErrors, InvalidInputThrowsInputErrorNamingTheValueAndAgent) {
  std::mt19937_64 rng(11);
  const Graph g = strong_graph(5, 5, rng);
  std::vector<double> v(5, 1.0);
  v[3] = -1;
  EXPECT_EQ(input_error([&] { design_weights(g, v, 1.0); }),
            "target value for agent 'B3' must be finite and > 0, got -1");
  v[3] = 0;
  EXPECT_NE(input_error([&] { design_weights(g, v, 1.0); }).find("'B3'"), std::string::npos);
  v[3] = NAN;
  EXPECT_NE(input_error([&] { design_weights(g, v, 1.0); }).find("nan"), std::string::npos);
  v[3] = INFINITY;
  EXPECT_NE(input_error([&] { design_weights(g, v, 1.0); }).find("inf"), std::string::npos);
  v[3] = 1;
  EXPECT_NE(input_error([&] { design_weights(g, std::vector<double>(4, 1.0), 1.0); }).find("4"),
            std::string::npos);
  for (double bad : {0.0, -2.5, double(NAN), double(INFINITY)}) {
    EXPECT_NE(input_error([&] { design_weights(g, v, bad); }).find("lambda"), std::string::npos);
  }
  EXPECT_NE(input_error([&] { design_weights(g, v, -2.5); }).find("-2.5"), std::string::npos);
  const Graph path = Graph::from_links(ids_for(3), std::vector<Link>{{0, 1}, {1, 2}});
  EXPECT_NE(input_error([&] {
              design_weights(path, std::vector<double>(3, 1.0), 1.0);
            }).find("not strongly connected"),
            std::string::npos);
  EXPECT_THROW(design_weights(Graph::from_links({"solo"}, std::vector<Link>{}),
                              std::vector<double>{1.0}, 1.0),
               InputError);
  // certify_weights checks the weights it is given.
  std::vector<double> w(static_cast<std::size_t>(g.num_links()), 1.0);
  w[0] = -1;
  EXPECT_THROW(certify_weights(g, v, 1.0, w), InputError);
  EXPECT_THROW(certify_weights(g, v, 1.0, std::vector<double>(2, 1.0)), InputError);
}

TEST(DesignWeightsErrors, PinvIsRefusedAboveTheLinkLimit) {
  std::mt19937_64 rng(12);
  const Graph g = strong_graph(600, 4000, rng);
  ASSERT_GT(g.num_links(), kPinvMaxLinks);
  const std::vector<double> v(600, 1.0);
  const std::string expected = "pinv method is limited to 4000 links (this graph has " +
                               std::to_string(g.num_links()) + "); use min-norm";
  EXPECT_EQ(input_error([&] { design_weights(g, v, 1.0, WeightMethod::kPinv); }), expected);
  EXPECT_EQ(input_error([&] { pinv_weights(g, v, 1.0); }), expected);
  EXPECT_NO_THROW(design_weights(g, v, 1.0, WeightMethod::kMinNorm));
}

}  // namespace
}  // namespace perron

namespace perron {
namespace {

// design_row is the closed form of one row, from the row's own data: it reproduces
// min_norm_weights bit for bit and solves that row's equation sum_j w_ij v_j = lambda v_i.
TEST(DesignRow, IsTheRowOfTheFullDesignAndSolvesItsEquation) {
  for (std::uint64_t seed = 1; seed <= 10; ++seed) {
    std::mt19937_64 rng(4000 + seed);
    const int n = std::uniform_int_distribution<int>(2, 300)(rng);
    const Graph g = strong_graph(n, std::uniform_int_distribution<int>(0, 3 * n)(rng), rng);
    const std::vector<double> v = random_target(n, rng);
    const double lambda = std::uniform_real_distribution<double>(0.1, 10.0)(rng);
    std::vector<double> full(static_cast<std::size_t>(g.num_links()));
    min_norm_weights(g, v, lambda, full);
    const auto offsets = g.row_offsets();
    for (NodeIndex i = 0; i < n; ++i) {
      std::vector<double> senders;
      for (NodeIndex j : g.in_neighbours(i)) senders.push_back(v[static_cast<std::size_t>(j)]);
      std::vector<double> row(senders.size());
      design_row(lambda, v[static_cast<std::size_t>(i)], senders, row);
      double wv = 0.0;
      for (std::size_t k = 0; k < row.size(); ++k) {
        EXPECT_EQ(row[k], full[static_cast<std::size_t>(offsets[static_cast<std::size_t>(i)]) + k]);
        EXPECT_GT(row[k], 0.0);
        wv += row[k] * senders[k];
      }
      EXPECT_NEAR(wv, lambda * v[static_cast<std::size_t>(i)],
                  1e-13 * lambda * v[static_cast<std::size_t>(i)]);
    }
  }
}

TEST(DesignRow, ARedesignAfterALinkVanishesTouchesOnlyTheReceiversRow) {
  // Drop one link j -> i: only row i changes, and design_row on i's remaining senders gives
  // exactly the full design of the new graph.
  std::mt19937_64 rng(4100);
  const int n = 60;
  const Graph g = strong_graph(n, 3 * n, rng);
  const std::vector<double> v = random_target(n, rng);
  std::vector<Link> links = g.links();
  // Remove a link whose receiver keeps another sender and that leaves the graph strongly
  // connected (the Hamiltonian backbone stays: drop a non-backbone one by trying).
  for (std::size_t drop = 0; drop < links.size(); ++drop) {
    std::vector<Link> kept = links;
    kept.erase(kept.begin() + static_cast<std::ptrdiff_t>(drop));
    const Graph h = Graph::from_links(g.ids(), kept);
    if (!strongly_connected_components(h).strongly_connected()) continue;
    const WeightDesign d = design_weights(h, v, 2.0);
    const NodeIndex i = links[drop].target;
    std::vector<double> senders;
    for (NodeIndex j : h.in_neighbours(i)) senders.push_back(v[static_cast<std::size_t>(j)]);
    std::vector<double> row(senders.size());
    design_row(2.0, v[static_cast<std::size_t>(i)], senders, row);
    const auto b = static_cast<std::size_t>(h.row_offsets()[static_cast<std::size_t>(i)]);
    for (std::size_t k = 0; k < row.size(); ++k) EXPECT_EQ(row[k], d.weights[b + k]);
    return;
  }
  FAIL() << "no removable link";
}

// Issue 6: certify_weights ignored perron_root's converged flag, and above the limit reported
// the midpoint of the bracket from v as an "independent" root.
TEST(DesignWeights, CertificateSaysWhetherTheIndependentCheckRanAndConverged) {
  std::mt19937_64 rng(4200);
  const Graph g = strong_graph(50, 150, rng);
  const WeightDesign d = design_weights(g, random_target(50, rng), 1.5);
  EXPECT_TRUE(d.certificate.independent_computed);
  EXPECT_TRUE(d.certificate.independent_converged);
  EXPECT_NEAR(d.certificate.perron_root, 1.5, 1e-12 * 1.5);
  // Above the limit: the bracket only, no root and no left vector claimed.
  const int n = kIndependentCertificateMaxNodes + 1;
  std::vector<Link> ring;
  for (int i = 0; i < n; ++i) ring.push_back({i, (i + 1) % n});
  const Graph big = Graph::from_links(testing::numbered_ids(n, "r"), ring);
  const WeightDesign db =
      design_weights(big, std::vector<double>(static_cast<std::size_t>(n), 1.0), 1.0);
  EXPECT_FALSE(db.certificate.independent_computed);
  EXPECT_FALSE(db.certificate.independent_converged);
  EXPECT_EQ(db.certificate.perron_root, 0.0);
  EXPECT_TRUE(db.certificate.left_vector.empty());
  EXPECT_EQ(db.certificate.perron_lower, 1.0);
  EXPECT_EQ(db.certificate.perron_upper, 1.0);
}

// Issue 6: a subnormal lambda was accepted with a certificate contradicting itself, and targets
// scaled to 1e154 failed later as "weight of link ..." without the agent.
TEST(DesignWeightsErrors, UnrepresentableWeightsAreRefusedNamingTheValueAndAgent) {
  std::mt19937_64 rng(4300);
  const Graph g = strong_graph(6, 6, rng);
  const std::vector<double> ones(6, 1.0);
  const std::string sub = input_error([&] { design_weights(g, ones, 1e-310); });
  EXPECT_NE(sub.find("1e-310"), std::string::npos) << sub;
  EXPECT_NE(sub.find("subnormal"), std::string::npos) << sub;
  // v_j^2 overflows s_i: the agent is named, as TargetRangeError.
  std::vector<double> big = ones;
  for (double& x : big) x = 1e154 * 2;
  try {
    design_weights(g, big, 1.0);
    ADD_FAILURE() << "1e154-scale targets were accepted";
  } catch (const TargetRangeError& e) {
    EXPECT_GE(e.agent(), 0);
    EXPECT_NE(std::string(e.what()).find("overflows"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("'" + g.id(e.agent()) + "'"), std::string::npos);
  }
  std::vector<double> tiny = ones;
  for (double& x : tiny) x = 1e-170;
  EXPECT_THROW(design_weights(g, tiny, 1.0), TargetRangeError);
  // lambda v_i overflows (1e308 * 2 > DBL_MAX).
  EXPECT_THROW(design_weights(g, std::vector<double>(6, 2.0), 1e308), TargetRangeError);
  // The safe range still works at its ends, with a clean certificate.
  for (const double scale : {1e-150, 1e150}) {
    std::vector<double> v = ones;
    for (std::size_t i = 0; i < v.size(); ++i) v[i] = scale * (1.0 + 0.1 * double(i));
    const WeightDesign d = design_weights(g, v, 1.0);
    EXPECT_LE(d.certificate.max_residual, 1e-12) << scale;
    EXPECT_NEAR(d.certificate.perron_lower, 1.0, 1e-12);
  }
}

}  // namespace
}  // namespace perron
