// The loopback transport: whole datagrams, FIFO per receiver, the origin reported by the
// transport itself, each refusal counted; and a message's path across it, encode -> send ->
// poll -> decode -> mailbox, ends with the message the sender made, bit for bit.
#include "perron/runtime/transport.hpp"

#include <gtest/gtest.h>

#include <vector>

#include "perron/comm/codec.hpp"
#include "perron/comm/mailbox.hpp"
#include "test_support.hpp"

namespace perron::runtime {
namespace {

std::vector<std::uint8_t> bytes_of(std::initializer_list<int> values) {
  std::vector<std::uint8_t> out;
  for (int v : values) out.push_back(static_cast<std::uint8_t>(v));
  return out;
}

TEST(LoopbackTransport, DeliversWholeDatagramsInSendOrderWithTheirOrigin) {
  LoopbackNetwork net;
  auto a = net.open("a"), b = net.open("b"), c = net.open("c");
  EXPECT_EQ(a->endpoint(), "a");
  EXPECT_TRUE(a->send("c", bytes_of({1, 2, 3})));
  EXPECT_TRUE(b->send("c", bytes_of({4})));
  EXPECT_TRUE(a->send("c", bytes_of({})));  // empty datagrams are datagrams too
  std::vector<ReceivedBytes> got;
  EXPECT_EQ(b->poll(got), 0u);
  EXPECT_EQ(c->poll(got), 3u);
  ASSERT_EQ(got.size(), 3u);
  EXPECT_EQ(got[0].peer, "a");
  EXPECT_EQ(got[0].bytes, bytes_of({1, 2, 3}));
  EXPECT_EQ(got[1].peer, "b");
  EXPECT_EQ(got[1].bytes, bytes_of({4}));
  EXPECT_TRUE(got[2].bytes.empty());
  EXPECT_EQ(c->poll(got), 0u);  // each datagram once
  EXPECT_EQ(a->counters().sent, 2u);
  EXPECT_EQ(c->counters().received, 3u);
}

TEST(LoopbackTransport, CountsEachRefusal) {
  LoopbackNetwork net(LoopbackOptions{/*max_message_bytes=*/4, /*max_queued=*/2});
  auto a = net.open("a");
  auto b = net.open("b");
  EXPECT_FALSE(a->send("nobody", bytes_of({1})));
  EXPECT_FALSE(a->send("b", bytes_of({1, 2, 3, 4, 5})));
  EXPECT_TRUE(a->send("b", bytes_of({1, 2, 3, 4})));
  EXPECT_TRUE(a->send("b", bytes_of({1})));
  EXPECT_FALSE(a->send("b", bytes_of({2})));  // queue full
  const TransportCounters k = a->counters();
  EXPECT_EQ(k.sent, 2u);
  EXPECT_EQ(k.unknown_endpoint, 1u);
  EXPECT_EQ(k.oversized, 1u);
  EXPECT_EQ(k.queue_full, 1u);
  // A closed endpoint is gone, as a killed process would be; its name can be opened again.
  b.reset();
  EXPECT_FALSE(a->send("b", bytes_of({1})));
  EXPECT_EQ(a->counters().unknown_endpoint, 2u);
  auto b2 = net.open("b");
  std::vector<ReceivedBytes> got;
  EXPECT_EQ(b2->poll(got), 0u);  // nothing left over from the old endpoint
}

TEST(LoopbackTransport, RefusesBadEndpointsAndOptions) {
  LoopbackNetwork net;
  auto a = net.open("a");
  testing::expect_input_error([&] { net.open("a"); });
  testing::expect_input_error([&] { net.open(""); });
  // A name quoted in an error is made printable (no raw control bytes in a one-line message).
  auto x = net.open("x\ny");
  const InputError e = testing::expect_input_error([&] { net.open("x\ny"); });
  EXPECT_EQ(std::string(e.what()).find('\n'), std::string::npos) << e.what();
  EXPECT_NE(std::string(e.what()).find("x\\x0ay"), std::string::npos) << e.what();
  testing::expect_input_error([] { LoopbackNetwork bad(LoopbackOptions{0, 1}); });
  testing::expect_input_error([] { LoopbackNetwork bad(LoopbackOptions{1, 0}); });
}

TEST(LoopbackTransport, CarriesEncodedMessagesIntoAMailboxUnchanged) {
  LoopbackNetwork net;
  auto sender = net.open("agent-3");
  auto receiver = net.open("agent-0");
  AgentMessage m{1.02, -0.25, 0.5, 1e-300};
  for (std::uint64_t seq : {1u, 2u, 2u, 1u}) {  // a duplicate and a reordered one
    m.stamp = {3, seq, 0.01 * static_cast<double>(seq)};
    const comm::EncodedMessage bytes = comm::encode(m);
    ASSERT_TRUE(sender->send("agent-0", bytes));
  }
  ASSERT_TRUE(sender->send("agent-0", bytes_of({0x50, 0x4d, 9})));  // another version
  std::vector<ReceivedBytes> got;
  receiver->poll(got);
  comm::Mailbox box(0);
  int refused = 0;
  for (const ReceivedBytes& r : got) {
    const comm::DecodeResult d = comm::decode(r.bytes);
    if (!d.ok()) {
      ++refused;
      EXPECT_EQ(d.status, comm::DecodeStatus::kWrongVersion);
      continue;
    }
    box.deliver(d.message, 0.05);
  }
  EXPECT_EQ(refused, 1);
  EXPECT_EQ(box.counters().accepted, 2u);
  EXPECT_EQ(box.counters().replayed, 1u);
  EXPECT_EQ(box.counters().out_of_order, 1u);
  const comm::HeldMessage* h = box.latest(3);
  ASSERT_NE(h, nullptr);
  EXPECT_EQ(h->message.stamp.sequence, 2u);
  EXPECT_EQ(h->message.stamp.send_time, 0.02);
  EXPECT_EQ(h->message.v, 1.02);
  EXPECT_EQ(h->message.q, -0.25);
  EXPECT_EQ(h->message.p, 0.5);
  EXPECT_EQ(h->message.ed, 1e-300);
}

}  // namespace
}  // namespace perron::runtime
