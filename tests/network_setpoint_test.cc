// The network plant's set-point mapping (docs/theory.md 10.4): one integrator per physical knob
// (the EMF offset u_i, |E_i| = u_i - n_i (Qf_i - q_set_i), and p_set_i), so that the
// over-determined compromise is an equilibrium of the states: every set-point rate tends to 0
// and the set points stay bounded; limits with conditional integration hold in every sample and
// release without windup.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "perron/network/scenario_run.hpp"
#include "perron/scenario.hpp"

namespace perron::network {
namespace {

const std::filesystem::path kExamples =
    std::filesystem::path(PERRON_SOURCE_DIR) / "examples/network";

struct ExampleRun {
  NetworkSimulationResult result;
  double u_lo = 1e9, u_hi = -1e9;  // range of u over the agents at the end
};

ExampleRun run_example(const std::string& name) {
  Scenario s = load_scenario(kExamples / name);
  // Long enough for the slowest loop to settle after the last event (the rates decay
  // exponentially; the examples' own durations stop earlier on bidram and case33bw).
  s.duration = std::max(s.duration, 300.0);
  const ClosedLoopModel model = scenario_model(s);
  const SimulationOptions options = scenario_options(s, model);
  ExampleRun r{run_network_scenario(s, model, options)};
  const auto& y = r.result.final_state;
  for (NodeIndex i = 0; i < model.num_agents(); ++i) {
    r.u_lo = std::min(r.u_lo, y[i * kInverterStates + kU]);
    r.u_hi = std::max(r.u_hi, y[i * kInverterStates + kU]);
  }
  return r;
}

// On paper_feeder the old two-integrator mapping drifted Vn to 2.5 p.u. (and q_set the other
// way) by 80 s; with u the rates vanish and u stays in a physical range.
TEST(NetworkSetpoints, ExamplesEndWithEverySetPointRateAtZero) {
  for (const char* name :
       {"paper_feeder.toml", "bidram_4der.toml", "case33bw.toml", "case33bw_islanded.toml"}) {
    SCOPED_TRACE(name);
    const ExampleRun r = run_example(name);
    ASSERT_TRUE(r.result.base.completed) << r.result.base.failure;
    EXPECT_LT(r.result.final_setpoint_rate, 1e-4);
    EXPECT_LT(r.result.final_restoration_rate, 1e-3);
    EXPECT_GT(r.u_lo, 0.8);
    EXPECT_LT(r.u_hi, 1.2);
    std::printf("%s: max |u'|, |p_set'| %.3g, |rho'| %.3g, u in [%.4f, %.4f]\n", name,
                r.result.final_setpoint_rate, r.result.final_restoration_rate, r.u_lo, r.u_hi);
  }
}

// paper_feeder with v_max just below the u the fleet settles at: u never leaves [v_min, v_max]
// in any sample; released (limits off, from the held state), the fleet reaches the unlimited
// compromise (conditional integration kept no wound-up integral to unwind).
TEST(NetworkSetpoints, VoltageLimitHoldsInEverySampleAndReleasesWithoutWindup) {
  Scenario s = load_scenario(kExamples / "paper_feeder.toml");
  s.duration = 40.0;  // both load steps are at 20 s; the fleet settles before 40 s
  s.events.erase(std::remove_if(s.events.begin(), s.events.end(),
                                [](const EventSpec& e) { return e.event.time > 20.0; }),
                 s.events.end());
  const ClosedLoopModel model = scenario_model(s);
  const SimulationOptions options = scenario_options(s, model);
  const NetworkSimulationResult free = run_network_scenario(s, model, options);
  ASSERT_TRUE(free.base.completed) << free.base.failure;
  const int n = static_cast<int>(model.num_agents());
  const auto u_of = [&](const std::vector<double>& y, int i) {
    return y[i * kInverterStates + kU];
  };
  double u_max = 0.0;
  for (int i = 0; i < n; ++i) u_max = std::max(u_max, u_of(free.final_state, i));
  ASSERT_GT(u_max, 1.0 + 1e-3);  // the limit below must bind
  Scenario held = s;
  held.network->plant.v_max = 1.0 + 0.5 * (u_max - 1.0);
  const NetworkSimulationResult h = run_network_scenario(held, model, options);
  ASSERT_TRUE(h.base.completed) << h.base.failure;
  // Rows: V, Q, u, SoC, P per recorded agent (all agents).
  for (const auto& row : h.base.rows)
    for (int i = 0; i < n; ++i) {
      EXPECT_LE(row[2 * n + i], held.network->plant.v_max + 1e-6);
      EXPECT_GE(row[2 * n + i], held.network->plant.v_min - 1e-6);
    }
  // Released: the same network (loads after the steps) from the held state, limits off.
  Scenario released = s;
  released.network->plant.setpoint_limits = false;
  const Network net(*released.network);
  NetworkPlantOptions o = released.network->plant;
  NetworkPlantEquations eqs(net, model, o);
  for (const Event& e : options.events)
    if (e.kind == EventKind::kLoad) eqs.add_load(static_cast<int>(e.agent), e.dP, e.dQ);
  NetworkSimulationOptions ro;
  ro.simulation = options;
  ro.simulation.events.clear();
  ro.simulation.duration = 40.0;
  const NetworkSimulationResult r = simulate_network(eqs, h.final_state, ro);
  ASSERT_TRUE(r.base.completed) << r.base.failure;
  EXPECT_LT(r.final_setpoint_rate, 1e-4);
  for (int i = 0; i < n; ++i)
    EXPECT_NEAR(u_of(r.final_state, i), u_of(free.final_state, i), 1e-3) << i;
}

}  // namespace
}  // namespace perron::network
