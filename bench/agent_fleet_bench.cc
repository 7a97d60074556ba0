// The agent-level simulator at fleet scale (issue 8): 10^4 agents (the generated random fleet
// of `perron generate --nodes 10000 --degree 3 --seed 1 --scenario`, the paper's gains), each
// sampling every 50 ms with a zero-order hold, every link losing 10 % of its messages
// (Bernoulli) and delaying them by 20 ms, for 60 s of simulated time. Target: under a minute
// on the project machine. Reported: wall time, agent steps, messages, and discrete events per
// second (agent samples, message deliveries, designer deliveries and output samples).
//
// There is no peer for this: numpy/scipy has no sampled, message-passing fleet simulator, so
// the figure is absolute; the continuous ARKODE run of the same fleet is in pipeline_bench.
//
//   build/bench/agent_fleet_bench --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>

#include "perron/closed_loop.hpp"
#include "perron/generators.hpp"
#include "perron/scenario.hpp"
#include "perron/sim/agent_simulator.hpp"

namespace {

void BM_AgentFleet(benchmark::State& state) {
  using namespace perron;
  const auto n = static_cast<NodeIndex>(state.range(0));
  GeneratorOptions g;
  g.nodes = n;
  g.degree = 3;
  g.seed = 1;
  const Graph graph = generate_graph(g);
  const Scenario scenario =
      generated_fleet(graph, generate_capacities(n, g.seed), g.seed, 60.0, "bench");
  const ClosedLoopModel model = scenario_model(scenario);
  sim::AgentSimulationOptions o;
  o.base = scenario_options(scenario, model);
  o.base.record_none = true;
  o.communication.period = 0.05;
  o.communication.channel.delay = 0.02;
  o.communication.channel.loss = 0.1;
  o.communication.seed = 1;
  const std::vector<double> x0 = initial_state(scenario, model);
  sim::AgentSimulationResult r;
  for (auto _ : state) {
    r = sim::simulate_agents(model, x0, o);
    benchmark::DoNotOptimize(r.base.end_time);
  }
  state.counters["agents"] = static_cast<double>(n);
  state.counters["agent_steps"] = static_cast<double>(r.stats.agent_steps);
  state.counters["messages_sent"] = static_cast<double>(r.stats.sent);
  state.counters["loss_rate"] = static_cast<double>(r.stats.lost) /
                                static_cast<double>(std::max<std::uint64_t>(r.stats.sent, 1));
  state.counters["events"] = static_cast<double>(r.stats.events_processed);
  state.counters["events_per_s"] = benchmark::Counter(
      static_cast<double>(r.stats.events_processed) * static_cast<double>(state.iterations()),
      benchmark::Counter::kIsRate);
  state.counters["voltage_error"] = r.base.voltage.final_error;
}
BENCHMARK(BM_AgentFleet)->Arg(10000)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
