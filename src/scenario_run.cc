// The one simulate pipeline of `perron simulate` and perron.simulate (scenario_run.hpp).
#include "perron/scenario_run.hpp"

#include <fmt/core.h>

#include <set>
#include <utility>

#include "perron/error.hpp"
#include "perron/network/scenario_run.hpp"
#include "perron/report.hpp"
#include "perron/report_communication.hpp"
#include "perron/scenario_communication.hpp"
#include "perron/stability.hpp"

namespace perron {

void RunOptions::validate() const {
  if (!record.empty() && record_every > 0)
    throw InputError("give " + names.record + " or " + names.record_every + ", not both");
  if (record_every < 0)
    throw InputError(fmt::format("{} must be >= 1, got {}", names.record_every, record_every));
  // A repeated id would give repeated columns in timeseries.csv.
  for (std::set<std::string> seen; const std::string& id : record)
    if (!seen.insert(id).second) throw InputError(names.record + " lists agent '" + id + "' twice");
}

const char* to_string(RunKind kind) {
  switch (kind) {
    case RunKind::kContinuous:
      return "continuous";
    case RunKind::kAgents:
      return "agents";
    case RunKind::kNetwork:
      return "network";
  }
  return "?";
}

const SimulationResult& ScenarioRun::result() const {
  if (network) return network->base;
  if (agents) return agents->base;
  return *continuous;
}

std::string ScenarioRun::timeseries_csv() const {
  // The network plant adds f[id], losses and power_balance_error (network/scenario_run.hpp);
  // the agent-level simulator's traces have the continuous simulator's columns.
  if (network) return network::network_timeseries_csv(model, *network);
  return perron::timeseries_csv(model, result());
}

std::string ScenarioRun::summary_json() const {
  if (network) return network::network_summary_json(scenario, model, *network, stability);
  if (agents) return perron::summary_json(scenario, model, *agents, stability);
  return perron::summary_json(scenario, model, *continuous, stability);
}

ScenarioRun run_scenario(Scenario scenario, const RunOptions& options) {
  options.validate();
  ScenarioRun run;
  const auto warn = [&](std::string text) {
    if (options.on_warning) options.on_warning(text);
    run.warnings.push_back(std::move(text));
  };
  if (!options.record.empty()) scenario.record = options.record;
  run.scenario = std::move(scenario);
  const Scenario& sc = run.scenario;
  run.model = scenario_model(sc);
  if (options.serial_rhs) run.model.threads = 1;
  const ClosedLoopModel& model = run.model;
  run.stability = analyze_model(model);
  if (!run.stability.spectra_computed) {
    warn(fmt::format(
        "{} agents: spectra not computed (above {}); the first-order loops are stable by "
        "theorem, the second-order gain condition is not verified",
        model.num_agents(), kDenseSpectrumMaxNodes));
  }
  if (auto why = instability_reason(run.stability, sc.gains)) {
    if (!options.allow_unstable)
      throw InputError(*why + "; pass " + options.names.allow_unstable + " to simulate anyway",
                       sc.file);
    warn(*why + " — simulating anyway (" + options.names.allow_unstable + ")");
  }
  SimulationOptions sim_options = scenario_options(sc, model);
  if (options.record_every > 0) {
    sim_options.record.clear();
    for (NodeIndex i = 0; i < model.num_agents(); i += options.record_every)
      sim_options.record.push_back(i);
  }
  sim_options.record_none = options.record_none;
  sim_options.on_sample = options.on_sample;
  // The scenario reader refuses [communication] with the network plant, so the kinds exclude
  // one another.
  if (sc.plant == PlantModel::kNetwork) {
    run.kind = RunKind::kNetwork;
    run.network = network::run_network_scenario(sc, model, sim_options);
  } else if (sc.communication) {
    run.kind = RunKind::kAgents;
    run.agents = sim::simulate_agents(model, initial_state(sc, model),
                                      communication_options(sc, model, sim_options));
  } else {
    run.kind = RunKind::kContinuous;
    run.continuous = simulate(model, initial_state(sc, model), sim_options);
  }
  const SimulationResult& r = run.result();
  if (r.soc_out_of_range) {
    const auto& x = *r.soc_out_of_range;
    warn(fmt::format(
        "SoC of agent {} left [0, 1] at t = {:g} s (E = {:.6g}); the linear model has no SoC "
        "limits",
        model.graph.id(x.agent), x.time, x.value));
  }
  if (r.solver_warnings > 0) {
    // The network plant integrates with IDA, the abstract plant with ARKODE.
    warn(fmt::format("{} issued {} warning(s); the first: {}",
                     run.kind == RunKind::kNetwork ? "IDA" : "ARKODE", r.solver_warnings,
                     r.first_solver_warning));
  }
  return run;
}

}  // namespace perron
