#include "perron/comm/codec.hpp"

#include <fmt/format.h>

#include <bit>
#include <cmath>

namespace perron::comm {
namespace {

// Little-endian by shifts, so the layout is the same on any host.
void put_u64(std::uint8_t* out, std::uint64_t x) {
  for (int b = 0; b < 8; ++b) out[b] = static_cast<std::uint8_t>(x >> (8 * b));
}
void put_u32(std::uint8_t* out, std::uint32_t x) {
  for (int b = 0; b < 4; ++b) out[b] = static_cast<std::uint8_t>(x >> (8 * b));
}
std::uint64_t get_u64(const std::uint8_t* in) {
  std::uint64_t x = 0;
  for (int b = 0; b < 8; ++b) x |= static_cast<std::uint64_t>(in[b]) << (8 * b);
  return x;
}
std::uint32_t get_u32(const std::uint8_t* in) {
  std::uint32_t x = 0;
  for (int b = 0; b < 4; ++b) x |= static_cast<std::uint32_t>(in[b]) << (8 * b);
  return x;
}
double get_f64(const std::uint8_t* in) { return std::bit_cast<double>(get_u64(in)); }

DecodeResult failure(DecodeStatus status, std::string reason) {
  DecodeResult r;
  r.status = status;
  r.reason = std::move(reason);
  return r;
}

}  // namespace

EncodedMessage encode(const AgentMessage& message) {
  EncodedMessage out{};
  out[0] = kMagic0;
  out[1] = kMagic1;
  out[2] = kCodecVersion;
  out[3] = 0;
  put_u32(&out[4], static_cast<std::uint32_t>(message.stamp.sender));
  put_u64(&out[8], message.stamp.sequence);
  put_u64(&out[16], std::bit_cast<std::uint64_t>(message.stamp.send_time));
  put_u64(&out[24], std::bit_cast<std::uint64_t>(message.v));
  put_u64(&out[32], std::bit_cast<std::uint64_t>(message.q));
  put_u64(&out[40], std::bit_cast<std::uint64_t>(message.p));
  put_u64(&out[48], std::bit_cast<std::uint64_t>(message.ed));
  return out;
}

DecodeResult decode(std::span<const std::uint8_t> bytes) {
  const std::size_t n = bytes.size();
  // Magic: compare what is there; a prefix of the magic is a truncated message.
  const std::uint8_t magic[2] = {kMagic0, kMagic1};
  for (std::size_t b = 0; b < 2 && b < n; ++b) {
    if (bytes[b] != magic[b]) {
      return failure(
          DecodeStatus::kMalformed,
          fmt::format("bad magic byte {} = 0x{:02x} (expected 0x{:02x})", b, bytes[b], magic[b]));
    }
  }
  if (n < 3) {
    return failure(DecodeStatus::kTruncated,
                   fmt::format("{} bytes, too short for magic and version", n));
  }
  if (bytes[2] != kCodecVersion) {
    return failure(DecodeStatus::kWrongVersion,
                   fmt::format("version {} (this decoder reads {})", bytes[2], kCodecVersion));
  }
  if (n < kEncodedSize) {
    return failure(DecodeStatus::kTruncated, fmt::format("{} bytes, version {} messages have {}", n,
                                                         kCodecVersion, kEncodedSize));
  }
  if (n > kEncodedSize) {
    return failure(DecodeStatus::kOversized, fmt::format("{} bytes, version {} messages have {}", n,
                                                         kCodecVersion, kEncodedSize));
  }
  const std::uint8_t* p = bytes.data();
  if (p[3] != 0) {
    return failure(DecodeStatus::kMalformed,
                   fmt::format("reserved byte 3 = 0x{:02x}, must be 0", p[3]));
  }
  DecodeResult r;
  AgentMessage& m = r.message;
  m.stamp.sender = static_cast<NodeIndex>(get_u32(p + 4));  // two's complement (C++20)
  m.stamp.sequence = get_u64(p + 8);
  m.stamp.send_time = get_f64(p + 16);
  m.v = get_f64(p + 24);
  m.q = get_f64(p + 32);
  m.p = get_f64(p + 40);
  m.ed = get_f64(p + 48);
  if (m.stamp.sender < 0) {
    return failure(DecodeStatus::kMalformed, fmt::format("sender {} < 0", m.stamp.sender));
  }
  if (!std::isfinite(m.stamp.send_time)) {
    return failure(DecodeStatus::kMalformed,
                   fmt::format("send time {} is not finite", m.stamp.send_time));
  }
  const double payload[] = {m.v, m.q, m.p, m.ed};
  const char* names[] = {"v", "q", "p", "ed"};
  for (int k = 0; k < 4; ++k) {
    if (!std::isfinite(payload[k])) {
      return failure(DecodeStatus::kNonFinitePayload,
                     fmt::format("payload {} = {} is not finite", names[k], payload[k]));
    }
  }
  r.status = DecodeStatus::kOk;
  return r;
}

const char* to_string(DecodeStatus status) {
  switch (status) {
    case DecodeStatus::kOk:
      return "ok";
    case DecodeStatus::kMalformed:
      return "malformed";
    case DecodeStatus::kWrongVersion:
      return "wrong version";
    case DecodeStatus::kOversized:
      return "oversized";
    case DecodeStatus::kTruncated:
      return "truncated";
    case DecodeStatus::kNonFinitePayload:
      return "non-finite payload";
  }
  return "unknown";
}

}  // namespace perron::comm
