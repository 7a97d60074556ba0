#pragma once
// The files a simulation writes: timeseries.csv and summary.json (formats in the README).
#include <string>

#include "perron/closed_loop.hpp"
#include "perron/model_stability.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"

namespace perron {

// `time,V[id]..,Q[id]..,Vn[id]..,E[id]..,P[id]..` for the recorded agents, one row per sample.
// Numbers are written in shortest round-trip form, so equal results give equal bytes.
std::string timeseries_csv(const ClosedLoopModel& model, const SimulationResult& result);

// summary.json (pretty-printed, stable key order). Non-finite numbers become null.
std::string summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                         const SimulationResult& result, const ModelStability& stability);

}  // namespace perron
