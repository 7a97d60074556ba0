#include "perron/runtime/wire.hpp"

#include <bit>
#include <cmath>
#include <cstring>

namespace perron::runtime {

namespace {

template <class T>
void put(std::vector<std::uint8_t>& out, T value) {
  static_assert(std::is_trivially_copyable_v<T>);
  std::uint64_t bits = 0;
  if constexpr (std::is_same_v<T, double>)
    bits = std::bit_cast<std::uint64_t>(value);
  else
    bits = static_cast<std::uint64_t>(value);
  for (std::size_t k = 0; k < sizeof(T); ++k)
    out.push_back(static_cast<std::uint8_t>(bits >> (8 * k)));
}

std::uint64_t get_bits(std::span<const std::uint8_t> b, std::size_t at, std::size_t size) {
  std::uint64_t v = 0;
  for (std::size_t k = 0; k < size; ++k) v |= std::uint64_t{b[at + k]} << (8 * k);
  return v;
}
std::uint32_t get_u32(std::span<const std::uint8_t> b, std::size_t at) {
  return static_cast<std::uint32_t>(get_bits(b, at, 4));
}
std::int32_t get_i32(std::span<const std::uint8_t> b, std::size_t at) {
  return static_cast<std::int32_t>(get_u32(b, at));
}
double get_f64(std::span<const std::uint8_t> b, std::size_t at) {
  return std::bit_cast<double>(get_bits(b, at, 8));
}

bool refuse(std::string* why, std::string text) {
  if (why) *why = std::move(text);
  return false;
}

}  // namespace

MessageKind message_kind(std::span<const std::uint8_t> b) {
  if (b.size() < 2 || b[0] != 0x50) return MessageKind::kUnknown;
  switch (b[1]) {
    case 0x4d:
      return MessageKind::kAgent;
    case 0x57:
      return MessageKind::kRow;
    case 0x41:
      return MessageKind::kAnnouncement;
    default:
      return MessageKind::kUnknown;
  }
}

std::vector<std::uint8_t> encode_row(const RowMessage& m) {
  std::vector<std::uint8_t> out = {0x50, 0x57, 1, 0};
  out.reserve(kRowHeaderSize + kRowEntrySize * m.row.entries.size());
  put<std::int32_t>(out, static_cast<std::int32_t>(m.row.receiver));
  put<std::uint64_t>(out, m.revision);
  put<std::uint32_t>(out, static_cast<std::uint32_t>(m.row.entries.size()));
  put<std::uint32_t>(out, 0);
  for (std::size_t k = 0; k < m.row.entries.size(); ++k) {
    const comm::SenderWeight& w = m.row.entries[k];
    put<std::int32_t>(out, static_cast<std::int32_t>(w.sender));
    put<std::uint32_t>(out, k < m.incarnations.size() ? m.incarnations[k] : 0);
    put<double>(out, w.voltage);
    put<double>(out, w.reactive);
    put<double>(out, w.power);
  }
  return out;
}

std::optional<RowMessage> decode_row(std::span<const std::uint8_t> b, std::string* why) {
  if (message_kind(b) != MessageKind::kRow) return refuse(why, "not a row message"), std::nullopt;
  if (b.size() < kRowHeaderSize) return refuse(why, "row message truncated"), std::nullopt;
  if (b[2] != 1) return refuse(why, "row message version " + std::to_string(b[2])), std::nullopt;
  if (b[3] != 0 || get_u32(b, 20) != 0)
    return refuse(why, "row message reserved bytes set"), std::nullopt;
  const std::uint32_t count = get_u32(b, 16);
  if (count > kMaxRowEntries)
    return refuse(why, "row message has " + std::to_string(count) + " entries"), std::nullopt;
  if (b.size() != kRowHeaderSize + kRowEntrySize * std::size_t{count})
    return refuse(why, "row message length " + std::to_string(b.size()) + " for " +
                           std::to_string(count) + " entries"),
           std::nullopt;
  RowMessage m;
  m.row.receiver = get_i32(b, 4);
  m.revision = get_bits(b, 8, 8);
  if (m.row.receiver < 0) return refuse(why, "row message receiver < 0"), std::nullopt;
  for (std::uint32_t k = 0; k < count; ++k) {
    const std::size_t at = kRowHeaderSize + kRowEntrySize * k;
    comm::SenderWeight w{get_i32(b, at), get_f64(b, at + 8), get_f64(b, at + 16),
                         get_f64(b, at + 24)};
    const bool order = m.row.entries.empty() || w.sender > m.row.entries.back().sender;
    if (w.sender < 0 || w.sender == m.row.receiver || !order)
      return refuse(why,
                    "row entry " + std::to_string(k) + ": bad sender " + std::to_string(w.sender)),
             std::nullopt;
    for (double x : {w.voltage, w.reactive, w.power})
      if (!(std::isfinite(x) && x >= 0))
        return refuse(why, "row entry " + std::to_string(k) + ": weight not finite >= 0"),
               std::nullopt;
    m.row.entries.push_back(w);
    m.incarnations.push_back(get_u32(b, at + 4));
  }
  return m;
}

std::vector<std::uint8_t> encode_announcement(const Announcement& a) {
  std::vector<std::uint8_t> out = {0x50, 0x41, 1, static_cast<std::uint8_t>(a.kind)};
  put<std::int32_t>(out, static_cast<std::int32_t>(a.agent));
  put<std::uint32_t>(out, a.incarnation);
  put<std::uint32_t>(out, 0);
  put<std::uint64_t>(out, a.sequence);
  put<double>(out, a.send_time);
  return out;
}

std::optional<Announcement> decode_announcement(std::span<const std::uint8_t> b, std::string* why) {
  if (message_kind(b) != MessageKind::kAnnouncement)
    return refuse(why, "not an announcement"), std::nullopt;
  if (b.size() != kAnnouncementSize)
    return refuse(why, "announcement length " + std::to_string(b.size())), std::nullopt;
  if (b[2] != 1) return refuse(why, "announcement version " + std::to_string(b[2])), std::nullopt;
  if ((b[3] != Announcement::kAlive && b[3] != Announcement::kLeaving) || get_u32(b, 12) != 0)
    return refuse(why, "announcement kind or reserved bytes invalid"), std::nullopt;
  Announcement a;
  a.kind = static_cast<Announcement::Kind>(b[3]);
  a.agent = get_i32(b, 4);
  a.incarnation = get_u32(b, 8);
  a.sequence = get_bits(b, 16, 8);
  a.send_time = get_f64(b, 24);
  if (a.agent < 0 || !std::isfinite(a.send_time))
    return refuse(why, "announcement agent < 0 or send time not finite"), std::nullopt;
  return a;
}

}  // namespace perron::runtime
