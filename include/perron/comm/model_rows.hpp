#pragma once
// The bridge from the vectorised model to sender-keyed rows: what a designer (or the
// agent-level simulator) does once after build_closed_loop to hand each agent its own row.
//
// This is the only comm/ header that includes closed_loop.hpp. It lives apart from
// weight_row.hpp so that the dependency runs one way: the mailbox, the codec and an agent
// process need control_law.hpp and weight_row.hpp only; whoever holds a ClosedLoopModel (the
// simulators, the designer) includes this. Header-only, so it adds no object file to the light
// comm code.
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/comm/weight_row.hpp"

namespace perron::comm {

// Row i holds, per in-neighbour j of the model's graph, the model's scaled weights w/l of the
// three loops (the same numbers closed_loop_rhs_weighted and closed_loop_rhs_agentwise use).
inline std::vector<WeightRow> weight_rows(const ClosedLoopModel& model) {
  return weight_rows(model.graph, model.scaled_voltage, model.scaled_reactive, model.scaled_power);
}

}  // namespace perron::comm
