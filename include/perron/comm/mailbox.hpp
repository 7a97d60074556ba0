#pragma once
// A receiver's mailbox: the latest message per sender, with its arrival time, and the neighbour
// averages the per-agent law needs, computed from it with a sender-keyed row (weight_row.hpp).
//
// What goes here: what a receiving agent does with messages once they have reached it, whatever
// carried them (a link model of link.hpp in the agent-level simulator, a transport of
// runtime/transport.hpp plus the decoder of codec.hpp in an agent process). What does not go
// here: delay, loss or reordering (a link model), bytes and endpoints (a transport).
//
// Acceptance. Each sender numbers its messages with a strictly increasing sequence
// (MessageStamp). A message is accepted only when its sequence is larger than the one held for
// its sender; otherwise it is rejected as a replay (the same sequence: a duplicate) or as out of
// order (an older one), and each reason is counted. So, for any order in which a set of
// messages is delivered, the mailbox ends up holding the one with the largest sequence of each
// sender: the held state is order-independent.
//
// Restarts. The mailbox never resets a sender's sequence by itself, not even when the sender has
// gone stale, since that would let a replay of old messages in after a gap. A sender that
// restarts must continue above its old sequence (e.g. an epoch in the high bits), or the owner
// of the mailbox, having learnt of the restart by other means, calls forget(sender).
//
// Ages and staleness. Times are the receiver's clock, in seconds. The age of a held message is
// now - arrival_time (no clock synchronisation assumed); now - send_time, meaningful only when
// clocks agree (a simulator), is reported beside it. A sender whose held message is older than
// MailboxOptions::staleness_timeout counts as gone: its message is no longer used, i.e. the
// receiver holds a neighbour's last value for at most the timeout.
#include <cstdint>
#include <limits>
#include <optional>
#include <span>
#include <vector>

#include "perron/comm/weight_row.hpp"
#include "perron/control_law.hpp"

namespace perron::comm {

struct MailboxOptions {
  // s; held messages that arrived more than this long ago are stale (the sender counts as
  // gone). +inf: never stale.
  double staleness_timeout = std::numeric_limits<double>::infinity();

  // Throws InputError unless staleness_timeout > 0 (NaN refused; +inf allowed).
  void validate() const;
};

enum class Acceptance {
  kAccepted,
  kReplayed,    // same sequence as the held message of that sender
  kOutOfOrder,  // older sequence than the held message
  kInvalid,     // sender < 0 or the mailbox's own agent, or a non-finite time or payload
};

struct MailboxCounters {
  std::uint64_t accepted = 0;
  std::uint64_t replayed = 0;
  std::uint64_t out_of_order = 0;
  std::uint64_t invalid = 0;
};

struct HeldMessage {
  AgentMessage message;
  double arrival_time = 0.0;  // receiver's clock, s

  double age(double now) const { return now - arrival_time; }
  // Age of the data itself (includes the link delay); needs the sender's clock to agree.
  double age_since_send(double now) const { return now - message.stamp.send_time; }
};

class Mailbox {
 public:
  // `owner` is the receiving agent (its own messages are refused); -1 for none.
  explicit Mailbox(NodeIndex owner = -1, MailboxOptions options = {});

  // Offers a message that arrived at `arrival_time`. Call it at the arrival time, so that
  // arrival_time <= now in later queries (ages are now - arrival_time, negative otherwise).
  Acceptance deliver(const AgentMessage& message, double arrival_time);

  // The held message of `sender`, or nullptr (never received, or forgotten).
  const HeldMessage* latest(NodeIndex sender) const;
  // The held message when it is not stale at `now` (age <= staleness_timeout), else nullptr.
  const HeldMessage* fresh(NodeIndex sender, double now) const;
  // The age of `sender`'s held message at `now`, or nullopt when none is held.
  std::optional<double> age(NodeIndex sender, double now) const;
  bool is_stale(const HeldMessage& held, double now) const {
    return !(held.age(now) <= options_.staleness_timeout);
  }

  // Drops `sender`'s held message and sequence (see Restarts above). Returns whether one was held.
  bool forget(NodeIndex sender);

  std::span<const HeldMessage> held() const { return held_; }  // ascending by sender
  const MailboxCounters& counters() const { return counters_; }
  const MailboxOptions& options() const { return options_; }
  NodeIndex owner() const { return owner_; }

 private:
  NodeIndex owner_;
  MailboxOptions options_;
  std::vector<HeldMessage> held_;  // strictly ascending by message.stamp.sender
  MailboxCounters counters_;
};

// The neighbour averages of one receiver, with what went into them.
struct RowAverages {
  NeighbourAverages averages;
  std::size_t used = 0;             // row entries with a fresh message
  std::size_t missing = 0;          // row entries skipped: nothing held, or stale
  double max_age = 0.0;             // largest age (now - arrival) of a used message; 0 if none used
  double max_age_since_send = 0.0;  // largest now - send_time of a used message; 0 if none
};

// Reusable buffers so that mailbox_averages does not allocate per call in a runtime loop.
struct AverageScratch {
  std::vector<AgentMessage> messages;
  std::vector<double> voltage, reactive, power;
};

// avg = sum over the row's senders j with a fresh message of (w_ij / l) m_j, per loop, computed
// by accumulate_messages (control_law.hpp: the law written once), in ascending sender order; so
// with every message fresh it equals closed_loop_rhs_agentwise's averages bitwise.
//
// A missing sender (nothing held, or stale) is SKIPPED: its term is left out, exactly as if it
// had reported zeros. The remaining weights of the row then no longer satisfy the design
// equation sum_j w_ij v_j = l v_i, so the consensus of row i is biased (towards 0 for Q, V, P
// and Ed) until the row is re-designed for the in-neighbours that are left (the row-local
// closed form; issue 8's re-design). Held messages from senders not in the row are ignored.
RowAverages mailbox_averages(const Mailbox& mailbox, const WeightRow& row, double now,
                             AverageScratch& scratch);
RowAverages mailbox_averages(const Mailbox& mailbox, const WeightRow& row, double now);

}  // namespace perron::comm
