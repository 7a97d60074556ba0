// Errata E0 and E3 of the paper at the level of the model (E1, E2 and E4 are in
// stability_test.cc, against closed-loop eigenvalues). Each test would fail on the paper's form.
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>

#include "perron/closed_loop.hpp"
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

// E3: with each agent's own initial SoC as its reference (the paper's E_d,i = (E_0i - E_i)/KP_i)
// consensus of KP Ed keeps the initial SoC differences; with the common reference E0 the SoCs
// balance. Under the paper's law the shifted state e_i = E_i - E_0i + E0 obeys exactly the
// corrected law, so the paper's trajectory is E_i(t) = e_i(t) + E_0i - E0 where e is the
// corrected model started from e_i(0) = E0 for all i.
TEST(Errata, E3CommonSocReferenceBalancesPerAgentReferenceDoesNot) {
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  s.events.clear();
  s.duration = 60.0;
  s.output_interval = 1.0;
  const ClosedLoopModel m = scenario_model(s);
  const std::vector<double> initial_soc{s.agents[0].soc0, s.agents[1].soc0, s.agents[2].soc0,
                                        s.agents[3].soc0};
  const double initial_spread = 0.2;  // 0.90 - 0.70
  // Corrected law from the unequal initial SoCs: balanced at the end.
  const SimulationResult ours = simulate(m, initial_state(s, m), scenario_options(s, m));
  ASSERT_TRUE(ours.completed);
  EXPECT_LT(ours.soc.final_error, 1e-5);
  // Paper's law, via the shift.
  Scenario shifted = s;
  for (auto& a : shifted.agents) a.soc0 = s.gains.soc_reference;
  const SimulationResult e = simulate(m, initial_state(shifted, m), scenario_options(shifted, m));
  ASSERT_TRUE(e.completed);
  double lo = 1e9, hi = -1e9;
  for (int i = 0; i < 4; ++i) {
    const double paper_soc = e.soc.final_values[static_cast<std::size_t>(i)] +
                             initial_soc[static_cast<std::size_t>(i)] - s.gains.soc_reference;
    lo = std::min(lo, paper_soc);
    hi = std::max(hi, paper_soc);
  }
  EXPECT_NEAR(hi - lo, initial_spread, 1e-6);  // the imbalance is preserved
}

}  // namespace
}  // namespace perron
