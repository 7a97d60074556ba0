// The closed-loop right-hand side: the vectorised path equals the agent-level path, and both
// equal the matrix form of the corrected control laws built independently from the weights.
#include "perron/closed_loop.hpp"

#include <gtest/gtest.h>

#include <random>

#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

using testing::dense;

ClosedLoopModel random_model(int n, std::mt19937_64& rng, int leaders = 1) {
  Graph g = testing::random_strong_graph(n, 2 * n, rng);
  std::uniform_real_distribution<double> u(0.3, 1.5);
  std::vector<AgentParameters> agents(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    auto& a = agents[static_cast<std::size_t>(i)];
    a.kappa = u(rng);
    a.droop_q = u(rng);
    a.inv_capacity = u(rng);
    a.pinning_gain = i < leaders ? u(rng) : 0.0;
    a.reference = 0.9 + 0.2 * u(rng);
  }
  ControlGains gains{u(rng) * 3, u(rng) * 3, u(rng) * 3, u(rng) * 3, u(rng) * 10, 1.0};
  return build_closed_loop(std::move(g), agents, gains);
}

std::vector<double> random_state(const ClosedLoopModel& m, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<double> x(m.state_size());
  for (double& v : x) v = u(rng);
  return x;
}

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
