#pragma once
// The ZeroMQ transport between agent processes (issue 9), with CurveZMQ authentication and
// encryption.
//
// Socket pattern: every agent BINDS one PULL socket (its endpoint, a CurveZMQ server) and
// CONNECTS one PUSH socket (a CurveZMQ client) per out-neighbour. Why PUSH/PULL, one PUSH per
// destination:
//   - the receiver is the CurveZMQ server, so its ZAP handler authenticates every SENDER's key
//     and libzmq stamps each received message with that key ("User-Id" metadata): the receiver
//     learns who sent each message from the transport, not from the sender's word (with PUB/SUB
//     the publisher would be the server and would authenticate its subscribers instead, and a
//     SUB connected to several publishers cannot tell whose message it got);
//   - one PUSH per destination has exactly one peer, so nothing is round-robined, and its send
//     queue (ZMQ_SNDHWM) bounds what waits for a slow or dead neighbour; with ZMQ_IMMEDIATE
//     nothing is queued to a connection whose handshake has not completed, so a dead
//     neighbour's messages are refused at once (queue_full) instead of piling up stale;
//   - Transport::send(to, bytes) names the destination endpoint, which is exactly a PUSH.
// Send and poll never block (ZMQ_DONTWAIT); a datagram is one ZeroMQ frame, delivered whole or
// not at all. ZMQ_MAXMSGSIZE on the PULL makes libzmq drop a peer that announces a longer
// frame before reading it (memory stays bounded whatever an authenticated peer sends).
//
// Authentication: a ZAP handler (ZeroMQ's RFC 27, a REP socket on "inproc://zeromq.zap.01" in
// this transport's own context, serviced by one thread) accepts a CURVE handshake only from a
// public key in ZmqTransportOptions::allowed_keys and answers with that key as the User-Id;
// every refused handshake is counted (TransportCounters::unauthenticated), and a refused peer
// never gets a pipe, so nothing it sends reaches poll(). ReceivedBytes::peer is the Z85 public
// key of the authenticated sender; the agent checks it against the sender id the message claims.
//
// Without curve (ZmqTransportOptions::curve = false, for the privacy audit's plaintext capture
// and for debugging) there is no authentication and peer is empty.
#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <set>
#include <string>
#include <string_view>

#include "perron/runtime/transport.hpp"

namespace perron::runtime {

// A CurveZMQ key pair in Z85 text (40 characters each, the form libzmq's options take).
struct CurveKeyPair {
  std::string public_key;
  std::string secret_key;
};

// A fresh key pair from libsodium via zmq_curve_keypair. Throws RunFailure when libzmq was
// built without CURVE.
CurveKeyPair generate_curve_keypair();
// The public key of a Z85 secret key (zmq_curve_public); throws InputError for a malformed one.
std::string curve_public_key(std::string_view secret_key);
// Whether `key` is 40 characters of the Z85 alphabet that decode to 32 bytes.
bool is_z85_key(std::string_view key);

// Key files of one identity `name` in `dir`: NAME.key (the public key, one line) and
// NAME.secret (the secret key, one line, created with mode 0600 and never widened). Writing
// replaces both atomically (temporary + rename); throws RunFailure when it cannot.
void write_key_pair(const std::filesystem::path& dir, const std::string& name,
                    const CurveKeyPair& pair);
// Throws InputError(file) when a file is missing, malformed, or (secret) readable by group or
// others.
CurveKeyPair read_key_pair(const std::filesystem::path& dir, const std::string& name);
std::string read_public_key(const std::filesystem::path& dir, const std::string& name);

struct ZmqTransportOptions {
  // Where the PULL socket binds; "tcp://127.0.0.1:*" picks a free port (endpoint() tells it).
  std::string bind = "tcp://127.0.0.1:*";
  std::size_t max_message_bytes = 4096;  // longer sends refused; longer frames dropped by libzmq
  int send_queue = 8;                    // ZMQ_SNDHWM per destination, messages
  int receive_queue = 1024;              // ZMQ_RCVHWM, messages
  int reconnect_interval_ms = 50;        // ZMQ_RECONNECT_IVL (a restarted neighbour is found)
  bool curve = true;
  CurveKeyPair own_key;                // required with curve
  std::set<std::string> allowed_keys;  // senders' public keys (Z85) accepted by the ZAP handler

  // Throws InputError naming the violated constraint (limits >= 1, keys Z85 when curve).
  void validate() const;
};

class ZmqTransport final : public Transport {
 public:
  // Binds (throws RunFailure when the endpoint cannot be bound, InputError for bad options).
  explicit ZmqTransport(ZmqTransportOptions options);
  ~ZmqTransport() override;
  ZmqTransport(const ZmqTransport&) = delete;
  ZmqTransport& operator=(const ZmqTransport&) = delete;

  const std::string& endpoint() const override { return endpoint_; }
  // Declares a destination: connects a PUSH to `endpoint`, authenticating it as the holder of
  // `server_public_key` (ignored without curve). Replaces an earlier declaration of it.
  void add_peer(const std::string& endpoint, const std::string& server_public_key);
  // Forgets a destination (later sends to it are refused as unknown_endpoint).
  void remove_peer(std::string_view endpoint);

  bool send(std::string_view to, std::span<const std::uint8_t> bytes) override;
  std::size_t poll(std::vector<ReceivedBytes>& out) override;
  TransportCounters counters() const override;
  // Blocks at most `seconds` (>= 0) until something can be received; returns whether it can.
  // For an agent's idle time between deadlines (so that arrival times are exact), never inside
  // send or poll.
  bool wait(double seconds);

  struct State;  // ZeroMQ context and sockets (src/runtime/zmq_transport.cc)

 private:
  ZmqTransportOptions options_;
  std::unique_ptr<State> state_;
  std::string endpoint_;
  TransportCounters counters_;
};

}  // namespace perron::runtime
