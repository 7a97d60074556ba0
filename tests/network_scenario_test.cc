// `perron simulate` on the network plant: the scenario glue (network/scenario_run.hpp) and the
// files it writes, on the paper's fleet and load steps over a 4-bus radial LV feeder built in
// code (the TOML tables are read by src/scenario_network.cc, tested elsewhere).
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "perron/model_stability.hpp"
#include "perron/network/scenario_run.hpp"
#include "perron/scenario.hpp"

namespace perron::network {
namespace {

// The paper case (4 BESSs, its gains and two load steps) on a radial feeder 1-2-3-4 with lines
// 0.04 + j0.02 p.u. (the prototype), couplings 0.01 + j0.08 p.u., a constant-power
// load p0 + j q0 of the BESS at every bus, droops n = 0.1 KQ, m = 0.05 KP, batteries 1/KP kWh.
Scenario paper_feeder(bool secondary) {
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  s.plant = PlantModel::kNetwork;
  s.secondary = secondary;
  s.output_interval = 0.1;
  s.solver.rtol = 1e-8;
  s.solver.atol = 1e-10;
  NetworkSpec n;
  n.mode = NetworkMode::kIslanded;
  n.base_mva = 0.01;
  n.frequency_hz = 50.0;
  for (int i = 0; i < 4; ++i) n.buses.push_back({std::to_string(i + 1), 0.4, {}});
  for (int i = 0; i < 3; ++i) n.lines.push_back({i, i + 1, 0.04, 0.02, 0.0, {}});
  for (int i = 0; i < 4; ++i) {
    const AgentSpec& a = s.agents[i];
    Load d;
    d.bus = i;
    d.p = a.p0;
    d.q = a.q0;
    d.model = LoadModel::kPower;
    n.loads.push_back(d);
    Inverter v;
    v.agent = a.id;
    v.bus = i;
    v.r = 0.01;
    v.x = 0.08;
    v.droop_q = 0.1 * a.parameters.droop_q;
    v.droop_p = 0.05 * a.parameters.inv_capacity;
    v.filter_cutoff = 31.4;
    v.capacity_kwh = 1.0 / a.parameters.inv_capacity;
    n.inverters.push_back(v);
  }
  s.network = n;
  return s;
}

struct ScenarioRun {
  NetworkSimulationResult result;
  nlohmann::json summary;
  std::string timeseries;
};

ScenarioRun run(const Scenario& s) {
  const ClosedLoopModel model = scenario_model(s);
  const SimulationOptions options = scenario_options(s, model);
  ScenarioRun r{run_network_scenario(s, model, options), {}, {}};
  r.summary = nlohmann::json::parse(network_summary_json(s, model, r.result, analyze_model(model)));
  r.timeseries = network_timeseries_csv(model, r.result);
  return r;
}

TEST(NetworkScenario, PaperFeederWritesTheNetworkSummaryKeys) {
  const Scenario s = paper_feeder(true);
  const ScenarioRun r = run(s);
  ASSERT_TRUE(r.result.base.completed) << r.result.base.failure;
  EXPECT_EQ(r.result.base.end_time, s.duration);
  const auto& j = r.summary;
  EXPECT_EQ(j["plant"], "network");
  for (const char* key : {"voltage", "reactive_power", "soc", "active_power", "stability", "run",
                          "frequency", "power_balance_max_error", "losses", "objectives"})
    EXPECT_TRUE(j.contains(key)) << key;
  ASSERT_EQ(j["frequency"]["final_hz"].size(), 4u);
  ASSERT_EQ(j["objectives"]["voltage"]["ratio"].size(), 4u);
  // Restoration: the fleet ends at nominal frequency, which the summary reports as holding.
  EXPECT_LT(j["frequency"]["final_max_deviation_hz"].get<double>(), 1e-3 * 50.0);
  EXPECT_TRUE(j["objectives"]["frequency"]["holds"].get<bool>());
  // The load steps happened: the frequency deviated at some point.
  EXPECT_GT(j["frequency"]["max_deviation_hz"][0].get<double>(), 1e-3);
  // Power balance in every sample, to the solver's tolerance (100 rtol p.u., as
  // network_plant_test), also in the written column.
  const double s_base = s.network->base_mva * 1e6;
  EXPECT_LE(j["power_balance_max_error"].get<double>(), 100 * s.solver.rtol * s_base);
  // timeseries.csv: the abstract columns then f[id], losses, power_balance_error, one row per
  // sample.
  std::istringstream in(r.timeseries);
  std::string header;
  std::getline(in, header);
  EXPECT_NE(header.find("V[B1]"), std::string::npos);
  EXPECT_NE(header.find(",f[B4],losses,power_balance_error"), std::string::npos);
  std::size_t rows = 0;
  for (std::string line; std::getline(in, line);) {
    ++rows;
    const double balance = std::stod(line.substr(line.rfind(',') + 1));
    EXPECT_LE(std::abs(balance), 100 * s.solver.rtol * s_base);
  }
  EXPECT_EQ(rows, r.result.base.times.size());
  const auto& o = j["objectives"];
  std::printf(
      "secondary: V err %.4g (ratio err %.4g) holds %d; KQ Q spread %.4g holds %d; KP P "
      "spread %.4g holds %d; SoC spread %.4g; f dev max %.4g Hz final %.3g Hz; losses %.4g W\n",
      o["voltage"]["max_abs_error"].get<double>(), o["voltage"]["max_ratio_error"].get<double>(),
      o["voltage"]["holds"].get<bool>(), o["reactive_sharing"]["spread"].get<double>(),
      o["reactive_sharing"]["holds"].get<bool>(), o["active_sharing"]["spread"].get<double>(),
      o["active_sharing"]["holds"].get<bool>(), o["soc_balance"]["spread"].get<double>(),
      j["frequency"]["max_deviation_hz"][0].get<double>(),
      j["frequency"]["final_max_deviation_hz"].get<double>(), j["losses"]["p"].get<double>());
}

// [control] secondary = false: primary droop only, the set points never move, and the frequency
// stays where the droops put it.
TEST(NetworkScenario, PrimaryOnlySitsOffNominal) {
  const Scenario s = paper_feeder(false);
  const ScenarioRun r = run(s);
  ASSERT_TRUE(r.result.base.completed) << r.result.base.failure;
  EXPECT_FALSE(r.summary["secondary"].get<bool>());
  EXPECT_FALSE(r.summary["objectives"]["frequency"]["holds"].get<bool>());
  EXPECT_GT(r.summary["frequency"]["final_max_deviation_hz"].get<double>(), 1e-3);
  const auto& y = r.result.final_state;
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(y[i * kInverterStates + kU], 1.0);
    EXPECT_EQ(y[i * kInverterStates + kRho], 0.0);
  }
  std::printf("primary only: f final dev %.4g Hz\n",
              r.summary["frequency"]["final_max_deviation_hz"].get<double>());
}

}  // namespace
}  // namespace perron::network
