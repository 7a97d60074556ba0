// The closed-loop right-hand side: the vectorised path equals the agent-level path, and both
// equal the matrix form of the corrected control laws built independently from the weights.
#include "perron/closed_loop.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <unordered_set>

#include "model_support.hpp"
#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

using testing::dense;

// A random strongly connected graph without the dense n x n bookkeeping of
// testing::random_strong_graph (for large n): a random cycle plus `extra` random links.
Graph large_random_graph(int n, int extra, std::mt19937_64& rng) {
  std::vector<NodeIndex> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  std::unordered_set<std::uint64_t> seen;
  std::vector<Link> links;
  auto add = [&](NodeIndex s, NodeIndex t) {
    if (s == t) return;
    if (seen.insert((static_cast<std::uint64_t>(s) << 32) | static_cast<std::uint32_t>(t)).second)
      links.push_back({s, t});
  };
  for (int k = 0; k < n; ++k)
    add(order[static_cast<std::size_t>(k)], order[static_cast<std::size_t>((k + 1) % n)]);
  std::uniform_int_distribution<NodeIndex> pick(0, n - 1);
  for (int k = 0; k < extra; ++k) add(pick(rng), pick(rng));
  std::vector<std::string> ids;
  for (int i = 0; i < n; ++i) ids.push_back(std::to_string(i));
  return Graph::from_links(ids, links);
}

ClosedLoopModel random_model(int n, std::mt19937_64& rng, int leaders = 1) {
  Graph g =
      n > 2000 ? large_random_graph(n, 2 * n, rng) : testing::random_strong_graph(n, 2 * n, rng);
  return testing::random_model_on(std::move(g), leaders, rng);
}

using testing::random_state;

TEST(ClosedLoop, VectorisedEqualsAgentwiseOnRandomStates) {
  std::mt19937_64 rng(20261214);
  for (int trial = 0; trial < 30; ++trial) {
    const ClosedLoopModel m = random_model(3 + trial, rng, 1 + trial % 3);
    const auto refs = model_references(m);
    const auto x = random_state(m, rng);
    std::vector<double> a(x.size()), b(x.size()),
        work(2 * static_cast<std::size_t>(m.num_agents()));
    closed_loop_rhs(m, refs, x, a, work);
    closed_loop_rhs_agentwise(m, refs, x, b);
    for (std::size_t k = 0; k < x.size(); ++k)
      EXPECT_NEAR(a[k], b[k], 1e-13) << "trial " << trial << " k " << k;
  }
}

// The structured path ((v_i/s_i) sum_j v_j m_j from interleaved scaled messages) equals the
// general weighted path and the agent-level path to 1e-13 relative, on random graphs and states.
TEST(ClosedLoop, StructuredEqualsWeightedAndAgentwise) {
  std::mt19937_64 rng(424242);
  for (int trial = 0; trial < 40; ++trial) {
    const ClosedLoopModel m = random_model(3 + 2 * trial, rng, 1 + trial % 4);
    ASSERT_TRUE(m.structured);
    const auto n = static_cast<std::size_t>(m.num_agents());
    ASSERT_EQ(m.row_scales.size(), n);
    ASSERT_EQ(m.message_scales.size(), n);
    const auto refs = model_references(m);
    std::vector<double> x = random_state(m, rng);
    // Large-magnitude states too (relative, not absolute, agreement).
    if (trial % 2 == 1)
      for (double& v : x) v *= 1e3;
    std::vector<double> fast(x.size()), general(x.size()), agentwise(x.size());
    std::vector<double> work(rhs_workspace_size(m));
    closed_loop_rhs(m, refs, x, fast, work);
    closed_loop_rhs_weighted(m, refs, x, general, work);
    ClosedLoopModel g = m;
    g.structured = false;
    closed_loop_rhs_agentwise(g, refs, x, agentwise);
    // The scale of the terms that cancel in each derivative.
    double scale = 0.0;
    for (double v : x) scale = std::max(scale, std::abs(v));
    for (const auto& a : m.agents)
      scale = std::max(scale, std::abs(m.gains.soc_reference) / a.inv_capacity);
    const double gain =
        std::max({m.gains.k_voltage, m.gains.k_reactive, m.gains.k_power, m.gains.k_energy, 1.0}) *
        10.0;
    for (std::size_t k = 0; k < x.size(); ++k) {
      const double tol = 1e-13 * std::max(std::abs(general[k]), gain * scale);
      EXPECT_NEAR(fast[k], general[k], tol) << "trial " << trial << " k " << k;
      EXPECT_NEAR(fast[k], agentwise[k], tol) << "trial " << trial << " k " << k;
    }
    // A too-small workspace (2n, the general path's) still gives the same result.
    std::vector<double> small_work(2 * n), fast2(x.size());
    closed_loop_rhs(m, refs, x, fast2, small_work);
    EXPECT_EQ(fast, fast2);
  }
}

// Weights without the closed-form structure: assemble_closed_loop + enable_structured_path
// refuses them, and the model keeps the general weighted path.
TEST(ClosedLoop, NonClosedFormWeightsUseGeneralPath) {
  std::mt19937_64 rng(31);
  const ClosedLoopModel m = random_model(15, rng, 2);
  WeightDesign dv = m.voltage_design;
  std::uniform_real_distribution<double> u(0.9, 1.1);
  for (double& w : dv.weights) w *= u(rng);
  ClosedLoopModel other = assemble_closed_loop(m.graph, m.agents, m.gains, m.spectral_radius, dv,
                                               m.reactive_design, m.power_design);
  EXPECT_FALSE(other.structured);
  EXPECT_FALSE(enable_structured_path(other));
  EXPECT_FALSE(other.structured);
  const auto refs = model_references(other);
  const auto x = random_state(other, rng);
  std::vector<double> a(x.size()), b(x.size()), work(rhs_workspace_size(other));
  closed_loop_rhs(other, refs, x, a, work);
  closed_loop_rhs_agentwise(other, refs, x, b);
  for (std::size_t k = 0; k < x.size(); ++k) EXPECT_NEAR(a[k], b[k], 1e-13) << k;
  // The unperturbed designs are accepted.
  ClosedLoopModel same = assemble_closed_loop(m.graph, m.agents, m.gains, m.spectral_radius,
                                              m.voltage_design, m.reactive_design, m.power_design);
  EXPECT_FALSE(same.structured);
  EXPECT_TRUE(enable_structured_path(same));
  EXPECT_TRUE(same.structured);
  // Bad designs are input errors.
  WeightDesign bad = m.power_design;
  bad.weights.pop_back();
  EXPECT_THROW(assemble_closed_loop(m.graph, m.agents, m.gains, m.spectral_radius, m.voltage_design,
                                    m.reactive_design, bad),
               InputError);
}

// Bitwise identical results for any thread count (each row summed by one thread, in order).
TEST(ClosedLoop, ResultIndependentOfThreadCount) {
  std::mt19937_64 rng(2024);
  ClosedLoopModel m = random_model(30000, rng, 5);
  const auto refs = model_references(m);
  const auto x = random_state(m, rng);
  std::vector<double> work(rhs_workspace_size(m));
  for (bool structured : {true, false}) {
    m.structured = structured;
    std::vector<double> one(x.size()), two(x.size()), three(x.size());
    m.threads = 1;
    closed_loop_rhs(m, refs, x, one, work);
    m.threads = 2;
    closed_loop_rhs(m, refs, x, two, work);
    m.threads = 3;
    closed_loop_rhs(m, refs, x, three, work);
    EXPECT_EQ(one, two) << "structured " << structured;
    EXPECT_EQ(one, three) << "structured " << structured;
  }
}

// Matrix form: V = Vn - KQ Q,  dV = kV (Wv/l - I - B) V + kV B (kappa o Vr),  dQ = kQ (Wq/l - I) Q,
// dVn = dV + KQ dQ,  dE = -(1/T) KP P,  Ed = (E0 - E)/KP,  dP = kP (Wp/l - I) P + kE (Wp/l - I) Ed.
TEST(ClosedLoop, EqualsMatrixFormOfCorrectedLaws) {
  std::mt19937_64 rng(7);
  for (int trial = 0; trial < 10; ++trial) {
    const ClosedLoopModel m = random_model(5 + trial, rng, 2);
    const int n = m.num_agents();
    const auto x = random_state(m, rng);
    std::vector<double> dx(x.size()), work(2 * static_cast<std::size_t>(n));
    const auto refs = model_references(m);
    closed_loop_rhs(m, refs, x, dx, work);
    const Eigen::MatrixXd I = Eigen::MatrixXd::Identity(n, n);
    const Eigen::MatrixXd Wv =
        dense(m.graph, m.voltage_design.weights) / m.voltage_design.eigenvalue;
    const Eigen::MatrixXd Wq =
        dense(m.graph, m.reactive_design.weights) / m.reactive_design.eigenvalue;
    const Eigen::MatrixXd Wp = dense(m.graph, m.power_design.weights) / m.power_design.eigenvalue;
    Eigen::VectorXd vn(n), q(n), e(n), p(n), kq(n), kp(n), b(n), target(n);
    for (int i = 0; i < n; ++i) {
      vn[i] = x[i], q[i] = x[n + i], e[i] = x[2 * n + i], p[i] = x[3 * n + i];
      const auto& a = m.agents[static_cast<std::size_t>(i)];
      kq[i] = a.droop_q, kp[i] = a.inv_capacity, b[i] = a.pinning_gain,
      target[i] = a.kappa * a.reference;
    }
    const auto& g = m.gains;
    const Eigen::VectorXd v = vn - kq.cwiseProduct(q);
    const Eigen::VectorXd dv = g.k_voltage * ((Wv - I) * v + b.cwiseProduct(target - v));
    const Eigen::VectorXd dq = g.k_reactive * (Wq - I) * q;
    const Eigen::VectorXd ed =
        (Eigen::VectorXd::Constant(n, g.soc_reference) - e).cwiseQuotient(kp);
    const Eigen::VectorXd dp = g.k_power * (Wp - I) * p + g.k_energy * (Wp - I) * ed;
    const Eigen::VectorXd de = -kp.cwiseProduct(p) / g.time_scale;
    const Eigen::VectorXd dvn = dv + kq.cwiseProduct(dq);
    for (int i = 0; i < n; ++i) {
      EXPECT_NEAR(dx[i], dvn[i], 1e-12);
      EXPECT_NEAR(dx[n + i], dq[i], 1e-12);
      EXPECT_NEAR(dx[2 * n + i], de[i], 1e-12);
      EXPECT_NEAR(dx[3 * n + i], dp[i], 1e-12);
    }
  }
}

// The objectives are equilibria: V = kappa Vr, KQ Q common, E common with KP P common and zero.
// Without the 1/rho of the corrected eq. Eu (or with per-agent SoC references) these states
// would not be equilibria.
TEST(ClosedLoop, ObjectivesAreEquilibria) {
  std::mt19937_64 rng(11);
  const ClosedLoopModel m = random_model(12, rng, 1);
  const int n = m.num_agents();
  std::vector<double> x(m.state_size());
  for (int i = 0; i < n; ++i) {
    const auto& a = m.agents[static_cast<std::size_t>(i)];
    const double q = 0.3 / a.droop_q;  // KQ Q = 0.3 for everyone
    x[n + i] = q;
    x[i] = a.kappa * m.agents[0].reference + a.droop_q * q;  // V = kappa Vr
    x[2 * n + i] = 0.4;                                      // balanced SoC
    x[3 * n + i] = 0.0;
  }
  // Every agent's own reference must equal the leader's for V = kappa Vr to be the target.
  std::vector<double> same(static_cast<std::size_t>(n), m.agents[0].reference);
  std::vector<double> dx(x.size()), work(2 * static_cast<std::size_t>(n));
  closed_loop_rhs(m, same, x, dx, work);
  for (std::size_t k = 0; k < dx.size(); ++k) EXPECT_NEAR(dx[k], 0.0, 1e-12) << k;
}

TEST(ClosedLoop, VoltageEquilibriumIsKappaTimesReference) {
  std::mt19937_64 rng(5);
  ClosedLoopModel m = random_model(40, rng, 3);
  std::vector<double> refs(40, 1.05);
  const auto v = voltage_equilibrium(m, refs);
  for (int i = 0; i < 40; ++i)
    EXPECT_NEAR(v[static_cast<std::size_t>(i)], m.agents[static_cast<std::size_t>(i)].kappa * 1.05,
                1e-10);
}

// Containment: leaders with different references; V*_i / kappa_i lies in the hull of the
// leaders' references, and V* solves (I + B - Wv/l) V = B (kappa o Vr).
TEST(ClosedLoop, ContainmentEquilibriumInsideScaledHull) {
  std::mt19937_64 rng(99);
  for (int trial = 0; trial < 10; ++trial) {
    ClosedLoopModel m = random_model(30, rng, 3);
    auto refs = model_references(m);
    double lo = 1e9, hi = -1e9;
    for (int i = 0; i < 3; ++i)
      lo = std::min(lo, refs[static_cast<std::size_t>(i)]),
      hi = std::max(hi, refs[static_cast<std::size_t>(i)]);
    const auto v = voltage_equilibrium(m, refs);
    const int n = m.num_agents();
    const Eigen::MatrixXd Wv =
        dense(m.graph, m.voltage_design.weights) / m.voltage_design.eigenvalue;
    for (int i = 0; i < n; ++i) {
      const auto& a = m.agents[static_cast<std::size_t>(i)];
      const double ratio = v[static_cast<std::size_t>(i)] / a.kappa;
      EXPECT_GE(ratio, lo - 1e-10);
      EXPECT_LE(ratio, hi + 1e-10);
      double row = (1.0 + a.pinning_gain) * v[static_cast<std::size_t>(i)] -
                   a.pinning_gain * a.kappa * refs[static_cast<std::size_t>(i)];
      for (int j = 0; j < n; ++j) row -= Wv(i, j) * v[static_cast<std::size_t>(j)];
      EXPECT_NEAR(row, 0.0, 1e-10);
    }
  }
}

// A slowly mixing ring with weakly pinned leaders of different references: the voltage
// equilibrium is checked against a dense LU of the same system (BiCGSTAB alone stalls here; its
// answer was used unchecked).
TEST(ClosedLoop, VoltageEquilibriumSolvesIllConditionedSystems) {
  const int n = 400;
  std::vector<Link> links;
  for (int i = 0; i < n; ++i) links.push_back({i, (i + 1) % n});
  links.push_back({0, n / 2});
  const Graph g = Graph::from_links(testing::numbered_ids(n), links);
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0.5, 2.0);
  std::vector<AgentParameters> agents(static_cast<std::size_t>(n));
  for (auto& a : agents) {
    a.kappa = u(rng);
    a.droop_q = u(rng);
    a.inv_capacity = u(rng);
  }
  for (const int leader : {0, n / 3, 2 * n / 3}) {
    auto& a = agents[static_cast<std::size_t>(leader)];
    a.pinning_gain = 1e-7;
    a.reference = 0.9 + 0.1 * leader / n;
  }
  const ClosedLoopModel m = build_closed_loop(g, agents, ControlGains{});
  const auto refs = model_references(m);
  const std::vector<double> v = voltage_equilibrium(m, refs);
  Eigen::MatrixXd a = -dense(m.graph, m.voltage_design.weights) / m.voltage_design.eigenvalue;
  Eigen::VectorXd b(n);
  for (int i = 0; i < n; ++i) {
    const auto& ai = m.agents[static_cast<std::size_t>(i)];
    a(i, i) += 1.0 + ai.pinning_gain;
    b(i) = ai.pinning_gain * ai.kappa * refs[static_cast<std::size_t>(i)];
  }
  const Eigen::VectorXd exact = a.partialPivLu().solve(b);
  for (int i = 0; i < n; ++i) EXPECT_NEAR(v[static_cast<std::size_t>(i)], exact(i), 1e-7) << i;
}

TEST(ClosedLoop, RejectsBadParameters) {
  std::mt19937_64 rng(1);
  Graph g = testing::random_strong_graph(4, 2, rng);
  std::vector<AgentParameters> agents(4);
  agents[0].pinning_gain = 1.0;
  agents[2].droop_q = 1.0;
  for (auto& a : agents) a.droop_q = 0.5;
  ControlGains gains;
  auto bad = agents;
  bad[1].kappa = -1.0;
  EXPECT_THROW(build_closed_loop(g, bad, gains), InputError);
  bad = agents;
  bad[0].pinning_gain = 0.0;
  EXPECT_THROW(build_closed_loop(g, bad, gains), InputError);  // no leader
  ControlGains bad_gains;
  bad_gains.k_power = 0.0;
  EXPECT_THROW(build_closed_loop(g, agents, bad_gains), InputError);
  Graph path = Graph::from_links({"a", "b"}, std::vector<Link>{{0, 1}});
  EXPECT_THROW(build_closed_loop(path, std::vector<AgentParameters>(2, agents[0]), gains),
               InputError);
  EXPECT_NO_THROW(build_closed_loop(g, agents, gains));
}

}  // namespace
}  // namespace perron
