#pragma once
// The wire format of AgentMessage: what one agent process sends its out-neighbours each period
// (issue 9), and the decoder every receiver runs on bytes it did not produce.
//
// What goes here: encoding and decoding of message bytes, nothing about who sends them where
// (a transport, runtime/transport.hpp) or what the receiver keeps (comm/mailbox.hpp). A new
// message layout is a new version here, decoded side by side with the old one.
//
// Layout, version 1: exactly kEncodedSize = 56 bytes, every field little-endian regardless of
// the host, doubles as IEEE-754 binary64 bit patterns:
//     offset  size  field
//          0     2  magic 0x50 0x4d ("PM", perron message)
//          2     1  version = 1
//          3     1  reserved, 0
//          4     4  sender, int32 two's complement, >= 0
//          8     8  sequence, uint64
//         16     8  send_time, s, finite
//         24     8  v   (V_j)
//         32     8  q   (Q_j)
//         40     8  p   (P_j)
//         48     8  ed  (Ed_j)
// The payload carries only what the law sends (control_law.hpp): no capacity, droop or kappa.
//
// The decoder reads only inside the span it is given, never throws, and classifies every input:
// checks run in the order magic, version, length, reserved/sender/send time, payload, so that
// bytes of another version are reported as such, not as a wrong length.
#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include "perron/control_law.hpp"

namespace perron::comm {

inline constexpr std::uint8_t kMagic0 = 0x50;  // 'P'
inline constexpr std::uint8_t kMagic1 = 0x4d;  // 'M'
inline constexpr std::uint8_t kCodecVersion = 1;
inline constexpr std::size_t kEncodedSize = 56;

using EncodedMessage = std::array<std::uint8_t, kEncodedSize>;

// The bytes of `message` (fields as given: a non-finite payload is encoded and will be refused
// by the decoder, so that a faulty sender cannot put a NaN into its neighbours' state).
EncodedMessage encode(const AgentMessage& message);

enum class DecodeStatus {
  kOk,
  kMalformed,         // wrong magic, reserved byte set, negative sender or non-finite send time
  kWrongVersion,      // magic right, version not kCodecVersion
  kOversized,         // longer than kEncodedSize
  kTruncated,         // shorter than kEncodedSize (or than the magic and version)
  kNonFinitePayload,  // v, q, p or ed is NaN or infinite
};

struct DecodeResult {
  DecodeStatus status = DecodeStatus::kMalformed;
  AgentMessage message;  // meaningful only when ok()
  std::string reason;    // empty when ok(); otherwise one printable line naming the value

  bool ok() const { return status == DecodeStatus::kOk; }
};

DecodeResult decode(std::span<const std::uint8_t> bytes);

// "ok", "malformed", ... (for counters and logs).
const char* to_string(DecodeStatus status);

}  // namespace perron::comm
