#pragma once
// The agent-level, sampled-data simulator (issue 8): every agent is an AgentController
// (comm/agent_controller.hpp: the per-agent law of control_law.hpp with a mailbox and a
// zero-order hold) on its own clock, its neighbours' states reach it only as stamped messages
// through one Channel per directed link (comm/channels.hpp), and the fleet changes while it
// runs: links fail and return, agents leave and join, the leader fails over to a backup.
//
// Time. Agent i samples at t = phase_i + k h (h = period), the k-th sample computed from k, not
// accumulated, so clocks do not drift. A discrete-event loop orders everything by
// (time, class, index): scenario events, then designer deliveries and failovers, then output
// samples, then agent samples in ascending agent order. A message reaches its receiver's inbox
// at its arrival time; the receiver takes every message that has arrived by its sample time
// (in arrival order) into its mailbox just before it computes, which is exactly what a
// mailbox read at that time would hold, since nothing else reads the mailbox.
//
// Plant. The abstract plant (plant.hpp) between samples is integrated EXACTLY: with the ZOH the
// set points ramp linearly, sp(t) = sp_k + r_k min(t - t_k, h), Q and P follow them, V = Vn -
// KQ Q, and dE/dt = -(KP/T) P(t) has the closed-form integral
//     E(t) = E(t_a) - (KP/T) int_{t_a}^{t} P(s) ds,  P piecewise linear,
// so no integrator tolerance enters the sampled results (with h -> 0 they converge to the
// continuous simulator's, tests/agent_simulator_test.cc). The plant sits behind one small class
// in agent_simulator.cc (AbstractSampledPlant); a coupled plant (the network plant) replaces it
// by a FleetPlant stepped between sample instants.
//
// Topology changes and re-design. The active graph is the scenario's links whose two ends are
// in the fleet and which are not down. On every change the designer re-designs only the rows
// whose in-neighbourhood changed, with the row-local closed form (design_row, weights.hpp) for
// the same eigenvalues, and delivers each new row as a message after redesign_latency; until
// then the receiver uses its old row (with whatever its mailbox still holds: a gone sender's
// last message until it goes stale). When the active graph is not strongly connected nothing
// stops: the components are reported with the objectives each can still meet, and the run
// goes on until the graph heals.
//
// Determinism. The loop is sequential and every random draw comes from its link's own stream
// (comm/channels.hpp), so the same options and seed give the same result bit for bit, for any
// number of OpenMP threads (nothing here is threaded; tests/agent_simulator_test.cc checks).
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/comm/channels.hpp"
#include "perron/simulator.hpp"

namespace perron::sim {

// A per-link exception to the default channel ([[link_override]]).
struct LinkOverride {
  NodeIndex source = -1, target = -1;
  std::optional<double> delay, loss;
};

struct CommunicationOptions {
  double period = 0.01;                 // h, s, every agent's sampling period
  std::vector<double> phase;            // per agent offset in [0, h) (empty: all 0)
  comm::ChannelOptions channel;         // the default link
  std::vector<LinkOverride> overrides;  // per link
  double staleness_timeout = std::numeric_limits<double>::infinity();  // s
  double redesign_latency = 0.0;                                       // s, >= 0
  std::uint64_t seed = 1;
  std::optional<NodeIndex> backup_leader;     // takes over after a leader_fail (+ timeout)
  void validate(NodeIndex num_agents) const;  // InputError naming the field
};

enum class FaultKind { kLinkDown, kLinkUp, kAgentLeave, kAgentJoin, kLeaderFail };
const char* to_string(FaultKind kind);

struct FaultEvent {
  double time = 0.0;
  FaultKind kind = FaultKind::kLinkDown;
  NodeIndex source = -1, target = -1;    // link events: a link of the model's graph
  NodeIndex agent = -1;                  // agent events (leader_fail: -1 = the first leader)
  std::optional<AgentState> join_state;  // agent_join: its own initial state (else as at t = 0)
};

struct AgentSimulationOptions {
  // Horizon, output grid, settling tolerance, load and reference events, record, divergence.
  SimulationOptions base;
  CommunicationOptions communication;
  std::vector<FaultEvent> faults;  // any order; applied in time order
  void validate(const ClosedLoopModel& model) const;
};

// The four objective measures (as in SimulationResult): voltage max_i |V_i - V*_i| over the
// agents in the fleet, and the sharing/balance spreads computed within each strongly connected
// component of the active graph (the most any component has), since sharing can only hold
// within a component.
struct Objectives {
  double voltage = 0.0, reactive = 0.0, soc = 0.0, active = 0.0;
  bool met(double tolerance) const {
    return voltage <= tolerance && reactive <= tolerance && soc <= tolerance && active <= tolerance;
  }
};

struct ComponentReport {
  std::vector<NodeIndex> agents;  // ascending
  std::vector<NodeIndex> leaders;
  // The objectives this component can still meet: without a leader it cannot track V^r; a
  // component that receives links from another one follows it rather than sharing alone.
  bool can_track_reference = false;
  bool receives_from_other_components = false;
};

struct TopologyReport {
  double time = 0.0;
  bool strongly_connected = true;
  std::vector<ComponentReport> components;  // only when not strongly connected
  std::vector<NodeIndex> absent;            // agents not in the fleet
};

struct EventReport {
  double time = 0.0;
  std::string kind;          // load, reference, link_down, ..., leader_failover, redesign
  std::string description;   // e.g. "link 2 -> 3", "agent 4"
  Objectives before, after;  // at the last output sample before the event / before the next
  // Time from the event to the first output sample after which every objective stays within the
  // settling tolerance until the next event (or the end); empty when it never does.
  std::optional<double> reconverge_time;
  std::optional<TopologyReport> topology;  // after a topology change
  std::size_t rows_redesigned = 0;
};

struct CommunicationStats {
  std::uint64_t sent = 0;               // messages handed to a channel (one per active out-link)
  std::uint64_t lost = 0;               // dropped by the channel
  std::uint64_t delivered = 0;          // reached an active receiver's mailbox
  std::uint64_t delivered_late = 0;     // of those: delay > the sender's period (missed a sample)
  std::uint64_t rejected = 0;           // refused by the mailbox (overtaken: out of order)
  std::uint64_t dropped_at_absent = 0;  // arrived at an agent not in the fleet
  double max_age_used = 0.0;            // largest now - send_time of data a controller used
  std::uint64_t agent_steps = 0;
  std::uint64_t rows_redesigned = 0, row_messages = 0;
  std::uint64_t events_processed = 0;  // discrete events of the loop (for events per second)
};

struct AgentSimulationResult {
  SimulationResult base;  // traces (same layout as the continuous simulator), objectives, run
  std::vector<EventReport> events;
  std::vector<TopologyReport> partitions;  // every moment the graph was not strongly connected
  bool healed = true;                      // strongly connected at the end
  CommunicationStats stats;
};

// Runs the fleet from x0 (size model.state_size(), the layout of closed_loop.hpp). InputError
// for bad options; numerical outcomes (divergence) are values in the result.
AgentSimulationResult simulate_agents(const ClosedLoopModel& model, std::span<const double> x0,
                                      const AgentSimulationOptions& options);

}  // namespace perron::sim
