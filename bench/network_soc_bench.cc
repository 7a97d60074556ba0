// The one-hour SoC run of issue 7 item 3: the paper's fleet (examples/paper_case.toml: its
// agents, gains and two load steps) on a 4-bus radial LV feeder (lines 0.04 + j0.02 p.u.,
// couplings 0.01 + j0.08 p.u., constant-power loads p0 + j q0 at every bus, droops
// n = 0.1 KQ, m = 0.05 KP, batteries 10 / KP kWh on a 10 kVA base), network plant with
// secondary control and frequency restoration, 3600 s sampled every second, IDA + KLU.
// Counters: IDA steps and residual evaluations, and the final SoC spread.
#include <benchmark/benchmark.h>

#include <algorithm>
#include <string>

#include "perron/network/scenario_run.hpp"
#include "perron/scenario.hpp"

namespace {

using namespace perron;

Scenario paper_feeder_hour() {
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  s.plant = PlantModel::kNetwork;
  s.duration = 3600.0;
  s.output_interval = 1.0;
  s.solver.rtol = 1e-6;
  s.solver.atol = 1e-9;
  network::NetworkSpec n;
  n.mode = network::NetworkMode::kIslanded;
  n.base_mva = 0.01;
  n.frequency_hz = 50.0;
  for (int i = 0; i < 4; ++i) n.buses.push_back({std::to_string(i + 1), 0.4, {}});
  for (int i = 0; i < 3; ++i) n.lines.push_back({i, i + 1, 0.04, 0.02, 0.0, {}});
  for (int i = 0; i < 4; ++i) {
    const AgentSpec& a = s.agents[i];
    network::Load d;
    d.bus = i;
    d.p = a.p0;
    d.q = a.q0;
    n.loads.push_back(d);
    network::Inverter v;
    v.agent = a.id;
    v.bus = i;
    v.r = 0.01;
    v.x = 0.08;
    v.droop_q = 0.1 * a.parameters.droop_q;
    v.droop_p = 0.05 * a.parameters.inv_capacity;
    v.filter_cutoff = 31.4;
    v.capacity_kwh = 10.0 / a.parameters.inv_capacity;
    n.inverters.push_back(v);
  }
  s.network = n;
  return s;
}

void BM_NetworkPaperFeederOneHour(benchmark::State& state) {
  const Scenario s = paper_feeder_hour();
  const ClosedLoopModel model = scenario_model(s);
  const SimulationOptions options = scenario_options(s, model);
  network::NetworkSimulationResult r;
  for (auto _ : state) {
    r = network::run_network_scenario(s, model, options);
    // (DoNotOptimize on a double lvalue is miscompiled by GCC 12 with benchmark 1.7's "+m,r"
    // constraint: it corrupted end_time. A pointer is safe.)
    benchmark::DoNotOptimize(r.base.times.data());
  }
  if (!r.base.completed) state.SkipWithError(r.base.failure.c_str());
  const auto& soc = r.base.soc.final_values;
  state.counters["steps"] = static_cast<double>(r.base.steps);
  state.counters["residuals"] = static_cast<double>(r.base.rhs_evaluations);
  state.counters["soc_spread_end"] =
      *std::max_element(soc.begin(), soc.end()) - *std::min_element(soc.begin(), soc.end());
  state.counters["simulated_s"] = r.base.end_time;
}
BENCHMARK(BM_NetworkPaperFeederOneHour)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
