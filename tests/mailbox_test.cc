// The mailbox: latest message per sender by sequence number, each rejection counted by its
// reason, order-independent held state, ages and staleness, and neighbour averages over the
// fresh messages of a sender-keyed row equal to the law's accumulate_messages on them.
#include "perron/comm/mailbox.hpp"

#include <gtest/gtest.h>
#include <rapidcheck.h>

#include <algorithm>
#include <limits>
#include <map>
#include <random>
#include <vector>

#include "perron/comm/weight_row.hpp"
#include "rapidcheck_support.hpp"
#include "test_support.hpp"

namespace perron::comm {
namespace {

AgentMessage msg(NodeIndex sender, std::uint64_t seq, double t = 0.0, double value = 1.0) {
  AgentMessage m{value, 2 * value, 3 * value, 4 * value};
  m.stamp = {sender, seq, t};
  return m;
}

TEST(Mailbox, KeepsTheNewestSequenceAndCountsEachRejection) {
  Mailbox box(/*owner=*/9);
  EXPECT_EQ(box.deliver(msg(3, 5, 0.0, 1.0), 0.1), Acceptance::kAccepted);
  EXPECT_EQ(box.deliver(msg(3, 5, 0.0, 7.0), 0.2), Acceptance::kReplayed);
  EXPECT_EQ(box.deliver(msg(3, 4, 0.0, 7.0), 0.3), Acceptance::kOutOfOrder);
  EXPECT_EQ(box.deliver(msg(3, 0, 0.0, 7.0), 0.3), Acceptance::kOutOfOrder);
  ASSERT_NE(box.latest(3), nullptr);
  EXPECT_EQ(box.latest(3)->message.v, 1.0);  // rejected messages changed nothing
  EXPECT_EQ(box.latest(3)->arrival_time, 0.1);
  EXPECT_EQ(box.deliver(msg(3, 6, 0.0, 8.0), 0.4), Acceptance::kAccepted);
  EXPECT_EQ(box.latest(3)->message.v, 8.0);
  EXPECT_EQ(box.latest(3)->arrival_time, 0.4);
  // Sequence numbers are per sender: another sender's low sequence is new.
  EXPECT_EQ(box.deliver(msg(1, 0), 0.4), Acceptance::kAccepted);
  const MailboxCounters& c = box.counters();
  EXPECT_EQ(c.accepted, 3u);
  EXPECT_EQ(c.replayed, 1u);
  EXPECT_EQ(c.out_of_order, 2u);
  EXPECT_EQ(c.invalid, 0u);
  ASSERT_EQ(box.held().size(), 2u);
  EXPECT_EQ(box.held()[0].message.stamp.sender, 1);  // ascending by sender
  EXPECT_EQ(box.held()[1].message.stamp.sender, 3);
  EXPECT_EQ(box.latest(2), nullptr);
}

TEST(Mailbox, RefusesInvalidMessagesWithoutHoldingThem) {
  Mailbox box(/*owner=*/2);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  AgentMessage bad_payload = msg(1, 1);
  bad_payload.ed = nan;
  AgentMessage bad_time = msg(1, 1, inf);
  EXPECT_EQ(box.deliver(msg(-1, 1), 0.0), Acceptance::kInvalid);
  EXPECT_EQ(box.deliver(msg(2, 1), 0.0), Acceptance::kInvalid);  // its own
  EXPECT_EQ(box.deliver(msg(1, 1), nan), Acceptance::kInvalid);
  EXPECT_EQ(box.deliver(bad_payload, 0.0), Acceptance::kInvalid);
  EXPECT_EQ(box.deliver(bad_time, 0.0), Acceptance::kInvalid);
  EXPECT_EQ(box.counters().invalid, 5u);
  EXPECT_TRUE(box.held().empty());
  // An invalid message does not consume the sequence: the valid one with it is accepted.
  EXPECT_EQ(box.deliver(msg(1, 1), 0.0), Acceptance::kAccepted);
}

TEST(Mailbox, AgesAndStalenessUseTheArrivalTime) {
  Mailbox box(-1, MailboxOptions{0.5});
  box.deliver(msg(4, 1, /*send_time=*/0.75), /*arrival_time=*/1.0);
  EXPECT_EQ(box.age(4, 1.25), 0.25);
  EXPECT_EQ(box.latest(4)->age_since_send(1.25), 0.5);
  EXPECT_FALSE(box.age(5, 1.25).has_value());
  EXPECT_NE(box.fresh(4, 1.5), nullptr);  // age == timeout: still fresh
  EXPECT_EQ(box.fresh(4, 1.5000001), nullptr);
  EXPECT_NE(box.latest(4), nullptr);  // stale is not forgotten
  // Staleness does not reset the sequence (that would let a replay in after a gap) ...
  EXPECT_EQ(box.deliver(msg(4, 1), 2.0), Acceptance::kReplayed);
  // ... forget() does, for a restart learnt of by other means.
  EXPECT_TRUE(box.forget(4));
  EXPECT_FALSE(box.forget(4));
  EXPECT_EQ(box.deliver(msg(4, 0), 2.0), Acceptance::kAccepted);
  EXPECT_NE(box.fresh(4, 2.0), nullptr);
}

TEST(Mailbox, OptionsRefuseNonPositiveTimeouts) {
  for (double t : {0.0, -1.0, std::numeric_limits<double>::quiet_NaN()}) {
    const InputError e = testing::expect_input_error([&] { Mailbox box(0, MailboxOptions{t}); });
    EXPECT_NE(std::string(e.what()).find("staleness_timeout"), std::string::npos) << e.what();
  }
  EXPECT_NO_THROW(MailboxOptions{std::numeric_limits<double>::infinity()}.validate());
}

// For any multiset of messages delivered in any order, the mailbox holds, per sender, the
// message with the largest sequence, and every delivery is counted exactly once.
PERRON_RC_PROP(Mailbox, HeldStateIsOrderIndependent, 0x6d61696cULL, 300, ()) {
  const int count = *rc::gen::inRange(0, 60);
  std::vector<AgentMessage> messages;
  for (int k = 0; k < count; ++k) {
    // Few senders and few sequences, so duplicates and reordering are common.
    messages.push_back(msg(*rc::gen::inRange(0, 5), *rc::gen::inRange<std::uint64_t>(0, 8), 0.0,
                           static_cast<double>(k)));
  }
  const auto order = *rc::gen::arbitrary<std::uint64_t>();
  std::vector<AgentMessage> shuffled = messages;
  std::mt19937_64 rng(order);
  std::shuffle(shuffled.begin(), shuffled.end(), rng);

  Mailbox box;
  for (const AgentMessage& m : shuffled) box.deliver(m, 0.0);
  std::map<NodeIndex, std::uint64_t> newest;
  for (const AgentMessage& m : messages) {
    auto [it, inserted] = newest.try_emplace(m.stamp.sender, m.stamp.sequence);
    if (!inserted) it->second = std::max(it->second, m.stamp.sequence);
  }
  RC_ASSERT(box.held().size() == newest.size());
  for (const auto& [sender, seq] : newest) {
    RC_ASSERT(box.latest(sender) != nullptr);
    RC_ASSERT(box.latest(sender)->message.stamp.sequence == seq);
  }
  const MailboxCounters& c = box.counters();
  RC_ASSERT(c.accepted + c.replayed + c.out_of_order + c.invalid ==
            static_cast<std::uint64_t>(count));
  RC_ASSERT(c.invalid == 0u);
}

TEST(MailboxAverages, UseFreshRowSendersOnlyThroughTheLaw) {
  WeightRow row{0, {{1, 0.1, 0.2, 0.3}, {2, 0.4, 0.5, 0.6}, {4, 0.7, 0.8, 0.9}}};
  row.validate();
  Mailbox box(0, MailboxOptions{1.0});
  box.deliver(msg(1, 1, 0.0, 10.0), 0.0);    // stale at now = 2
  box.deliver(msg(2, 1, 0.5, 20.0), 1.5);    // fresh
  box.deliver(msg(3, 1, 0.0, 30.0), 1.5);    // not in the row: ignored
  box.deliver(msg(4, 1, 1.25, 40.0), 1.75);  // fresh; sender 5 never heard of
  row.set({5, 1.0, 1.0, 1.0});
  const RowAverages r = mailbox_averages(box, row, 2.0);
  EXPECT_EQ(r.used, 2u);
  EXPECT_EQ(r.missing, 2u);
  EXPECT_EQ(r.max_age, 0.5);
  EXPECT_EQ(r.max_age_since_send, 1.5);
  // Oracle: the law's own accumulation over exactly the fresh row senders, in sender order.
  const AgentMessage used[] = {box.latest(2)->message, box.latest(4)->message};
  const double wv[] = {0.4, 0.7}, wq[] = {0.5, 0.8}, wp[] = {0.6, 0.9};
  const NeighbourAverages expect = accumulate_messages(used, wv, wq, wp);
  EXPECT_EQ(r.averages.v, expect.v);
  EXPECT_EQ(r.averages.q, expect.q);
  EXPECT_EQ(r.averages.p, expect.p);
  EXPECT_EQ(r.averages.ed, expect.ed);
  EXPECT_DOUBLE_EQ(r.averages.v, 0.4 * 20 + 0.7 * 40);
  EXPECT_DOUBLE_EQ(r.averages.ed, 0.6 * 80 + 0.9 * 160);
}

TEST(MailboxAverages, EmptyMailboxGivesZeroAveragesAndCountsEverySenderMissing) {
  const WeightRow row{0, {{1, 0.5, 0.5, 0.5}, {2, 0.5, 0.5, 0.5}}};
  const RowAverages r = mailbox_averages(Mailbox(0), row, 0.0);
  EXPECT_EQ(r.used, 0u);
  EXPECT_EQ(r.missing, 2u);
  EXPECT_EQ(r.averages.v, 0.0);
  EXPECT_EQ(r.averages.ed, 0.0);
}

}  // namespace
}  // namespace perron::comm
