#pragma once
// Transports: how encoded messages travel between agent processes that share no memory. A new
// transport (ZeroMQ with CurveZMQ, UDP, a capture/replay harness) goes here, as one more class
// implementing Transport; its implementation goes in src/runtime/ (perron::runtime, which links
// ZeroMQ). The in-process loopback below needs nothing and lives in src/comm/transport.cc.
//
// Where it sits:   sender: make_message + stamp -> comm::encode (comm/codec.hpp)
//                  -> Transport::send(neighbour endpoint, bytes)  ... other process ...
//                  Transport::poll -> comm::decode -> comm::Mailbox::deliver (comm/mailbox.hpp).
// A transport moves opaque bytes and never interprets them: versioning, validation and replay
// protection are the codec's and the mailbox's, so every transport gets them alike. In the
// simulator the stand-in for a transport is a link model (comm/link.hpp), which works on
// messages, not bytes.
//
// Contract for implementations:
//   - send and poll never block (an agent runs at a fixed period and must not miss it);
//   - a datagram is delivered whole or not at all (no partial messages), at most once;
//   - ReceivedBytes::peer is what the transport itself knows of the origin (an authenticated
//     key for CurveZMQ, the endpoint name for loopback), so that the receiver can check it
//     against the sender id the message claims: that id is the sender's word only.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace perron::runtime {

struct ReceivedBytes {
  std::string peer;  // the transport's identity of the origin (see above)
  std::vector<std::uint8_t> bytes;
};

// What a transport counts on its side (the decoder and the mailbox count the rest).
struct TransportCounters {
  std::uint64_t sent = 0;              // accepted by send()
  std::uint64_t unknown_endpoint = 0;  // refused: no such endpoint (or it has closed)
  std::uint64_t oversized = 0;         // refused: longer than the transport's limit
  std::uint64_t queue_full = 0;        // dropped: the receiver's queue was full
  std::uint64_t received = 0;          // returned by poll()
  // Receiving side of a network transport (ZeroMQ): connection attempts refused because the
  // peer's key is not a known one (CurveZMQ's ZAP handler), and datagrams dropped because they
  // were not one frame (multipart) or longer than the limit.
  std::uint64_t unauthenticated = 0;
  std::uint64_t malformed = 0;
};

class Transport {
 public:
  virtual ~Transport() = default;
  // This endpoint's own address, the one neighbours send to.
  virtual const std::string& endpoint() const = 0;
  // Queues `bytes` for the endpoint `to`. Returns false, and counts why, when they cannot be.
  virtual bool send(std::string_view to, std::span<const std::uint8_t> bytes) = 0;
  // Appends everything received since the last poll to `out`, in arrival order; returns how many.
  virtual std::size_t poll(std::vector<ReceivedBytes>& out) = 0;
  virtual TransportCounters counters() const = 0;
};

struct LoopbackOptions {
  std::size_t max_message_bytes = 65536;  // larger sends are refused (oversized)
  std::size_t max_queued = 1024;          // per endpoint; beyond it, sends are dropped

  // Throws InputError unless both are >= 1.
  void validate() const;
};

// In-process transport for tests: named endpoints that exchange bytes through FIFO queues, one
// per receiving endpoint. Deterministic (arrival order = send order) and thread-safe, so agents
// may run on threads as stand-ins for processes. An endpoint that is destroyed disappears from
// the network, as a killed process would: later sends to it are refused as unknown.
class LoopbackNetwork {
 public:
  explicit LoopbackNetwork(LoopbackOptions options = {});
  ~LoopbackNetwork();
  LoopbackNetwork(const LoopbackNetwork&) = delete;
  LoopbackNetwork& operator=(const LoopbackNetwork&) = delete;

  // Opens the endpoint `name`. Throws InputError when the name is empty or already open. The
  // transport may outlive the network object (the shared state lives until both are gone).
  std::unique_ptr<Transport> open(std::string name);

  struct Hub;  // shared state (defined in src/runtime/transport.cc)

 private:
  std::shared_ptr<Hub> hub_;
};

}  // namespace perron::runtime
