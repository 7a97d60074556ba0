#pragma once
// Link models: what happens between a sender's message and a receiver's mailbox in a simulated
// fleet. A new channel model (constant or random delay, Bernoulli or Gilbert-Elliott loss, a
// link that is down) goes here, as one more class implementing LinkModel.
//
// Where it sits:   sender: make_message + stamp -> LinkModel::transmit -> (arrival time | drop)
//                  -> the simulator delivers it at that time -> Mailbox::deliver (mailbox.hpp).
// A link model decides only whether and when; it does not touch the mailbox, so acceptance
// rules (replays, reordering, staleness) are the same for every link. Between processes, bytes
// travel over a transport instead (runtime/transport.hpp); a link model is the simulated stand-in.
//
// Contract for implementations:
//   - one instance per directed link j -> i, called in the sender's send order;
//   - deterministic: any randomness comes from the instance's own generator, seeded from the
//     simulation seed and the link (j, i), never from a shared stream, so results do not depend
//     on the order in which links are evaluated;
//   - an arrival time is >= the send time (causality) and finite.
#include <optional>

#include "perron/control_law.hpp"

namespace perron::comm {

class LinkModel {
 public:
  virtual ~LinkModel() = default;
  // The time at which `message`, sent at `send_time` (the simulation clock), reaches the
  // receiver's mailbox, or nullopt when the link drops it.
  virtual std::optional<double> transmit(const AgentMessage& message, double send_time) = 0;
};

// The continuous simulator's assumption: every message arrives, at once.
class IdealLink final : public LinkModel {
 public:
  std::optional<double> transmit(const AgentMessage&, double send_time) override {
    return send_time;
  }
};

}  // namespace perron::comm
