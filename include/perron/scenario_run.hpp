#pragma once
// The one simulate pipeline (issue 10): what `perron simulate` (apps/simulate.cc) and the
// Python module's perron.simulate / simulate_many (python/src/simulate.cc) do with a scenario,
// in one place, so that the two cannot drift apart. The steps:
//   1. the [output] record override (RunOptions::record or record_every),
//   2. the closed-loop model and its stability figures; unstable gains are refused (InputError)
//      unless allow_unstable, a model too large for dense spectra is a warning,
//   3. the run on the scenario's plant and controller model:
//        [plant] model = "network"  -> network::run_network_scenario (the AC network plant),
//        a [communication] table    -> sim::simulate_agents (agent-level, sampled, faults),
//        otherwise                  -> simulate (the continuous closed loop, ARKODE),
//   4. the warnings of the run (SoC outside [0, 1], solver warnings),
// and the exact texts of timeseries.csv and summary.json for the kind of run. Writing files,
// the progress bar, the figures and the exit status stay with the caller.
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/model_stability.hpp"
#include "perron/network/simulator.hpp"
#include "perron/scenario.hpp"
#include "perron/sim/agent_simulator.hpp"
#include "perron/simulator.hpp"

namespace perron {

struct RunOptions {
  std::vector<std::string> record;  // agent ids whose traces are kept; empty: [output] record
  int record_every = 0;             // > 0: record agents 0, K, 2K, ... (not with `record`)
  bool allow_unstable = false;      // simulate gains that make a loop unstable
  // Keep no trace (SimulationOptions::record_none): the summary is the same (objectives are
  // tracked online), for sweeps that read only summaries.
  bool record_none = false;
  // Keep the closed loop's right-hand side on the calling thread (ClosedLoopModel::threads =
  // 1), for callers whose own threads are the parallelism; results are bitwise the same.
  bool serial_rhs = false;
  std::function<void(double)> on_sample;               // progress: simulated time t
  std::function<void(const std::string&)> on_warning;  // each warning as it is raised
  // How the caller's user spells these options, for the messages that name them (the CLI's
  // flags; Python passes its keywords: "record", "allow_unstable=True").
  struct Names {
    std::string record = "--record", record_every = "--record-every",
                allow_unstable = "--allow-unstable";
  } names;
  void validate() const;  // InputError: record and record_every both, a repeated record id
};

enum class RunKind { kContinuous, kAgents, kNetwork };
const char* to_string(RunKind kind);  // "continuous", "agents", "network"

struct ScenarioRun {
  Scenario scenario;  // with the record override applied
  ClosedLoopModel model;
  ModelStability stability;
  RunKind kind = RunKind::kContinuous;
  // Exactly one of these holds the run's result, by kind.
  std::optional<SimulationResult> continuous;               // kind == kContinuous
  std::optional<sim::AgentSimulationResult> agents;         // kind == kAgents
  std::optional<network::NetworkSimulationResult> network;  // kind == kNetwork
  // The CLI's stderr warnings, without the "perron: warning: " prefix, in the order raised.
  std::vector<std::string> warnings;

  // The traces and objectives, in the continuous simulator's layout for every kind (rows: V,
  // Q, Vn, E, P of the recorded agents): `continuous`, or the base of `agents` / `network`.
  const SimulationResult& result() const;
  // timeseries.csv and summary.json exactly as `perron simulate` writes them for this kind of
  // run (computed on demand: a sweep that reads only summaries does not format the traces).
  std::string timeseries_csv() const;
  std::string summary_json() const;
};

// Runs `scenario` as described above. InputError for bad options or input (including refused
// unstable gains); a run that stops early (solver failure, divergence) is a value:
// result.completed false, result.failure.
ScenarioRun run_scenario(Scenario scenario, const RunOptions& options = {});

}  // namespace perron
