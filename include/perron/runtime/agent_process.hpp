#pragma once
// One BESS controller as a process (`perron agent`): the per-agent law (comm::AgentController,
// the law written once) at a fixed period on the steady clock with absolute deadlines, its
// messages over the ZeroMQ transport (zmq_transport.hpp), its weight rows from the designer
// (wire.hpp), and its device.
//
// Per period k (deadline t0 + k h):
//   1. receive: decode every datagram (comm/codec.hpp, wire.hpp), check that the authenticated
//      key (ReceivedBytes::peer) is the key of the sender the message claims and that the sender
//      is an in-neighbour (else dropped and counted), then Mailbox::deliver (replays, reordering
//      counted there); a newer row from the designer is installed (set_row), and a sender whose
//      incarnation changed (it restarted) is forgotten (Mailbox::forget) first;
//   2. read the device (y_k at t_k) and publish its stamped message to every out-neighbour;
//   3. lock-step only: wait (bounded by lock_step_timeout) until every sender of the row has
//      delivered its message of step k; messages of later steps are held back until their
//      step, so the run is the same whatever the scheduling;
//   4. step the controller on y_k and the step-k messages (r_k held over [t_k, t_k+1), ZOH)
//      and write the set points. In lock-step (whatever the scheduling) this is
//        sp_{k+1} = sp_k + h r_k(y_k, neighbours' y_k),
//        E_{k+1}  = E_k - (KP/T) (h P_k + h^2 r_P,k / 2),
//      the sampled-data system of docs/theory.md 9.1 that `perron analyze` certifies and that
//      `perron simulate`'s agent-level simulator runs over ideal links (tested equal at every
//      sample, tests/runtime_launch_test.py);
//   5. real time: sleep (serving the socket, so arrival times are exact) until the next
//      deadline; a deadline already past counts as missed periods and is skipped.
// Every announce_interval the agent tells the designer it is alive. With the designer gone the
// agent keeps its last rows.
//
// Device: the built-in local device integrates this agent's own abstract plant (plant.hpp:
// V = Vn - KQ Q, Q and P follow their set points, dE/dt = -(1/T) KP P, exactly over the ramp
// of one hold interval) and applies the scenario's load events of this agent; the abstract
// plant has no coupling between agents, so a per-process plant is the fleet's plant.
#include <atomic>
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "perron/runtime/fleet.hpp"

namespace perron::runtime {

struct AgentRunOptions {
  std::filesystem::path log;         // per-period CSV; stats beside it (.json)
  std::optional<double> start_time;  // steady clock, s: the fleet's common t0
  std::optional<double> duration;    // plant time, s (default: the fleet's)
  double startup_timeout = 30.0;     // s to wait for the first row
  // When set: every datagram this agent hands to the transport (before CurveZMQ encrypts it)
  // is appended here, as a 4-byte little-endian length and the bytes (the privacy audit).
  std::filesystem::path capture;
  void validate() const;
};

struct AgentStats {
  std::string id;
  std::uint64_t periods = 0, missed_periods = 0;
  std::vector<double> latencies;  // s, receive - send (one machine: a common steady clock)
  double max_age_used = 0.0;
  // Rejections by reason (decoder statuses, wrong key, not an in-neighbour, mailbox verdicts).
  std::map<std::string, std::uint64_t> rejected;
  std::uint64_t accepted = 0, rows_installed = 0, lock_step_timeouts = 0;
  std::uint64_t sent = 0, send_refused = 0, unauthenticated = 0;
  bool stopped_by_signal = false;
};

// Runs agent `id` of `fleet` until the plant time reaches the duration or `stop` is set
// (SIGTERM). Writes options.log (CSV) as it goes and the statistics at the end. Throws
// InputError for a bad fleet or keys, RunFailure when no row arrives in time.
AgentStats run_agent(const Fleet& fleet, NodeIndex id, const AgentRunOptions& options,
                     const std::atomic<bool>& stop);

// The p-quantile (0 <= p <= 1, nearest rank) of `samples` (0 when empty).
double quantile(std::vector<double> samples, double p);

std::string agent_stats_json(const AgentStats& stats);

// steady_clock now, s (CLOCK_MONOTONIC: common to every process of one machine).
double steady_seconds();

}  // namespace perron::runtime
