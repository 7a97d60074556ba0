// The ZeroMQ transport on 127.0.0.1 with ports chosen by the kernel: datagrams round-trip whole
// and labelled with the sender's authenticated key, unknown keys never get a message through
// (and are counted), oversized and multipart frames are refused and counted, never delivered.
#include "perron/runtime/zmq_transport.hpp"

#include <gtest/gtest.h>
#include <sys/stat.h>

#include <chrono>
#include <filesystem>
#include <functional>
#include <random>
#include <thread>
#include <zmq.hpp>

#include "perron/comm/codec.hpp"
#include "perron/error.hpp"

namespace perron::runtime {
namespace {

namespace fs = std::filesystem;

// Polls `condition` every millisecond for at most `timeout`; returns its last value.
bool eventually(const std::function<bool()>& condition,
                std::chrono::milliseconds timeout = std::chrono::milliseconds(3000)) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    if (condition()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return condition();
}

ZmqTransportOptions curve_options(const CurveKeyPair& own, std::set<std::string> allowed) {
  ZmqTransportOptions o;
  o.own_key = own;
  o.allowed_keys = std::move(allowed);
  return o;
}

// Sends `bytes` from `a` to `to` until one send is accepted and `b` has received something.
std::vector<ReceivedBytes> deliver(ZmqTransport& a, ZmqTransport& b,
                                   std::span<const std::uint8_t> bytes) {
  std::vector<ReceivedBytes> got;
  eventually([&] {
    if (a.counters().sent == 0) a.send(b.endpoint(), bytes);
    b.poll(got);
    return !got.empty();
  });
  return got;
}

TEST(ZmqTransport, RoundTripCarriesTheAuthenticatedKey) {
  const CurveKeyPair ka = generate_curve_keypair(), kb = generate_curve_keypair();
  ZmqTransport a(curve_options(ka, {kb.public_key}));
  ZmqTransport b(curve_options(kb, {ka.public_key}));
  EXPECT_EQ(b.endpoint().rfind("tcp://127.0.0.1:", 0), 0u) << b.endpoint();
  EXPECT_NE(a.endpoint(), b.endpoint());
  a.add_peer(b.endpoint(), kb.public_key);

  AgentMessage m{1.01, -0.2, 0.3, 0.04, MessageStamp{3, 17, 12.5}};
  const comm::EncodedMessage bytes = comm::encode(m);
  const std::vector<ReceivedBytes> got = deliver(a, b, bytes);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].peer, ka.public_key);
  ASSERT_EQ(got[0].bytes.size(), bytes.size());
  EXPECT_TRUE(std::equal(bytes.begin(), bytes.end(), got[0].bytes.begin()));
  const comm::DecodeResult d = comm::decode(got[0].bytes);
  ASSERT_TRUE(d.ok()) << d.reason;
  EXPECT_EQ(d.message.stamp.sequence, 17u);
  EXPECT_EQ(d.message.v, 1.01);
  EXPECT_EQ(b.counters().unauthenticated, 0u);

  // Many datagrams arrive in order, each whole, at most once.
  std::mt19937 rng(7);
  std::vector<std::vector<std::uint8_t>> sent;
  for (int k = 0; k < 5; ++k) {
    std::vector<std::uint8_t> x(1 + rng() % 2000);
    for (auto& byte : x) byte = static_cast<std::uint8_t>(rng());
    ASSERT_TRUE(eventually([&] { return a.send(b.endpoint(), x); }));
    sent.push_back(std::move(x));
  }
  std::vector<ReceivedBytes> more;
  eventually([&] {
    b.poll(more);
    return more.size() >= sent.size();
  });
  ASSERT_EQ(more.size(), sent.size());
  for (std::size_t k = 0; k < sent.size(); ++k) EXPECT_EQ(more[k].bytes, sent[k]);
  EXPECT_EQ(b.counters().received, 1 + sent.size());
}

TEST(ZmqTransport, UnknownKeyIsRefusedAndCounted) {
  const CurveKeyPair kb = generate_curve_keypair(), known = generate_curve_keypair(),
                     stranger = generate_curve_keypair();
  ZmqTransport b(curve_options(kb, {known.public_key}));
  ZmqTransport c(curve_options(stranger, {}));
  c.add_peer(b.endpoint(), kb.public_key);
  const comm::EncodedMessage bytes = comm::encode(AgentMessage{});
  std::vector<ReceivedBytes> got;
  // The handshake is refused, so the stranger never gets a pipe: its sends are refused locally
  // (ZMQ_IMMEDIATE) and nothing reaches b; every refused handshake is counted.
  ASSERT_TRUE(eventually([&] {
    c.send(b.endpoint(), bytes);
    b.poll(got);
    return b.counters().unauthenticated >= 1;
  }));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  b.poll(got);
  EXPECT_TRUE(got.empty());
  EXPECT_EQ(b.counters().received, 0u);
  EXPECT_EQ(c.counters().sent, 0u);
  EXPECT_GT(c.counters().queue_full, 0u);
}

TEST(ZmqTransport, WrongServerKeyNeverConnects) {
  const CurveKeyPair ka = generate_curve_keypair(), kb = generate_curve_keypair(),
                     impostor = generate_curve_keypair();
  ZmqTransport b(curve_options(kb, {ka.public_key}));
  ZmqTransport a(curve_options(ka, {}));
  a.add_peer(b.endpoint(), impostor.public_key);  // a believes b is someone else
  const comm::EncodedMessage bytes = comm::encode(AgentMessage{});
  std::vector<ReceivedBytes> got;
  eventually(
      [&] {
        a.send(b.endpoint(), bytes);
        b.poll(got);
        return !got.empty();
      },
      std::chrono::milliseconds(300));
  EXPECT_TRUE(got.empty());
  EXPECT_EQ(a.counters().sent, 0u);
}

TEST(ZmqTransport, OversizedAndMultipartAreCountedNotDelivered) {
  const CurveKeyPair ka = generate_curve_keypair(), kb = generate_curve_keypair();
  ZmqTransportOptions ob = curve_options(kb, {ka.public_key});
  ob.max_message_bytes = 100;
  ZmqTransport b(ob);
  ZmqTransportOptions oa = curve_options(ka, {kb.public_key});
  oa.max_message_bytes = 10000;  // a sender with a larger limit than b's
  ZmqTransport a(oa);
  a.add_peer(b.endpoint(), kb.public_key);

  // The sender refuses what exceeds its own limit.
  const std::vector<std::uint8_t> huge(10001, 1);
  EXPECT_FALSE(a.send(b.endpoint(), huge));
  EXPECT_EQ(a.counters().oversized, 1u);
  // Unknown destinations are refused.
  EXPECT_FALSE(a.send("tcp://127.0.0.1:1", std::span(huge).first(3)));
  EXPECT_EQ(a.counters().unknown_endpoint, 1u);

  // Just above b's limit (within the CurveZMQ allowance): delivered by libzmq, refused by poll.
  const std::vector<std::uint8_t> big(300, 2), ok(100, 3);
  std::vector<ReceivedBytes> got;
  ASSERT_TRUE(eventually([&] { return a.send(b.endpoint(), big); }));
  ASSERT_TRUE(eventually([&] { return a.send(b.endpoint(), ok); }));
  ASSERT_TRUE(eventually([&] {
    b.poll(got);
    return !got.empty();
  }));
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].bytes, ok);
  EXPECT_EQ(b.counters().oversized, 1u);
}

TEST(ZmqTransport, MultipartFromAnAuthenticatedPeerIsDropped) {
  const CurveKeyPair ka = generate_curve_keypair(), kb = generate_curve_keypair();
  ZmqTransport b(curve_options(kb, {ka.public_key}));
  zmq::context_t context;
  zmq::socket_t raw(context, zmq::socket_type::push);
  raw.set(zmq::sockopt::linger, 0);
  raw.set(zmq::sockopt::curve_serverkey, kb.public_key);
  raw.set(zmq::sockopt::curve_publickey, ka.public_key);
  raw.set(zmq::sockopt::curve_secretkey, ka.secret_key);
  raw.connect(b.endpoint());
  raw.send(zmq::str_buffer("part one"), zmq::send_flags::sndmore);
  raw.send(zmq::str_buffer("part two"), zmq::send_flags::none);
  raw.send(zmq::str_buffer("single"), zmq::send_flags::none);
  std::vector<ReceivedBytes> got;
  ASSERT_TRUE(eventually([&] {
    b.poll(got);
    return !got.empty();
  }));
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(std::string(got[0].bytes.begin(), got[0].bytes.end()), "single");
  EXPECT_EQ(got[0].peer, ka.public_key);
  EXPECT_EQ(b.counters().malformed, 1u);
}

TEST(ZmqTransport, RestartedReceiverIsReachedAgain) {
  const CurveKeyPair ka = generate_curve_keypair(), kb = generate_curve_keypair();
  ZmqTransport a(curve_options(ka, {}));
  std::string endpoint;
  {
    ZmqTransport b(curve_options(kb, {ka.public_key}));
    endpoint = b.endpoint();
    a.add_peer(endpoint, kb.public_key);
    ASSERT_EQ(deliver(a, b, std::vector<std::uint8_t>{1}).size(), 1u);
  }
  // b is gone: a's sends are refused at once (nothing queued for a dead neighbour).
  ASSERT_TRUE(eventually([&] { return !a.send(endpoint, std::vector<std::uint8_t>{2}); }));
  ZmqTransportOptions ob = curve_options(kb, {ka.public_key});
  ob.bind = endpoint;
  ZmqTransport b2(ob);
  std::vector<ReceivedBytes> got;
  ASSERT_TRUE(eventually([&] {
    a.send(endpoint, std::vector<std::uint8_t>{3});
    b2.poll(got);
    return !got.empty();
  }));
  EXPECT_EQ(got.front().bytes, std::vector<std::uint8_t>{3});
}

TEST(ZmqTransport, OptionsAreValidated) {
  ZmqTransportOptions o;
  EXPECT_THROW(o.validate(), InputError);  // curve without keys
  o.curve = false;
  EXPECT_NO_THROW(o.validate());
  o.send_queue = 0;
  EXPECT_THROW(o.validate(), InputError);
  o = ZmqTransportOptions{};
  o.own_key = generate_curve_keypair();
  o.allowed_keys = {"not a key"};
  EXPECT_THROW(o.validate(), InputError);
  o.allowed_keys.clear();
  o.bind = "tcp://256.0.0.1:*";
  EXPECT_THROW(ZmqTransport{o}, RunFailure);
}

TEST(CurveKeys, FilesRoundTripWithPrivateSecrets) {
  const fs::path dir = fs::temp_directory_path() / ("perron-keys-" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const CurveKeyPair pair = generate_curve_keypair();
  EXPECT_TRUE(is_z85_key(pair.public_key));
  EXPECT_EQ(curve_public_key(pair.secret_key), pair.public_key);
  write_key_pair(dir, "a", pair);
  struct stat st {};
  ASSERT_EQ(::stat((dir / "a.secret").c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u);
  const CurveKeyPair back = read_key_pair(dir, "a");
  EXPECT_EQ(back.public_key, pair.public_key);
  EXPECT_EQ(back.secret_key, pair.secret_key);
  EXPECT_EQ(read_public_key(dir, "a"), pair.public_key);

  ::chmod((dir / "a.secret").c_str(), 0644);
  EXPECT_THROW(read_key_pair(dir, "a"), InputError);
  ::chmod((dir / "a.secret").c_str(), 0600);
  write_key_pair(dir, "b", generate_curve_keypair());
  fs::copy_file(dir / "b.key", dir / "a.key", fs::copy_options::overwrite_existing);
  EXPECT_THROW(read_key_pair(dir, "a"), InputError);  // public key of another pair
  EXPECT_THROW(read_key_pair(dir, "missing"), InputError);
  EXPECT_FALSE(is_z85_key("short"));
  fs::remove_all(dir);
}

}  // namespace
}  // namespace perron::runtime
