#pragma once
// The designer's messages, beside the agents' (comm/codec.hpp, magic "PM"): one codec per
// message type, each versioned by its own magic and version byte, every field little-endian,
// doubles as IEEE-754 binary64. A receiver dispatches on the first two bytes.
//
// Row message, designer -> agent i ("PW", version 1): only receiver i's own rows.
//     offset size field
//          0    2 magic 0x50 0x57 ("PW")
//          2    1 version = 1
//          3    1 reserved, 0
//          4    4 receiver, int32 >= 0
//          8    8 revision, uint64: the designer's design number (newer replaces older)
//         16    4 count, uint32 <= kMaxRowEntries
//         20    4 reserved, 0
//   24 + 32 k     per entry k (senders strictly ascending, != receiver):
//                 sender int32 >= 0, incarnation uint32 (of the sender, see below),
//                 voltage, reactive, power: the scaled weights w/l of weight_row.hpp (finite >= 0)
// Announcement, agent -> designer ("PA", version 1), exactly 32 bytes:
//          0    2 magic 0x50 0x41 ("PA")
//          2    1 version = 1
//          3    1 kind: 1 = alive (join or stay), 2 = leaving
//          4    4 agent, int32 >= 0
//          8    4 incarnation, uint32: drawn at the agent's start; a new value means it restarted
//         12    4 reserved, 0
//         16    8 sequence, uint64, per incarnation
//         24    8 send_time, s, finite
// An announcement carries no parameter of the agent: the designer knows the targets from the
// fleet file. The incarnation lets a receiver forget a restarted sender's old sequence
// (Mailbox::forget), as mailbox.hpp prescribes.
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "perron/comm/weight_row.hpp"

namespace perron::runtime {

inline constexpr std::uint32_t kMaxRowEntries = 1024;
inline constexpr std::size_t kRowHeaderSize = 24, kRowEntrySize = 32, kAnnouncementSize = 32;

enum class MessageKind { kAgent, kRow, kAnnouncement, kUnknown };
// By the first two bytes ("PM", "PW", "PA").
MessageKind message_kind(std::span<const std::uint8_t> bytes);

struct RowMessage {
  comm::WeightRow row;
  std::uint64_t revision = 0;
  std::vector<std::uint32_t> incarnations;  // aligned with row.entries
};

struct Announcement {
  enum Kind : std::uint8_t { kAlive = 1, kLeaving = 2 };
  Kind kind = kAlive;
  NodeIndex agent = -1;
  std::uint32_t incarnation = 0;
  std::uint64_t sequence = 0;
  double send_time = 0.0;
};

std::vector<std::uint8_t> encode_row(const RowMessage& message);
std::vector<std::uint8_t> encode_announcement(const Announcement& a);

// Never throw, read only inside the span; nullopt with `why` set (one printable line) when the
// bytes are not a valid message of that type and version.
std::optional<RowMessage> decode_row(std::span<const std::uint8_t> bytes,
                                     std::string* why = nullptr);
std::optional<Announcement> decode_announcement(std::span<const std::uint8_t> bytes,
                                                std::string* why = nullptr);

}  // namespace perron::runtime
