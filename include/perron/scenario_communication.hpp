#pragma once
// The scenario keys of the agent-level simulator (issue 8), parsed beside the core scenario:
//   [communication] period, delay, delay_jitter, loss, loss_model ("bernoulli" |
//                   "gilbert-elliott"), burst_length, staleness_timeout, redesign_latency, seed
//   [[link_override]] source, target, delay, loss
//   [[event]] kind = "link_down" | "link_up" (source, target), "agent_leave" (agent),
//             "agent_join" (agent; optional soc0, p0, q0, v0: its own initial state, default its
//             [[agent]] values), "leader_fail" (optional agent, default the first leader)
//   [control] backup_leader = "ID"
// A scenario with a [communication] table runs on the agent-level simulator in
// `perron simulate`; the fault events, [[link_override]] and backup_leader need one.
#include <optional>
#include <vector>

#include "perron/sim/agent_simulator.hpp"

namespace perron {

struct Scenario;

struct CommunicationSpec {
  sim::CommunicationOptions options;  // agent indices resolved
  std::vector<sim::FaultEvent> faults;
  std::vector<int> fault_lines;  // of each fault's [[event]] table
  int line = 0;                  // of the [communication] table
};

// The agent-level simulator's options for a scenario with a [communication] table: the
// continuous options `base` (horizon, grid, load/reference events, record) plus the spec.
sim::AgentSimulationOptions communication_options(const Scenario& scenario,
                                                  const ClosedLoopModel& model,
                                                  const SimulationOptions& base);

}  // namespace perron
