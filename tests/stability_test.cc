// Tests of the closed-loop spectra and the second-order gain condition (src/stability.cc).
//
// The oracle throughout is Eigen's dense eigen-decomposition of the explicit closed-loop matrix
// built here, independently of the library's closed-form roots and of its Spectra path:
//   first order:   A = g (W/lambda - I - B)
//   second order:  A = [[0, I/T], [-kE L, -kP L]],  L = I - W/lambda,  state (Ed, P).
// Weights come from the closed form w_ij = lambda v_i v_j / sum_{k in N_i} v_k^2 (for which v is
// the Perron vector and lambda the Perron root) or are random and positive with lambda = their
// Perron root computed densely.
#include "perron/stability.hpp"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <complex>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <random>
#include <set>
#include <utility>
#include <vector>

#include "perron/atomic_file.hpp"
#include "perron/closed_loop.hpp"
#include "perron/error.hpp"
#include "perron/generators.hpp"
#include "perron/graph.hpp"
#include "perron/model_stability.hpp"
#include "perron/perron_root.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "test_paths.hpp"

namespace perron {
namespace {

using cd = std::complex<double>;

// ---- Fixtures --------------------------------------------------------------------------------

Graph make_graph(int n, const std::vector<std::pair<int, int>>& source_target) {
  std::vector<std::string> ids;
  for (int i = 0; i < n; ++i) ids.push_back("a" + std::to_string(i + 1));
  std::vector<Link> links;
  for (auto [s, t] : source_target) links.push_back({s, t});
  return Graph::from_links(ids, links);
}

// W (unscaled) as a dense matrix: W(i, j) = w for the link j -> i.
Eigen::MatrixXd dense_weights(const Graph& g, const std::vector<double>& w) {
  const int n = g.num_nodes();
  Eigen::MatrixXd m = Eigen::MatrixXd::Zero(n, n);
  const auto off = g.row_offsets();
  const auto nb = g.in_neighbours();
  for (int i = 0; i < n; ++i) {
    for (auto k = off[i]; k < off[i + 1]; ++k) m(i, nb[k]) = w[k];
  }
  return m;
}

std::vector<cd> eigenvalues(const Eigen::MatrixXd& m) {
  Eigen::EigenSolver<Eigen::MatrixXd> es(m, false);
  return {es.eigenvalues().data(), es.eigenvalues().data() + es.eigenvalues().size()};
}

double max_real(const std::vector<cd>& ev) {
  double r = -std::numeric_limits<double>::infinity();
  for (cd z : ev) r = std::max(r, z.real());
  return r;
}

// Perron root of a non-negative matrix = its eigenvalue of largest real part.
double perron_root(const Eigen::MatrixXd& m) { return max_real(eigenvalues(m)); }

// Removes the `count` eigenvalues closest to 0 (the structural modes).
std::vector<cd> drop_closest_to_zero(std::vector<cd> ev, int count, std::vector<cd>* dropped) {
  for (int c = 0; c < count; ++c) {
    auto it = std::min_element(ev.begin(), ev.end(),
                               [](cd a, cd b) { return std::abs(a) < std::abs(b); });
    if (dropped) dropped->push_back(*it);
    ev.erase(it);
  }
  return ev;
}

std::vector<double> designed_weights(const Graph& g, const std::vector<double>& v, double lambda) {
  std::vector<double> w(static_cast<std::size_t>(g.num_links()));
  const auto off = g.row_offsets();
  const auto nb = g.in_neighbours();
  for (int i = 0; i < g.num_nodes(); ++i) {
    double s = 0.0;
    for (auto k = off[i]; k < off[i + 1]; ++k) s += v[nb[k]] * v[nb[k]];
    for (auto k = off[i]; k < off[i + 1]; ++k) w[k] = lambda * v[i] * v[nb[k]] / s;
  }
  return w;
}

std::vector<double> ones_weights(const Graph& g) {
  return std::vector<double>(static_cast<std::size_t>(g.num_links()), 1.0);
}

// Hamiltonian cycle through a random permutation plus `extra` random links: strongly connected.
Graph random_strong_graph(std::mt19937_64& rng, int n, int extra) {
  std::vector<int> perm(n);
  for (int i = 0; i < n; ++i) perm[i] = i;
  std::shuffle(perm.begin(), perm.end(), rng);
  std::set<std::pair<int, int>> links;
  for (int k = 0; k < n; ++k) links.insert({perm[k], perm[(k + 1) % n]});
  std::uniform_int_distribution<int> node(0, n - 1);
  for (int e = 0; e < extra; ++e) {
    const int s = node(rng), t = node(rng);
    if (s != t) links.insert({s, t});
  }
  return make_graph(n, {links.begin(), links.end()});
}

struct Weighted {
  Graph graph;
  std::vector<double> weights;
  double lambda = 1.0;
};

// Half the draws: closed-form designed weights for a random v and lambda; half: random positive
// weights with lambda their (dense) Perron root.
Weighted random_weighted(std::mt19937_64& rng, int n) {
  std::uniform_int_distribution<int> extra(0, 2 * n);
  Weighted out{random_strong_graph(rng, n, extra(rng)), {}, 1.0};
  std::uniform_real_distribution<double> u(0.0, 1.0);
  if (u(rng) < 0.5) {
    std::vector<double> v(n);
    for (double& x : v) x = 0.5 + 1.5 * u(rng);
    out.lambda = 0.5 + 2.5 * u(rng);
    out.weights = designed_weights(out.graph, v, out.lambda);
  } else {
    out.weights.resize(static_cast<std::size_t>(out.graph.num_links()));
    for (double& w : out.weights) w = 0.1 + 1.9 * u(rng);
    out.lambda = perron_root(dense_weights(out.graph, out.weights));
  }
  return out;
}

double log_uniform(std::mt19937_64& rng, double lo, double hi) {
  std::uniform_real_distribution<double> u(std::log(lo), std::log(hi));
  return std::exp(u(rng));
}

// Explicit 2n x 2n second-order closed loop [[0, I/T], [-kE L, -kP L]].
Eigen::MatrixXd second_order_matrix(const Eigen::MatrixXd& w, double lambda, double kp, double ke,
                                    double t) {
  const auto n = w.rows();
  const Eigen::MatrixXd l = Eigen::MatrixXd::Identity(n, n) - w / lambda;
  Eigen::MatrixXd a = Eigen::MatrixXd::Zero(2 * n, 2 * n);
  a.block(0, n, n, n) = Eigen::MatrixXd::Identity(n, n) / t;
  a.block(n, 0, n, n) = -ke * l;
  a.block(n, n, n, n) = -kp * l;
  return a;
}

// Rightmost non-structural real part of the explicit second-order matrix (the double 0 is a
// Jordan block that Eigen splits into a +-O(sqrt(eps)) pair: drop the two closest to 0).
double explicit_second_order_abscissa(const Eigen::MatrixXd& w, double lambda, double kp, double ke,
                                      double t) {
  return max_real(
      drop_closest_to_zero(eigenvalues(second_order_matrix(w, lambda, kp, ke, t)), 2, nullptr));
}

// Greedy nearest matching of two multisets; fails with the first unmatched value.
void expect_same_multiset(std::vector<cd> a, std::vector<cd> b, double tol) {
  ASSERT_EQ(a.size(), b.size());
  auto key = [](cd z) { return std::make_pair(z.real(), z.imag()); };
  std::sort(a.begin(), a.end(), [&](cd x, cd y) { return key(x) < key(y); });
  for (cd z : a) {
    auto it = std::min_element(b.begin(), b.end(),
                               [z](cd x, cd y) { return std::abs(x - z) < std::abs(y - z); });
    ASSERT_LT(std::abs(*it - z), tol) << "value " << z << " has no partner (nearest " << *it << ")";
    b.erase(it);
  }
}

// The 4-agent example of the theory notes: links (j -> i) 1->2, 2->3, 3->4, 4->1, 1->3.
Graph example_graph() { return make_graph(4, {{0, 1}, {1, 2}, {2, 3}, {3, 0}, {0, 2}}); }
const std::vector<double> kKappa = {1.12, 1.05, 1.01, 1.1};
const std::vector<double> kKP = {0.9, 0.45, 0.8, 0.66};

std::vector<double> inverse(const std::vector<double>& x) {
  std::vector<double> out;
  for (double v : x) out.push_back(1.0 / v);
  return out;
}

// ---- Closed-form second-order roots vs the explicit matrix -----------------------------------

TEST(SecondOrder, ClosedFormRootsMatchExplicitClosedLoopMatrix) {
  std::mt19937_64 rng(20240611);
  for (int trial = 0; trial < 40; ++trial) {
    const int n = 3 + trial % 13;
    Weighted f = random_weighted(rng, n);
    const double kp = log_uniform(rng, 0.05, 20), ke = log_uniform(rng, 0.05, 20),
                 t = log_uniform(rng, 0.1, 10);
    SecondOrderLoop loop{&f.graph, f.weights, f.lambda, kp, ke, t};
    const SecondOrderAnalysis a = analyze_second_order(loop);
    ASSERT_TRUE(a.closed_loop.complete);
    ASSERT_EQ(a.closed_loop.eigenvalues.size(), static_cast<std::size_t>(2 * n));
    EXPECT_EQ(a.closed_loop.structural_zero_modes, 2);

    const Eigen::MatrixXd m =
        second_order_matrix(dense_weights(f.graph, f.weights), f.lambda, kp, ke, t);
    const double scale = m.cwiseAbs().rowwise().sum().maxCoeff();
    std::vector<cd> explicit_zero, lib_zero;
    const auto explicit_rest = drop_closest_to_zero(eigenvalues(m), 2, &explicit_zero);
    const auto lib_rest = drop_closest_to_zero(a.closed_loop.eigenvalues, 2, &lib_zero);
    for (cd z : lib_zero) EXPECT_EQ(z, cd(0.0, 0.0));
    for (cd z : explicit_zero) EXPECT_LT(std::abs(z), 1e-6 * scale);  // split Jordan pair
    expect_same_multiset(lib_rest, explicit_rest, 1e-7 * scale);
    EXPECT_NEAR(a.closed_loop.spectral_abscissa, max_real(explicit_rest), 1e-7 * scale);
  }
}

// ---- Property: condition_holds <=> explicit closed loop is stable ----------------------------

TEST(SecondOrder, GainConditionAgreesWithExplicitEigenvalues) {
  std::mt19937_64 rng(987654321);
  std::uniform_int_distribution<int> size(3, 40);
  int checked = 0, stable = 0, skipped = 0, mismatches = 0;
  while (checked < 400) {
    Weighted f = random_weighted(rng, size(rng));
    const double kp = log_uniform(rng, 0.01, 100), ke = log_uniform(rng, 0.01, 100),
                 t = log_uniform(rng, 0.1, 10);
    SecondOrderLoop loop{&f.graph, f.weights, f.lambda, kp, ke, t};
    const SecondOrderAnalysis a = analyze_second_order(loop);
    ASSERT_TRUE(a.gain_bound && a.condition_holds && a.min_power_gain);
    EXPECT_DOUBLE_EQ(a.gain_ratio, kp * kp * t / ke);
    if (std::abs(a.gain_ratio - *a.gain_bound) <= 1e-6 * *a.gain_bound) {
      ++skipped;
      continue;
    }
    const bool explicit_stable = explicit_second_order_abscissa(dense_weights(f.graph, f.weights),
                                                                f.lambda, kp, ke, t) < 0.0;
    if (explicit_stable != *a.condition_holds || explicit_stable != a.closed_loop.stable) {
      ++mismatches;
      ADD_FAILURE() << "n=" << f.graph.num_nodes() << " kP=" << kp << " kE=" << ke << " T=" << t
                    << " ratio=" << a.gain_ratio << " bound=" << *a.gain_bound
                    << " explicit stable=" << explicit_stable;
    }
    // min_power_gain is the boundary: sqrt(bound kE / T).
    EXPECT_NEAR(*a.min_power_gain, std::sqrt(*a.gain_bound * ke / t),
                1e-12 * (1 + *a.min_power_gain));
    stable += explicit_stable;
    ++checked;
  }
  EXPECT_EQ(mismatches, 0);
  // Both verdicts must be well represented or the property says little.
  EXPECT_GT(stable, checked / 5);
  EXPECT_GT(checked - stable, checked / 5);
  std::cout << "[ info ] gain condition: " << checked << " cases, " << stable << " stable, "
            << skipped << " skipped near the boundary, " << mismatches << " mismatches\n";
}

TEST(SecondOrder, GainBoundFormula) {
  // Real mu contribute 0, zeros are ignored, a complex pair gives Im^2 / (-Re |mu|^2).
  const std::vector<cd> real_only = {{0.0, 0.0}, {-1.0, 0.0}, {-2.5, 0.0}};
  EXPECT_EQ(second_order_gain_bound(real_only), 0.0);
  const std::vector<cd> pair = {{1e-14, 0.0}, {-0.5, 2.0}, {-0.5, -2.0}, {-3.0, 0.0}};
  EXPECT_NEAR(second_order_gain_bound(pair), 4.0 / (0.5 * 4.25), 1e-14);
  // A non-zero mu in the closed right half plane cannot be stabilised.
  const std::vector<cd> bad = {{0.0, 0.0}, {0.0, 1.0}, {0.0, -1.0}};
  EXPECT_TRUE(std::isinf(second_order_gain_bound(bad)));
}

TEST(SecondOrder, RealSpectrumHasZeroBound) {
  // Bidirectional path with v = 1: W/lambda = D^{-1} A is similar to a symmetric matrix, so every
  // mu is real and every kP > 0 works.
  Graph g = make_graph(3, {{0, 1}, {1, 0}, {1, 2}, {2, 1}});
  const auto w = designed_weights(g, {1.0, 1.0, 1.0}, 2.0);
  SecondOrderLoop loop{&g, w, 2.0, 0.01, 50.0, 1.0};
  const auto a = analyze_second_order(loop);
  EXPECT_LE(*a.gain_bound, 1e-12);
  EXPECT_TRUE(*a.condition_holds);
  EXPECT_TRUE(a.closed_loop.stable);
  const auto rec = recommend_power_gain(loop);
  ASSERT_TRUE(rec.feasible) << rec.reason;
  EXPECT_GT(*rec.power_gain, 0.0);
  EXPECT_GT(*rec.decay_rate, 0.0);
}

// ---- Errata of the paper (theory notes), on the 4-agent example ------------------------------

// The library's Perron root of the example graph (perron_root.hpp) against the dense oracle and
// the theory notes' value; the errata below use the oracle's rho.
TEST(Errata, ExampleGraphPerronRoot) {
  Graph g = example_graph();
  const double oracle = perron_root(dense_weights(g, ones_weights(g)));
  EXPECT_NEAR(oracle, 1.2207, 5e-5);
  const PerronResult r = ::perron::perron_root(g);
  EXPECT_TRUE(r.converged);
  EXPECT_NEAR(r.root, oracle, 1e-10);
  EXPECT_LE(r.lower_bound, oracle * (1 + 1e-12));
  EXPECT_GE(r.upper_bound, oracle * (1 - 1e-12));
}

TEST(Errata, PinningSignOfThePaperDiverges) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, kKappa, rho);
  const Eigen::MatrixXd wt = dense_weights(g, w) / rho;
  Eigen::MatrixXd b = Eigen::MatrixXd::Zero(4, 4);
  b(0, 0) = 1.0;  // leader: agent 1
  const Eigen::MatrixXd id = Eigen::MatrixXd::Identity(4, 4);
  // The paper's sign: k (W/rho - I + B) with k = 1.
  const double paper = max_real(eigenvalues(wt - id + b));
  std::cout << "[ info ] paper's pinning sign: rightmost eigenvalue " << paper << "\n";
  EXPECT_GT(paper, 0.1);
  // The corrected sign, by the library and by Eigen directly.
  const std::vector<double> pin = {1.0, 0.0, 0.0, 0.0};
  FirstOrderLoop loop{&g, w, rho, pin, 1.0};
  const LoopSpectrum s = analyze_first_order(loop);
  EXPECT_TRUE(s.complete);
  EXPECT_EQ(s.structural_zero_modes, 0);
  EXPECT_TRUE(s.stable);
  EXPECT_NEAR(s.spectral_abscissa, max_real(eigenvalues(wt - id - b)), 1e-12);
  EXPECT_LT(s.spectral_abscissa, -1e-3);
  // The paper's sign cannot even be expressed: a negative pinning gain is bad input.
  const std::vector<double> neg = {-1.0, 0.0, 0.0, 0.0};
  FirstOrderLoop bad{&g, w, rho, neg, 1.0};
  EXPECT_THROW(analyze_first_order(bad), InputError);
}

TEST(Errata, MissingOneOverRhoDiverges) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  const Eigen::MatrixXd wm = dense_weights(g, w);
  const Eigen::MatrixXd id = Eigen::MatrixXd::Identity(4, 4);
  // Without 1/rho: W - I has the eigenvalue rho - 1 > 0.
  const double without = max_real(eigenvalues(wm - id));
  std::cout << "[ info ] W - I: rightmost eigenvalue " << without << " (rho - 1 = " << rho - 1
            << ")\n";
  EXPECT_NEAR(without, rho - 1.0, 1e-10);
  EXPECT_GT(without, 0.2);
  // The library refuses lambda = 1 for these weights (1 is not their Perron root).
  FirstOrderLoop wrong{&g, w, 1.0, {}, 1.0};
  EXPECT_THROW(analyze_first_order(wrong), InputError);
  // With 1/rho: abscissa 0 (the structural mode), the rest negative.
  FirstOrderLoop loop{&g, w, rho, {}, 1.0};
  const LoopSpectrum s = analyze_first_order(loop);
  EXPECT_EQ(s.structural_zero_modes, 1);
  EXPECT_NEAR(max_real(s.eigenvalues), 0.0, 1e-12);
  EXPECT_TRUE(s.stable);
  EXPECT_LT(s.spectral_abscissa, -1e-3);
  EXPECT_NEAR(s.spectral_abscissa,
              max_real(drop_closest_to_zero(eigenvalues(wm / rho - id), 1, nullptr)), 1e-12);
}

TEST(Errata, SwappedGainsGiveTheWrongVerdict) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  const Eigen::MatrixXd wm = dense_weights(g, w);
  // Independent bound from Eigen's mu.
  const Eigen::MatrixXd minus_l = wm / rho - Eigen::MatrixXd::Identity(4, 4);
  const auto mus = drop_closest_to_zero(eigenvalues(minus_l), 1, nullptr);
  double bound = 0.0;
  for (cd mu : mus) bound = std::max(bound, mu.imag() * mu.imag() / (-mu.real() * std::norm(mu)));

  struct Case {
    double kp, ke;
  };
  bool swapped_wrong = false;
  for (Case c : {Case{1.0, 1.0}, Case{1.0, 5.0}}) {
    SecondOrderLoop loop{&g, w, rho, c.kp, c.ke, 1.0};
    const auto a = analyze_second_order(loop);
    ASSERT_TRUE(a.gain_bound);
    EXPECT_NEAR(*a.gain_bound, bound, 1e-12);
    EXPECT_NEAR(*a.gain_bound, 0.4224, 1e-3);
    const bool explicit_stable = explicit_second_order_abscissa(wm, rho, c.kp, c.ke, 1.0) < 0.0;
    const bool expected = c.ke == 1.0;  // (1,1) converges, (1,5) diverges
    EXPECT_EQ(*a.condition_holds, expected);
    EXPECT_EQ(explicit_stable, expected);
    EXPECT_EQ(a.closed_loop.stable, expected);
    // The paper's swapped form: kE^2 T / kP > bound.
    const bool swapped = c.ke * c.ke / c.kp > bound;
    if (swapped != explicit_stable) swapped_wrong = true;
  }
  EXPECT_TRUE(swapped_wrong);
  std::cout.precision(10);
  std::cout << "[ info ] example gain bound (v = 1/KP): " << bound << "\n";
}

// ---- Sparse (Spectra) path vs dense path -----------------------------------------------------

// Every sparse eigenvalue is in the dense spectrum, and the k rightmost real parts agree.
void expect_rightmost_agree(const std::vector<cd>& sparse, std::vector<cd> dense, double tol) {
  ASSERT_FALSE(sparse.empty());
  for (cd z : sparse) {
    double nearest = std::numeric_limits<double>::infinity();
    for (cd d : dense) nearest = std::min(nearest, std::abs(d - z));
    EXPECT_LT(nearest, tol) << z;
  }
  std::vector<double> rs, rd;
  for (cd z : sparse) rs.push_back(z.real());
  for (cd z : dense) rd.push_back(z.real());
  std::sort(rs.rbegin(), rs.rend());
  std::sort(rd.rbegin(), rd.rend());
  for (std::size_t k = 0; k < rs.size(); ++k) EXPECT_NEAR(rs[k], rd[k], tol) << "k=" << k;
}

TEST(SparsePath, FirstOrderAgreesWithDense) {
  std::mt19937_64 rng(4242);
  const int n = 200;
  Weighted f = random_weighted(rng, n);
  std::vector<double> pin(n, 0.0);
  pin[3] = 1.0;
  pin[150] = 0.5;
  for (bool pinned : {false, true}) {
    FirstOrderLoop loop{&f.graph, f.weights, f.lambda, {}, 2.0};
    if (pinned) loop.pinning = pin;
    const LoopSpectrum dense = analyze_first_order(loop);
    loop.dense_max_nodes = 50;
    loop.rightmost_count = 6;
    const LoopSpectrum sparse = analyze_first_order(loop);
    ASSERT_TRUE(dense.complete);
    EXPECT_FALSE(sparse.complete);
    EXPECT_TRUE(sparse.converged);
    EXPECT_EQ(sparse.structural_zero_modes, pinned ? 0 : 1);
    EXPECT_GE(sparse.eigenvalues.size(), pinned ? 6u : 7u);
    expect_rightmost_agree(sparse.eigenvalues, dense.eigenvalues, 1e-8);
    EXPECT_NEAR(sparse.spectral_abscissa, dense.spectral_abscissa, 1e-8);
    EXPECT_EQ(sparse.stable, dense.stable);
    EXPECT_TRUE(sparse.stable);
  }
}

TEST(SparsePath, SecondOrderAgreesWithDense) {
  std::mt19937_64 rng(777);
  const int n = 200;
  Weighted f = random_weighted(rng, n);
  // Gains on both sides of the condition (bound ~13, kE/T = 0.5: the boundary is kP ~ 2.55).
  for (double kp : {0.3, 3.0}) {
    SecondOrderLoop loop{&f.graph, f.weights, f.lambda, kp, 1.0, 2.0};
    const SecondOrderAnalysis dense = analyze_second_order(loop);
    loop.dense_max_nodes = 50;
    const SecondOrderAnalysis sparse = analyze_second_order(loop);
    EXPECT_FALSE(sparse.gain_bound.has_value());
    EXPECT_FALSE(sparse.condition_holds.has_value());
    EXPECT_FALSE(sparse.closed_loop.complete);
    EXPECT_TRUE(sparse.closed_loop.converged);
    const auto sparse_rest = drop_closest_to_zero(sparse.closed_loop.eigenvalues, 2, nullptr);
    const auto dense_rest = drop_closest_to_zero(dense.closed_loop.eigenvalues, 2, nullptr);
    expect_rightmost_agree(sparse_rest, dense_rest, 1e-7);
    EXPECT_NEAR(sparse.closed_loop.spectral_abscissa, dense.closed_loop.spectral_abscissa, 1e-7);
    EXPECT_EQ(sparse.closed_loop.stable, dense.closed_loop.stable);
    EXPECT_EQ(dense.closed_loop.stable, *dense.condition_holds);
    std::cout << "[ info ] n=200 kP=" << kp << ": abscissa " << dense.closed_loop.spectral_abscissa
              << ", bound " << *dense.gain_bound << ", ratio " << dense.gain_ratio << "\n";
  }
}

TEST(SparsePath, SecondOrderClusterIsReportedNotConverged) {
  // With a large kP, ~n roots crowd near -kE / (T kP), far narrower than the spectrum's width
  // (~kP): Arnoldi cannot separate them within its restart budget. This case (n = 200, kP = 30)
  // does not converge; the analysis must say so (converged = false, stable = false: unknown,
  // never a verdict), and whatever did converge must still be a true eigenvalue.
  std::mt19937_64 rng(777);
  Weighted f = random_weighted(rng, 200);
  SecondOrderLoop loop{&f.graph, f.weights, f.lambda, 30.0, 1.0, 2.0};
  const SecondOrderAnalysis dense = analyze_second_order(loop);
  ASSERT_TRUE(dense.closed_loop.stable);  // the true verdict, which the sparse path cannot give
  loop.dense_max_nodes = 50;
  const SecondOrderAnalysis sparse = analyze_second_order(loop);
  EXPECT_FALSE(sparse.closed_loop.converged);
  EXPECT_FALSE(sparse.closed_loop.stable);
  EXPECT_FALSE(sparse.closed_loop.complete);
  EXPECT_FALSE(sparse.gain_bound.has_value());
  for (cd z : sparse.closed_loop.eigenvalues) {
    double nearest = std::numeric_limits<double>::infinity();
    for (cd d : dense.closed_loop.eigenvalues) nearest = std::min(nearest, std::abs(d - z));
    EXPECT_LT(nearest, 1e-7) << z;
  }
  // The model verdict built on it is unknown, not false and not true.
  ModelStability st;
  st.voltage.stable = st.reactive.stable = true;
  st.soc = sparse;
  EXPECT_FALSE(st.verdict().has_value());
}

// ---- Gain recommendation ---------------------------------------------------------------------

void check_recommendation(const SecondOrderLoop& loop, double margin, double max_gain) {
  const GainRecommendation r = recommend_power_gain(loop, margin, max_gain);
  ASSERT_TRUE(r.feasible) << r.reason;
  EXPECT_TRUE(r.reason.empty());
  EXPECT_EQ(r.max_power_gain, max_gain);
  ASSERT_TRUE(r.power_gain && r.decay_rate);
  struct {
    double power_gain, decay_rate, min_power_gain, energy_gain;
  } rec{*r.power_gain, *r.decay_rate, r.min_power_gain, r.energy_gain};
  const SecondOrderAnalysis at =
      analyze_second_order({loop.graph, loop.weights, loop.eigenvalue, rec.power_gain,
                            loop.energy_gain, loop.time_scale});
  const double k_min = std::sqrt(*at.gain_bound * loop.energy_gain / loop.time_scale);
  EXPECT_NEAR(rec.min_power_gain, k_min, 1e-12 * (1 + k_min));
  EXPECT_EQ(rec.energy_gain, loop.energy_gain);
  // The bound with the margin: kP >= kP_min (1 + margin), i.e. ratio >= bound (1 + margin)^2.
  EXPECT_GE(rec.power_gain, k_min * (1 + margin) * (1 - 1e-12));
  EXPECT_GE(at.gain_ratio, *at.gain_bound * (1 + margin) * (1 + margin) * (1 - 1e-12));
  EXPECT_LE(rec.power_gain, max_gain);
  EXPECT_TRUE(*at.condition_holds);
  EXPECT_TRUE(at.closed_loop.stable);
  EXPECT_NEAR(rec.decay_rate, at.closed_loop.decay_rate, 1e-12);
  // Brute force over a log grid of admissible kP.
  const double lo = std::max(k_min * (1 + margin), 1e-3), hi = max_gain;
  double best_grid = 0.0, best_k = 0.0;
  for (int i = 0; i <= 300; ++i) {
    const double k = lo * std::pow(hi / lo, i / 300.0);
    const auto a = analyze_second_order(
        {loop.graph, loop.weights, loop.eigenvalue, k, loop.energy_gain, loop.time_scale});
    EXPECT_LE(a.closed_loop.decay_rate, rec.decay_rate + 1e-9) << "kP=" << k;
    if (a.closed_loop.decay_rate > best_grid) best_grid = a.closed_loop.decay_rate, best_k = k;
  }
  std::cout << "[ info ] recommended kP=" << rec.power_gain << " decay " << rec.decay_rate
            << " (grid best kP=" << best_k << " decay " << best_grid << ", kP_min " << k_min
            << ")\n";
}

TEST(RecommendPowerGain, ExampleGraph) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  for (double ke : {0.2, 1.0, 5.0}) check_recommendation({&g, w, rho, 1.0, ke, 1.0}, 0.2, 100.0);
  check_recommendation({&g, w, rho, 1.0, 1.0, 3.0}, 0.5, 20.0);
}

TEST(RecommendPowerGain, RandomGraphs) {
  std::mt19937_64 rng(31337);
  for (int trial = 0; trial < 5; ++trial) {
    Weighted f = random_weighted(rng, 10 + 5 * trial);
    check_recommendation({&f.graph, f.weights, f.lambda, 1.0, log_uniform(rng, 0.1, 10), 1.0}, 0.2,
                         1000.0);
  }
}

TEST(RecommendPowerGain, Errors) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  SecondOrderLoop loop{&g, w, rho, 1.0, 1.0, 1.0};
  EXPECT_THROW(recommend_power_gain(loop, -0.1), InputError);
  EXPECT_THROW(recommend_power_gain(loop, 0.2, 0.0), InputError);
  EXPECT_THROW(recommend_power_gain(loop, 0.2, std::nan("")), InputError);
  loop.dense_max_nodes = 3;
  EXPECT_THROW(recommend_power_gain(loop), InputError);  // needs the full spectrum
}

// A cap below the smallest admissible kP is a numerical outcome, not bad input: the
// recommendation says it is infeasible and why, and the bound it reports is the true one
// (the example's bound 0.4224 with kE = 1, T = 1 gives kP_min = 0.65, above the cap 0.1).
TEST(RecommendPowerGain, CapBelowTheSmallestStableGainIsAValue) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  const SecondOrderLoop loop{&g, w, rho, 1.0, 1.0, 1.0};
  GainRecommendation rec;
  ASSERT_NO_THROW(rec = recommend_power_gain(loop, 0.2, 0.1));
  EXPECT_FALSE(rec.feasible);
  EXPECT_FALSE(rec.power_gain.has_value());
  EXPECT_FALSE(rec.decay_rate.has_value());
  EXPECT_NE(rec.reason.find("exceeds max_power_gain = 0.1"), std::string::npos) << rec.reason;
  EXPECT_NEAR(rec.min_power_gain, std::sqrt(*analyze_second_order(loop).gain_bound), 1e-12);
  EXPECT_GT(rec.min_power_gain * 1.2, 0.1);
  EXPECT_EQ(rec.max_power_gain, 0.1);
  // With the cap above kP_min (1 + margin) the same loop is feasible.
  EXPECT_TRUE(recommend_power_gain(loop, 0.2, 1.0).feasible);
}

// No kP stabilises a loop whose -L has a repeated zero (two disjoint rings): a value too.
TEST(RecommendPowerGain, RepeatedZeroModeIsInfeasibleNotAnError) {
  Graph g = make_graph(6, {{0, 1}, {1, 2}, {2, 0}, {3, 4}, {4, 5}, {5, 3}});
  const auto w = designed_weights(g, std::vector<double>(6, 1.0), 1.0);
  GainRecommendation rec;
  ASSERT_NO_THROW(rec = recommend_power_gain({&g, w, 1.0, 1.0, 1.0, 1.0}));
  EXPECT_FALSE(rec.feasible);
  EXPECT_TRUE(std::isinf(rec.min_power_gain));
  EXPECT_NE(rec.reason.find("repeated zero eigenvalue"), std::string::npos) << rec.reason;
}

// ---- Input validation ------------------------------------------------------------------------

TEST(Validation, FirstOrder) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, kKappa, rho);
  const std::vector<double> pin = {1.0, 0.0, 0.0, 0.0};
  auto expect_error = [](const FirstOrderLoop& l, const std::string& needle) {
    try {
      analyze_first_order(l);
      ADD_FAILURE() << "no InputError for " << needle;
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  EXPECT_NO_THROW(analyze_first_order({&g, w, rho, pin, 1.0}));
  expect_error({nullptr, w, rho, pin, 1.0}, "no graph");
  const std::vector<double> short_w(w.begin(), w.end() - 1);
  expect_error({&g, short_w, rho, pin, 1.0}, "4 weights given for 5 links");
  auto bad_w = w;
  bad_w[2] = -0.5;
  expect_error({&g, bad_w, rho, pin, 1.0}, "-0.5");
  bad_w[2] = std::nan("");
  expect_error({&g, bad_w, rho, pin, 1.0}, "nan");
  bad_w[2] = 0.0;
  expect_error({&g, bad_w, rho, pin, 1.0}, "weight of link");
  expect_error({&g, w, 0.0, pin, 1.0}, "eigenvalue");
  expect_error({&g, w, std::numeric_limits<double>::infinity(), pin, 1.0}, "eigenvalue");
  const std::vector<double> short_pin = {1.0, 0.0};
  expect_error({&g, w, rho, short_pin, 1.0}, "2 pinning gains given for 4 agents");
  const std::vector<double> neg_pin = {0.0, 0.0, -2.0, 0.0};
  expect_error({&g, w, rho, neg_pin, 1.0}, "agent a3 = -2");
  expect_error({&g, w, rho, pin, 0.0}, "gain");
  expect_error({&g, w, rho, pin, -1.0}, "gain");
  // Leaderless with a lambda that is not the Perron root of W.
  expect_error({&g, w, 1.1 * rho, {}, 1.0}, "not the Perron root");
  // An all-zero pinning vector is leaderless.
  const std::vector<double> zero_pin(4, 0.0);
  EXPECT_EQ(analyze_first_order({&g, w, rho, zero_pin, 1.0}).structural_zero_modes, 1);
}

TEST(Validation, SecondOrder) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  EXPECT_NO_THROW(analyze_second_order({&g, w, rho, 1.0, 1.0, 1.0}));
  EXPECT_THROW(analyze_second_order({nullptr, w, rho, 1.0, 1.0, 1.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, {}, rho, 1.0, 1.0, 1.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, w, -rho, 1.0, 1.0, 1.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, w, rho, 0.0, 1.0, 1.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, w, rho, 1.0, -1.0, 1.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, w, rho, 1.0, 1.0, 0.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, w, rho, 1.0, std::nan(""), 1.0}), InputError);
  EXPECT_THROW(analyze_second_order({&g, w, 0.9 * rho, 1.0, 1.0, 1.0}), InputError);
}

TEST(SecondOrder, NotStronglyConnectedIsNeverStable) {
  // Two disjoint directed 3-rings: I - W/lambda has a double zero eigenvalue.
  Graph g = make_graph(6, {{0, 1}, {1, 2}, {2, 0}, {3, 4}, {4, 5}, {5, 3}});
  const auto w = designed_weights(g, std::vector<double>(6, 1.0), 1.0);
  const auto a = analyze_second_order({&g, w, 1.0, 5.0, 1.0, 1.0});
  EXPECT_TRUE(std::isinf(*a.gain_bound));
  EXPECT_FALSE(*a.condition_holds);
  EXPECT_FALSE(a.closed_loop.stable);
}

// ---- The stability threshold is relative to the rounding error of the loop -------------------

// A large pinning gain dominates ||A||_inf (~ b) but not the slowest mode: as b -> inf the
// leader's mode goes to -g b and the others to the eigenvalues of g (Wt - I) with the leader's
// row and column deleted (the followers' loop with the leader frozen), the oracle here. On the
// example graph that block is triangular with the triple eigenvalue -1 (a Jordan block), so the
// limit is approached as b^(-1/3), and rounding (eps b relative) enters as its cube root too.
// The old threshold -1e-10 ||A|| refused b = 1e10 ("abscissa -0.99999"); rounding is
// ~ n eps ||A||.
TEST(StabilityThreshold, LargePinningGainIsStable) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, kKappa, rho);
  const Eigen::MatrixXd minus_l = dense_weights(g, w) / rho - Eigen::MatrixXd::Identity(4, 4);
  const double frozen = max_real(eigenvalues(minus_l.bottomRightCorner(3, 3)));
  ASSERT_LT(frozen, -0.1);
  for (double b : {1e6, 1e10, 1e12}) {
    for (double gain : {1e-9, 1.0, 1e9}) {
      const std::vector<double> pin = {b, 0.0, 0.0, 0.0};
      const LoopSpectrum s = analyze_first_order({&g, w, rho, pin, gain});
      EXPECT_TRUE(s.stable) << "b=" << b << " g=" << gain << " abscissa " << s.spectral_abscissa;
      const double tol = 2.0 * std::cbrt(1.0 / b) + std::cbrt(1e-15 * b);
      EXPECT_NEAR(s.spectral_abscissa / gain, frozen, tol) << "b=" << b << " g=" << gain;
    }
  }
}

// Extreme second-order gains: with kP = 1e8, kE = 1 the slow roots are -kE/(T kP) = -1e-8
// (s^2 - kP mu s - kE mu = 0 has the small root -c/q -> -kE/kP as |kP mu| grows) while
// ||A|| ~ 1e8: stable by the gain condition, which the verdict must follow. Tiny and huge
// gains on both sides of the condition agree with the explicit matrix where its eigenvalues
// resolve the abscissa.
TEST(StabilityThreshold, SecondOrderExtremeGains) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  const auto w = designed_weights(g, inverse(kKP), rho);
  const auto slow = analyze_second_order({&g, w, rho, 1e8, 1.0, 1.0});
  EXPECT_TRUE(*slow.condition_holds);
  EXPECT_TRUE(slow.closed_loop.stable) << slow.closed_loop.spectral_abscissa;
  EXPECT_NEAR(slow.closed_loop.spectral_abscissa, -1e-8, 1e-10);
  const Eigen::MatrixXd wm = dense_weights(g, w);
  struct Case {
    double kp, ke;
  };
  // bound 0.4224: ratio kP^2 / kE = 1 (stable), 0.1 (unstable), 1e6 (stable).
  for (Case c : {Case{1e-6, 1e-12}, Case{1e-6, 1e-11}, Case{1e6, 1e6}, Case{1e3, 1e7}}) {
    const auto a = analyze_second_order({&g, w, rho, c.kp, c.ke, 1.0});
    const double explicit_abscissa = explicit_second_order_abscissa(wm, rho, c.kp, c.ke, 1.0);
    EXPECT_EQ(a.closed_loop.stable, explicit_abscissa < 0.0)
        << "kP=" << c.kp << " kE=" << c.ke << " explicit " << explicit_abscissa;
    EXPECT_EQ(a.closed_loop.stable, *a.condition_holds);
  }
}

// ... while a numerically zero extra mode is never stable, at any scale: two disjoint rings
// give W/lambda - I a double zero (leaderless) or, with a leader in one ring only, a zero in the
// other ring's block, whatever the gain and pinning.
TEST(StabilityThreshold, NumericallyZeroExtraModeIsNeverStable) {
  Graph g = make_graph(6, {{0, 1}, {1, 2}, {2, 0}, {3, 4}, {4, 5}, {5, 3}});
  const auto w = designed_weights(g, std::vector<double>(6, 1.0), 1.0);
  for (double gain : {1e-9, 1.0, 1e9}) {
    const LoopSpectrum leaderless = analyze_first_order({&g, w, 1.0, {}, gain});
    EXPECT_FALSE(leaderless.stable) << "g=" << gain << " " << leaderless.spectral_abscissa;
    for (double b : {1.0, 1e10}) {
      const std::vector<double> pin = {b, 0.0, 0.0, 0.0, 0.0, 0.0};
      const LoopSpectrum pinned = analyze_first_order({&g, w, 1.0, pin, gain});
      EXPECT_FALSE(pinned.stable) << "g=" << gain << " b=" << b << " " << pinned.spectral_abscissa;
    }
  }
  for (double kp : {1e-6, 1.0, 1e8}) {
    const auto a = analyze_second_order({&g, w, 1.0, kp, 1.0, 1.0});
    EXPECT_FALSE(a.closed_loop.stable) << "kP=" << kp;
  }
}

// ---- Model verdict and refusal (model_stability.hpp) ------------------------------------------

ClosedLoopModel paper_model(double k_energy = 10.0) {
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  s.gains.k_energy = k_energy;
  return scenario_model(s);
}

TEST(ModelVerdict, DenseVerdictAndRefusal) {
  const ModelStability ok = analyze_model(paper_model());
  EXPECT_TRUE(ok.spectra_computed);
  EXPECT_EQ(ok.verdict(), std::optional<bool>(true));
  EXPECT_FALSE(instability_reason(ok, paper_model().gains).has_value());
  // kE = 1000: ratio 16 * 10 / 1000 = 0.16 < bound: verified unstable, refused with the bound.
  const ClosedLoopModel bad_model = paper_model(1000.0);
  const ModelStability bad = analyze_model(bad_model);
  EXPECT_EQ(bad.verdict(), std::optional<bool>(false));
  const auto why = instability_reason(bad, bad_model.gains);
  ASSERT_TRUE(why.has_value());
  EXPECT_NE(why->find("gain bound"), std::string::npos) << *why;
  EXPECT_NE(why->find("k_energy = 1000"), std::string::npos) << *why;
}

// Above the dense limit the second-order condition is not verified: the verdict is empty (never
// true), even for gains that are in fact unstable, and no refusal is made on it. The limit is an
// option, so the 4-agent model exercises it; a real 2001-agent model checks the default.
TEST(ModelVerdict, UnverifiedConditionIsNullNeverTrue) {
  ModelStabilityOptions small;
  small.dense_max_nodes = 3;
  for (double ke : {10.0, 1000.0}) {
    const ClosedLoopModel m = paper_model(ke);
    const ModelStability st = analyze_model(m, small);
    EXPECT_FALSE(st.spectra_computed);
    EXPECT_FALSE(st.verdict().has_value()) << "kE=" << ke;
    EXPECT_FALSE(instability_reason(st, m.gains).has_value());
    EXPECT_FALSE(st.soc.condition_holds.has_value());
  }
  GeneratorOptions gen;
  gen.nodes = kDenseSpectrumMaxNodes + 1;
  gen.seed = 11;
  Graph big = generate_graph(gen);
  std::vector<AgentParameters> agents(static_cast<std::size_t>(big.num_nodes()));
  for (auto& a : agents) a.droop_q = 1.0;
  agents[0].pinning_gain = 1.0;
  const ClosedLoopModel m = build_closed_loop(std::move(big), agents, ControlGains{});
  const ModelStability st = analyze_model(m);
  EXPECT_FALSE(st.spectra_computed);
  EXPECT_FALSE(st.verdict().has_value());
  // summary.json: "stability": {"stable": null}.
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  const auto summary = nlohmann::json::parse(summary_json(s, m, SimulationResult{}, st));
  ASSERT_TRUE(summary["stability"].contains("stable"));
  EXPECT_TRUE(summary["stability"]["stable"].is_null());
  const ClosedLoopModel pm = paper_model();
  const auto dense_summary =
      nlohmann::json::parse(summary_json(s, pm, SimulationResult{}, analyze_model(pm)));
  EXPECT_EQ(dense_summary["stability"]["stable"], true);
  EXPECT_EQ(
      nlohmann::json::parse(summary_json(
          s, pm, SimulationResult{}, analyze_model(paper_model(1000.0))))["stability"]["stable"],
      false);
  EXPECT_THROW(analyze_model(pm, ModelStabilityOptions{-1}), InputError);
}

// ---- One graph and target (analyze --graph) ----------------------------------------------------

TEST(GraphAnalysis, LeaderIsAnOptionValidatedByName) {
  Graph g = example_graph();
  const double rho = perron_root(dense_weights(g, ones_weights(g)));
  WeightDesign d;
  d.eigenvalue = rho;
  d.weights = designed_weights(g, kKappa, rho);
  GraphAnalysisOptions o;
  const GraphAnalysis first = analyze_graph(g, d, o);
  EXPECT_EQ(first.leader, 0);  // default: the first node
  o.leader = "a3";
  const GraphAnalysis third = analyze_graph(g, d, o);
  EXPECT_EQ(third.leader, 2);
  const std::vector<double> pin = {0.0, 0.0, 1.0, 0.0};
  EXPECT_NEAR(third.pinned.spectral_abscissa,
              analyze_first_order({&g, d.weights, rho, pin, 1.0}).spectral_abscissa, 1e-14);
  EXPECT_NE(first.pinned.spectral_abscissa, third.pinned.spectral_abscissa);
  o.leader = "nobody\n";
  try {
    analyze_graph(g, d, o, "edges.csv");
    ADD_FAILURE() << "unknown leader accepted";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "edges.csv");
    EXPECT_NE(std::string(e.what()).find("leader 'nobody\\x0a' is not an agent"), std::string::npos)
        << e.what();
  }
  o.leader = "";
  EXPECT_THROW(analyze_graph(g, d, o), InputError);
  o.leader.reset();
  o.k_power = -5.0;
  try {
    analyze_graph(g, d, o);
    ADD_FAILURE() << "k_power = -5 accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("k_power (kP) must be finite and > 0, got -5"),
              std::string::npos)
        << e.what();
  }
  o.k_power = 1.0;
  o.time_scale = std::numeric_limits<double>::infinity();
  EXPECT_THROW(analyze_graph(g, d, o), InputError);
}

// ---- The analyze command (apps/analyze.cc) -----------------------------------------------------

#ifdef PERRON_CLI
struct CliRun {
  int code = -1;
  std::string out, err;
};

class AnalyzeCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("perron-analyze-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::string file(const std::string& name, const std::string& contents) {
    const auto p = dir_ / name;
    std::ofstream(p) << contents;
    return p.string();
  }
  CliRun perron(const std::string& args) {
    const auto out = dir_ / "stdout.txt", err = dir_ / "stderr.txt";
    const std::string cmd =
        std::string(PERRON_CLI) + " " + args + " >" + out.string() + " 2>" + err.string();
    const int status = std::system(cmd.c_str());
    CliRun r;
    r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    r.out = read_file(out);
    r.err = read_file(err);
    return r;
  }
  std::filesystem::path dir_;
};

const char* kEdges = "source,target\n1,2\n2,3\n3,4\n4,1\n1,3\n";
const char* kTarget = "node,value\n1,1.12\n2,1.05\n3,1.01\n4,1.1\n";
const std::string kPaper = std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml";

TEST_F(AnalyzeCli, GraphOptionsWithAScenarioAreRefused) {
  for (const std::string opt : {"--kP -5", "--kE 3", "--time-scale 2", "--gain 1"}) {
    const CliRun r = perron("analyze " + kPaper + " " + opt);
    EXPECT_EQ(r.code, 2) << opt << ": " << r.out;
    EXPECT_EQ(r.err.rfind("perron: error: " + kPaper + ": " + opt + " given with a scenario", 0),
              0u)
        << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  }
}

TEST_F(AnalyzeCli, LeaderOption) {
  const std::string g = file("edges.csv", kEdges), t = file("target.csv", kTarget);
  const CliRun def = perron("analyze --graph " + g + " --target " + t);
  ASSERT_EQ(def.code, 0) << def.err;
  EXPECT_EQ(nlohmann::json::parse(def.out)["pinned"]["leader"], "1");
  const CliRun three = perron("analyze --graph " + g + " --target " + t + " --leader 3");
  ASSERT_EQ(three.code, 0) << three.err;
  const auto j = nlohmann::json::parse(three.out);
  EXPECT_EQ(j["pinned"]["leader"], "3");
  EXPECT_EQ(j["pinned"]["stable"], true);
  const CliRun bad = perron("analyze --graph " + g + " --target " + t + " --leader 9");
  EXPECT_EQ(bad.code, 2);
  EXPECT_EQ(bad.err.rfind("perron: error: " + g + ": leader '9' is not an agent", 0), 0u)
      << bad.err;
  const CliRun neg = perron("analyze --graph " + g + " --target " + t + " --kP -5");
  EXPECT_EQ(neg.code, 2);
  EXPECT_NE(neg.err.find("k_power (kP) must be finite and > 0, got -5"), std::string::npos)
      << neg.err;
}

// kE = 1e6 puts the smallest stable kP (sqrt(0.42 kE / T) ~ 205) above the search cap 100:
// analyze reports the recommendation as infeasible, with the reason, and exits 0.
TEST_F(AnalyzeCli, RecommendationAboveTheCapIsAValue) {
  std::string toml(paper_case_toml());
  const auto at = toml.find("k_energy = 10.0");
  ASSERT_NE(at, std::string::npos);
  toml.replace(at, std::string("k_energy = 10.0").size(), "k_energy = 1e6");
  const CliRun r = perron("analyze " + file("stiff.toml", toml));
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  const auto& rec = j["soc"]["recommended"];
  EXPECT_EQ(rec["feasible"], false);
  EXPECT_TRUE(rec["k_power"].is_null());
  EXPECT_GT(rec["min_power_gain"].get<double>(), 100.0);
  EXPECT_NE(rec["reason"].get<std::string>().find("exceeds max_power_gain"), std::string::npos);
  EXPECT_EQ(j["stable"], false);  // kP = 4 is far below it
  const auto ok = nlohmann::json::parse(perron("analyze " + kPaper).out);
  EXPECT_EQ(ok["soc"]["recommended"]["feasible"], true);
  EXPECT_GT(ok["soc"]["recommended"]["k_power"].get<double>(), 0.0);
}

// Above the dense limit analyze --graph runs Arnoldi: rightmost eigenvalues with converged
// flags, the gain bound unknown (null) and the verdict of a loop null unless it converged.
TEST_F(AnalyzeCli, SparsePathAboveTheDenseLimit) {
  const std::string d = (dir_ / "big").string();
  ASSERT_EQ(perron("generate --family random --nodes " +
                   std::to_string(kDenseSpectrumMaxNodes + 500) + " --seed 5 --out " + d)
                .code,
            0);
  const CliRun r = perron("analyze --graph " + d + "/edges.csv --target " + d + "/target.csv");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  for (const char* loop : {"leaderless", "pinned", "second_order"}) {
    const auto& l = j[loop];
    EXPECT_EQ(l["spectrum_complete"], false) << loop;
    ASSERT_TRUE(l["converged"].is_boolean()) << loop;
    EXPECT_EQ(l["stable"].is_null(), !l["converged"].get<bool>()) << loop;
    EXPECT_GE(l["rightmost_eigenvalues"].size(), 6u) << loop;
  }
  EXPECT_TRUE(j["second_order"]["gain_bound"].is_null());
  EXPECT_TRUE(j["second_order"]["condition_holds"].is_null());
  EXPECT_EQ(j["leaderless"]["structural_zero_modes"], 1);
  // The rightmost leaderless eigenvalue is the structural 0 (to Arnoldi's accuracy).
  EXPECT_NEAR(j["leaderless"]["rightmost_eigenvalues"][0][0].get<double>(), 0.0, 1e-8);
}
#endif  // PERRON_CLI

}  // namespace
}  // namespace perron
