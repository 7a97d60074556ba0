#pragma once
// One agent's secondary controller as a sampled-data system: what the agent-level simulator
// (sim/agent_simulator.hpp) runs per agent and an agent process (issue 9) runs per device.
//
// It holds what the agent knows (AgentParameters, the shared ControlGains), its sender-keyed
// WeightRow (weight_row.hpp), its Mailbox (mailbox.hpp) and its set points. Every period h it
//   1. reads its own Measurement y_k at t_k (from whatever plant: plant.hpp),
//   2. forms the neighbour averages from the FRESH messages of its mailbox (mailbox_averages;
//      a missing or stale sender is skipped, see mailbox.hpp),
//   3. evaluates the per-agent law r_k = secondary_rates(a, g, y_k, avg) (control_law.hpp: the
//      law written once),
//   4. holds r_k over [t_k, t_k + h) (zero-order hold on the integrators' inputs), so the set
//      points ramp  sp(t) = sp_k + r_k (t - t_k)  and  sp_{k+1} = sp_k + h r_k,
//   5. returns its own stamped message (sender, sequence, send_time = t_k) to publish.
// An agent whose row is empty (no in-neighbour left after a fault) uses its own values as the
// neighbour averages: the row-local closed form W v = l v has, without in-neighbours, only the
// self-loop solution w_ii = l, so its consensus terms vanish and a leader still tracks its
// reference (instead of the mailbox's skipped-sender bias pulling V, Q, P to 0).
//
// As h -> 0 with ideal links this is the forward-Euler discretisation of the continuous law,
// hence converges to the continuous simulator's trajectories (tests/agent_simulator_test.cc).
//
// The measurement used for the outgoing message is the same y_k: its neighbours see the state
// it had when it computed, as a real controller would publish.
//
// Dependencies: control_law.hpp, comm/ only (perron::control; no SUNDIALS, no toml).
#include <cstdint>
#include <optional>

#include "perron/comm/mailbox.hpp"
#include "perron/comm/weight_row.hpp"
#include "perron/control_law.hpp"

namespace perron::comm {

struct AgentControllerOptions {
  double period = 0.01;  // h, s, the sampling period of this agent's loop
  MailboxOptions mailbox;
  // The first message carries sequence_start + 1. An agent that restarts (rejoins the fleet)
  // continues above its old sequence, since receivers never reset a sender's (mailbox.hpp).
  std::uint64_t sequence_start = 0;
  // Throws InputError unless period is finite and > 0 and the mailbox options are valid.
  void validate() const;
};

struct ControllerCounters {
  std::uint64_t steps = 0;               // step() calls
  std::uint64_t rows_installed = 0;      // set_row() calls (re-designs received)
  std::uint64_t missing_neighbours = 0;  // sum over steps of row entries skipped (stale/none)
  double max_age_used = 0.0;             // largest now - arrival of a message used in a step
  double max_age_since_send_used = 0.0;  // largest now - send_time of a message used
};

// What one step computed (for the simulator's bookkeeping and for tests).
struct ControllerStep {
  AgentMessage message;  // to publish: payload from y_k, stamp (id, sequence, t_k)
  SetPointRates rates;   // r_k, held until the next step
  RowAverages averages;  // what went into r_k
};

class AgentController {
 public:
  AgentController(NodeIndex id, const AgentParameters& parameters, const ControlGains& gains,
                  WeightRow row, const SetPoints& initial, AgentControllerOptions options = {});

  // Offers a received message at the receiver's clock `now` (the mailbox's verdict).
  Acceptance deliver(const AgentMessage& message, double now) {
    return mailbox_.deliver(message, now);
  }

  // One sample at t_k = now: the law on `measurement` and the fresh mailbox averages; the set
  // points advance over one period, sp <- sp + h r (ZOH). Returns the stamped message to send.
  ControllerStep step(const Measurement& measurement, double now);

  // The set points the plant sees at time t in the current hold interval [t_k, t_k + h]:
  // sp_k + r_k (t - t_k), with t clamped to that interval (before the first step: sp_0).
  SetPoints set_points_at(double t) const;
  // The set points at the end of the current hold interval (sp_{k+1}).
  const SetPoints& set_points() const { return next_; }
  const SetPointRates& rates() const { return rates_; }
  std::optional<double> last_step_time() const { return last_step_; }

  // A re-designed row (after a topology change): installed at once, used from the next step.
  // Throws InputError when row.receiver != id() or the row is invalid (WeightRow::validate).
  void set_row(WeightRow row);
  // New set points (plug-and-play initial state; a load picked up by the primary droop moves
  // the Q and P set points of the abstract plant). The held rate is cleared.
  void reset_set_points(const SetPoints& sp, double now);
  // A jump of the set points by `delta` at any time in the hold interval (the ramp's rate is
  // kept): the abstract plant's primary droop picking up a load moves Q and P at once.
  void shift_set_points(const SetPoints& delta);
  // A change of V^r (leaders) or of the pinning (a backup leader taking over): from next step.
  void set_reference(double reference) { parameters_.reference = reference; }
  void set_pinning_gain(double b) { parameters_.pinning_gain = b; }

  NodeIndex id() const { return id_; }
  const AgentParameters& parameters() const { return parameters_; }
  const ControlGains& gains() const { return gains_; }
  const WeightRow& row() const { return row_; }
  const Mailbox& mailbox() const { return mailbox_; }
  Mailbox& mailbox() { return mailbox_; }
  const AgentControllerOptions& options() const { return options_; }
  const ControllerCounters& counters() const { return counters_; }
  std::uint64_t sequence() const { return sequence_; }

 private:
  NodeIndex id_;
  AgentParameters parameters_;
  ControlGains gains_;
  WeightRow row_;
  AgentControllerOptions options_;
  Mailbox mailbox_;
  SetPoints held_;  // sp_k, at the start of the hold interval
  SetPoints next_;  // sp_{k+1} = sp_k + h r_k
  SetPointRates rates_;
  std::optional<double> last_step_;
  std::uint64_t sequence_ = 0;
  ControllerCounters counters_;
  AverageScratch scratch_;
};

}  // namespace perron::comm
