#pragma once
// summary.json of an agent-level run (issue 8): the continuous run's summary (report.hpp) plus
// a "communication" object: the channel settings, message counters (sent, lost, delivered,
// delivered late, rejected as overtaken), the largest age of data used, and per event the
// objectives before and after, the time to re-converge and, after a topology change, the
// strongly connected components with the objectives each can still meet. README "Faults and
// imperfect links" describes every key.
#include <string>

#include "perron/model_stability.hpp"
#include "perron/scenario.hpp"
#include "perron/sim/agent_simulator.hpp"

namespace perron {

std::string summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                         const sim::AgentSimulationResult& result, const ModelStability& stability);

}  // namespace perron
