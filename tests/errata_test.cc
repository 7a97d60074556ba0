// Errata E0 and E3 of the paper at the level of the model (E1, E2 and E4 are in
// stability_test.cc, against closed-loop eigenvalues). Each test would fail on the paper's form.
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <span>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/control_law.hpp"
#include "perron/error.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"
#include "perron/weights.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

// E0: "directed and connected" is not enough. Cycle 1->2->3->1 plus 4->1 (agent 4 receives
// nothing): rho(Z) = 1 and the Perron vector has a zero entry, so no positive target can be
// prescribed. perron refuses the graph, naming its components.
TEST(Errata, E0WeaklyConnectedGraphHasNoPositivePerronVector) {
  const Graph g =
      Graph::from_links({"1", "2", "3", "4"}, std::vector<Link>{{0, 1}, {1, 2}, {2, 0}, {3, 0}});
  const Eigen::MatrixXd z = testing::dense(g, std::vector<double>(4, 1.0));
  Eigen::EigenSolver<Eigen::MatrixXd> es(z);
  int k = 0;
  for (int i = 1; i < 4; ++i) {
    if (es.eigenvalues()[i].real() > es.eigenvalues()[k].real()) k = i;
  }
  EXPECT_NEAR(es.eigenvalues()[k].real(), 1.0, 1e-12);
  EXPECT_NEAR(std::abs(es.eigenvectors().col(k)[3]), 0.0, 1e-12);  // agent 4's centrality is 0
  try {
    design_weights(g, std::vector<double>{1, 1, 1, 1}, 1.0);
    ADD_FAILURE() << "a graph that is not strongly connected was accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("not strongly connected"), std::string::npos) << e.what();
  }
}

// The law of control_law.hpp evaluated agent by agent with a per-agent SoC reference: agent j
// computes its Ed_j = (E_ref,j - E_j)/KP_j with its own gains.soc_reference = E_ref,j, as the
// paper's E_d,i = (E_0i - E_i)/KP_i does with E_0i = E_i(0).
void per_agent_reference_rhs(const ClosedLoopModel& m, std::span<const double> soc_reference,
                             std::span<const double> x, std::span<double> dx) {
  const NodeIndex n = m.num_agents();
  const auto offsets = m.graph.row_offsets();
  const auto nbrs = m.graph.in_neighbours();
  auto gains_of = [&](NodeIndex i) {
    ControlGains g = m.gains;
    g.soc_reference = soc_reference[static_cast<std::size_t>(i)];
    return g;
  };
  std::vector<AgentMessage> sent(static_cast<std::size_t>(n));
  for (NodeIndex j = 0; j < n; ++j) {
    sent[static_cast<std::size_t>(j)] =
        make_message(m.agents[static_cast<std::size_t>(j)], gains_of(j), agent_state(x, n, j));
  }
  for (NodeIndex i = 0; i < n; ++i) {
    const auto b = static_cast<std::size_t>(offsets[static_cast<std::size_t>(i)]);
    const auto e = static_cast<std::size_t>(offsets[static_cast<std::size_t>(i) + 1]);
    std::vector<AgentMessage> received;
    for (std::size_t k = b; k < e; ++k) received.push_back(sent[static_cast<std::size_t>(nbrs[k])]);
    const NeighbourAverages avg =
        accumulate_messages(received, std::span(m.scaled_voltage).subspan(b, e - b),
                            std::span(m.scaled_reactive).subspan(b, e - b),
                            std::span(m.scaled_power).subspan(b, e - b));
    const AgentDerivative d = agent_derivative(m.agents[static_cast<std::size_t>(i)], gains_of(i),
                                               agent_state(x, n, i), avg);
    const auto ii = static_cast<std::size_t>(i), nn = static_cast<std::size_t>(n);
    dx[ii] = d.vn;
    dx[nn + ii] = d.q;
    dx[2 * nn + ii] = d.e;
    dx[3 * nn + ii] = d.p;
  }
}

// Classical RK4 with a fixed step (the law is linear and its rates are O(1): h = 5 ms is
// accurate to far below the tolerances used here).
std::vector<double> integrate(const ClosedLoopModel& m, std::span<const double> soc_reference,
                              std::vector<double> x, double duration) {
  const double h = 0.005;
  const auto steps = static_cast<int>(std::lround(duration / h));
  const std::size_t dim = x.size();
  std::vector<double> k1(dim), k2(dim), k3(dim), k4(dim), y(dim);
  auto f = [&](const std::vector<double>& at, std::vector<double>& out) {
    per_agent_reference_rhs(m, soc_reference, at, out);
  };
  for (int s = 0; s < steps; ++s) {
    f(x, k1);
    for (std::size_t r = 0; r < dim; ++r) y[r] = x[r] + 0.5 * h * k1[r];
    f(y, k2);
    for (std::size_t r = 0; r < dim; ++r) y[r] = x[r] + 0.5 * h * k2[r];
    f(y, k3);
    for (std::size_t r = 0; r < dim; ++r) y[r] = x[r] + h * k3[r];
    f(y, k4);
    for (std::size_t r = 0; r < dim; ++r) x[r] += h / 6.0 * (k1[r] + 2 * k2[r] + 2 * k3[r] + k4[r]);
  }
  return x;
}

double soc_spread(const std::vector<double>& x, NodeIndex n) {
  double lo = 1e300, hi = -1e300;
  for (NodeIndex i = 0; i < n; ++i) {
    lo = std::min(lo, agent_state(x, n, i).e);
    hi = std::max(hi, agent_state(x, n, i).e);
  }
  return hi - lo;
}

// E3: with each agent's own initial SoC as its reference (the paper's E_d,i = (E_0i - E_i)/KP_i,
// E_0i = E_i(0)) consensus of KP Ed keeps the initial SoC differences; with the common reference
// E0 the SoCs balance. Both variants are integrated here from the same initial state with the
// same per-agent law (agent_derivative), differing only in the reference each agent uses.
// Why: under the paper's law e_i = E_i - E_0i + E0 obeys exactly the corrected law from
// e_i(0) = E0, an equilibrium of the SoC loop (Ed = 0), so E_i - E_0i stays common to all
// agents and the spread of E stays that of E(0); the corrected law drives Ed to consensus
// KP_i Ed_i = c, and with the P loop at rest (P -> 0 shares, E' = -KP P / T) to Ed = 0, E = E0.
TEST(Errata, E3CommonSocReferenceBalancesPerAgentReferenceDoesNot) {
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  s.events.clear();
  const ClosedLoopModel m = scenario_model(s);
  const NodeIndex n = m.num_agents();
  const std::vector<double> x0 = initial_state(s, m);
  std::vector<double> own(static_cast<std::size_t>(n)), common(static_cast<std::size_t>(n));
  for (NodeIndex i = 0; i < n; ++i) {
    own[static_cast<std::size_t>(i)] = agent_state(x0, n, i).e;  // E_0i = E_i(0)
    common[static_cast<std::size_t>(i)] = s.gains.soc_reference;
  }
  const double initial_spread = soc_spread(x0, n);
  ASSERT_NEAR(initial_spread, 0.2, 1e-12);  // 0.90 - 0.70

  // The agent-by-agent evaluation with the common reference is the simulated law.
  std::vector<double> f_law(x0.size()), f_here(x0.size()), work(rhs_workspace_size(m));
  closed_loop_rhs(m, model_references(m), x0, f_law, work);
  per_agent_reference_rhs(m, common, x0, f_here);
  for (std::size_t r = 0; r < x0.size(); ++r) ASSERT_NEAR(f_here[r], f_law[r], 1e-12) << r;
  // ... and the per-agent reference is a different law (else the test below proves nothing).
  per_agent_reference_rhs(m, own, x0, f_here);
  double differs = 0.0;
  for (std::size_t r = 0; r < x0.size(); ++r)
    differs = std::max(differs, std::abs(f_here[r] - f_law[r]));
  ASSERT_GT(differs, 1e-3);

  const double duration = 60.0;
  const std::vector<double> corrected = integrate(m, common, x0, duration);
  const std::vector<double> paper = integrate(m, own, x0, duration);
  EXPECT_LT(soc_spread(corrected, n), 1e-5);                // balanced
  EXPECT_NEAR(soc_spread(paper, n), initial_spread, 1e-6);  // the imbalance is kept
  // The shift identity, against the simulator: E_paper(t) = e(t) + E_0i - E0, e started at E0.
  Scenario shifted = s;
  shifted.duration = duration;
  for (auto& a : shifted.agents) a.soc0 = s.gains.soc_reference;
  const SimulationResult e = simulate(m, initial_state(shifted, m), scenario_options(shifted, m));
  ASSERT_TRUE(e.completed);
  for (NodeIndex i = 0; i < n; ++i) {
    const auto ii = static_cast<std::size_t>(i);
    EXPECT_NEAR(agent_state(paper, n, i).e,
                e.soc.final_values[ii] + own[ii] - s.gains.soc_reference, 1e-5)
        << m.graph.id(i);
  }
}

}  // namespace
}  // namespace perron
