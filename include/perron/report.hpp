#pragma once
// The files a simulation writes: timeseries.csv and summary.json (formats in the README).
#include <string>

#include "perron/closed_loop.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"
#include "perron/stability.hpp"

namespace perron {

// Stability figures of the three loops of a model, as they go into summaries.
struct ModelStability {
  LoopSpectrum voltage;
  LoopSpectrum reactive;
  SecondOrderAnalysis soc;
  bool all_stable() const {
    return voltage.stable && reactive.stable && soc.closed_loop.stable &&
           soc.condition_holds.value_or(true);
  }
};
ModelStability analyze_model(const ClosedLoopModel& model);

// `time,V[id]..,Q[id]..,Vn[id]..,E[id]..,P[id]..` for the recorded agents, one row per sample.
// Numbers are written in shortest round-trip form, so equal results give equal bytes.
std::string timeseries_csv(const ClosedLoopModel& model, const SimulationResult& result);

// summary.json (pretty-printed, stable key order). Non-finite numbers become null.
std::string summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                         const SimulationResult& result, const ModelStability& stability);

// Initial state of a scenario: Vn = v0 + KQ q0 (so that V(0) = v0), Q = q0, E = soc0, P = p0.
std::vector<double> initial_state(const Scenario& scenario, const ClosedLoopModel& model);

// The model and the simulation options a scenario describes.
ClosedLoopModel scenario_model(const Scenario& scenario);
SimulationOptions scenario_options(const Scenario& scenario, const ClosedLoopModel& model);

}  // namespace perron
