#include "perron/comm/mailbox.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "perron/error.hpp"

namespace perron::comm {
namespace {

// Works for const and mutable vectors (const_iterator / iterator).
template <typename Held>
auto lower(Held& held, NodeIndex sender) {
  return std::lower_bound(held.begin(), held.end(), sender, [](const HeldMessage& h, NodeIndex j) {
    return h.message.stamp.sender < j;
  });
}

bool finite_message(const AgentMessage& m) {
  return std::isfinite(m.v) && std::isfinite(m.q) && std::isfinite(m.p) && std::isfinite(m.ed) &&
         std::isfinite(m.stamp.send_time);
}

}  // namespace

void MailboxOptions::validate() const {
  if (!(staleness_timeout > 0.0)) {
    throw InputError(fmt::format("staleness_timeout must be > 0 (s), got {}", staleness_timeout));
  }
}

Mailbox::Mailbox(NodeIndex owner, MailboxOptions options) : owner_(owner), options_(options) {
  options_.validate();
}

Acceptance Mailbox::deliver(const AgentMessage& message, double arrival_time) {
  const NodeIndex sender = message.stamp.sender;
  if (sender < 0 || sender == owner_ || !std::isfinite(arrival_time) || !finite_message(message)) {
    ++counters_.invalid;
    return Acceptance::kInvalid;
  }
  const auto it = lower(held_, sender);
  if (it == held_.end() || it->message.stamp.sender != sender) {
    held_.insert(it, HeldMessage{message, arrival_time});
    ++counters_.accepted;
    return Acceptance::kAccepted;
  }
  const std::uint64_t held_sequence = it->message.stamp.sequence;
  if (message.stamp.sequence == held_sequence) {
    ++counters_.replayed;
    return Acceptance::kReplayed;
  }
  if (message.stamp.sequence < held_sequence) {
    ++counters_.out_of_order;
    return Acceptance::kOutOfOrder;
  }
  *it = HeldMessage{message, arrival_time};
  ++counters_.accepted;
  return Acceptance::kAccepted;
}

const HeldMessage* Mailbox::latest(NodeIndex sender) const {
  const auto it = lower(held_, sender);
  return it != held_.end() && it->message.stamp.sender == sender ? &*it : nullptr;
}

const HeldMessage* Mailbox::fresh(NodeIndex sender, double now) const {
  const HeldMessage* h = latest(sender);
  return h != nullptr && !is_stale(*h, now) ? h : nullptr;
}

std::optional<double> Mailbox::age(NodeIndex sender, double now) const {
  const HeldMessage* h = latest(sender);
  if (h == nullptr) return std::nullopt;
  return h->age(now);
}

bool Mailbox::forget(NodeIndex sender) {
  const auto it = lower(held_, sender);
  if (it == held_.end() || it->message.stamp.sender != sender) return false;
  held_.erase(it);
  return true;
}

RowAverages mailbox_averages(const Mailbox& mailbox, const WeightRow& row, double now,
                             AverageScratch& scratch) {
  scratch.messages.clear();
  scratch.voltage.clear();
  scratch.reactive.clear();
  scratch.power.clear();
  RowAverages out;
  // Both sequences are ascending by sender: one merge walk, O(row + held).
  const std::span<const HeldMessage> held = mailbox.held();
  std::size_t h = 0;
  for (const SenderWeight& w : row.entries) {
    while (h < held.size() && held[h].message.stamp.sender < w.sender) ++h;
    if (h == held.size() || held[h].message.stamp.sender != w.sender ||
        mailbox.is_stale(held[h], now)) {
      ++out.missing;
      continue;
    }
    const HeldMessage& m = held[h];
    scratch.messages.push_back(m.message);
    scratch.voltage.push_back(w.voltage);
    scratch.reactive.push_back(w.reactive);
    scratch.power.push_back(w.power);
    out.max_age = std::max(out.max_age, m.age(now));
    out.max_age_since_send = std::max(out.max_age_since_send, m.age_since_send(now));
  }
  out.used = scratch.messages.size();
  out.averages =
      accumulate_messages(scratch.messages, scratch.voltage, scratch.reactive, scratch.power);
  return out;
}

RowAverages mailbox_averages(const Mailbox& mailbox, const WeightRow& row, double now) {
  AverageScratch scratch;
  return mailbox_averages(mailbox, row, now, scratch);
}

}  // namespace perron::comm
