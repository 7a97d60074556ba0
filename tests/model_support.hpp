#pragma once
// Seeded random fleets for the tests of the closed loop and of everything tested equal to it.
#include <random>
#include <vector>

#include "perron/closed_loop.hpp"

namespace perron::testing {

// A model on `graph`: kappa, KQ, KP in [0.3, 1.5], the first `leaders` agents pinned with
// references in [0.96, 1.2], random positive gains (T = 1 is the last field's default).
inline ClosedLoopModel random_model_on(Graph graph, int leaders, std::mt19937_64& rng) {
  const int n = graph.num_nodes();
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
  const ControlGains gains{u(rng) * 3, u(rng) * 3, u(rng) * 3, u(rng) * 3, u(rng) * 10, 1.0};
  return build_closed_loop(std::move(graph), agents, gains);
}

// A state with every entry uniform in [-1, 1].
inline std::vector<double> random_state(const ClosedLoopModel& m, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<double> x(m.state_size());
  for (double& v : x) v = u(rng);
  return x;
}

}  // namespace perron::testing
