// The message codec: decode(encode(m)) == m bit for bit for every message the law can send, the
// bytes follow the documented little-endian layout, and no input of any length or content
// crashes the decoder or reads outside its span (ASan/UBSan run this in CI).
#include "perron/comm/codec.hpp"

#include <gtest/gtest.h>
#include <rapidcheck.h>

#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <vector>

#include "rapidcheck_support.hpp"

namespace perron::comm {
namespace {

// Any finite double, by bit pattern (subnormals, -0.0 and extremes included).
rc::Gen<double> finite_double() {
  return rc::gen::suchThat(
      rc::gen::map(rc::gen::arbitrary<std::uint64_t>(),
                   [](std::uint64_t bits) { return std::bit_cast<double>(bits); }),
      [](double x) { return std::isfinite(x); });
}

AgentMessage make(NodeIndex sender, std::uint64_t seq, double t, double v, double q, double p,
                  double ed) {
  AgentMessage m{v, q, p, ed};
  m.stamp = {sender, seq, t};
  return m;
}

rc::Gen<AgentMessage> valid_message() {
  return rc::gen::apply(make, rc::gen::inRange<NodeIndex>(0, std::numeric_limits<NodeIndex>::max()),
                        rc::gen::arbitrary<std::uint64_t>(), finite_double(), finite_double(),
                        finite_double(), finite_double(), finite_double());
}

bool same_bits(double a, double b) {
  return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b);
}

bool same_message(const AgentMessage& a, const AgentMessage& b) {
  return a.stamp.sender == b.stamp.sender && a.stamp.sequence == b.stamp.sequence &&
         same_bits(a.stamp.send_time, b.stamp.send_time) && same_bits(a.v, b.v) &&
         same_bits(a.q, b.q) && same_bits(a.p, b.p) && same_bits(a.ed, b.ed);
}

// Decodes a copy of `bytes` in a buffer of exactly that size, so that ASan flags any read past
// the end (a std::vector may have spare capacity after its last element).
DecodeResult decode_exact(const std::vector<std::uint8_t>& bytes) {
  const auto buffer = std::make_unique<std::uint8_t[]>(bytes.size() + (bytes.empty() ? 1 : 0));
  if (!bytes.empty()) std::memcpy(buffer.get(), bytes.data(), bytes.size());
  return decode(std::span<const std::uint8_t>(buffer.get(), bytes.size()));
}

// What every decode result must satisfy: ok iff the reason is empty, reasons are printable one
// line, and an ok message is valid (sender >= 0, finite fields) and re-encodes to the input.
void check_result(const std::vector<std::uint8_t>& bytes, const DecodeResult& r) {
  RC_ASSERT(r.ok() == r.reason.empty());
  for (char c : r.reason) RC_ASSERT(static_cast<unsigned char>(c) >= 0x20 && c != 0x7f);
  if (r.ok()) {
    RC_ASSERT(bytes.size() == kEncodedSize);
    RC_ASSERT(r.message.stamp.sender >= 0);
    RC_ASSERT(std::isfinite(r.message.stamp.send_time) && std::isfinite(r.message.v) &&
              std::isfinite(r.message.q) && std::isfinite(r.message.p) &&
              std::isfinite(r.message.ed));
    const EncodedMessage again = encode(r.message);
    RC_ASSERT(std::equal(again.begin(), again.end(), bytes.begin()));
  }
}

PERRON_RC_PROP(Codec, RoundTripIsBitExact, 0x636f6465631ULL, 500, ()) {
  const AgentMessage m = *valid_message();
  const EncodedMessage bytes = encode(m);
  const DecodeResult r = decode(bytes);
  RC_ASSERT(r.ok());
  RC_ASSERT(r.reason.empty());
  RC_ASSERT(same_message(m, r.message));
}

PERRON_RC_PROP(Codec, RandomBytesNeverCrashAndAreClassified, 0x66757a7a31ULL, 2000, ()) {
  // Lengths around the message size and well beyond it; contents arbitrary, sometimes with a
  // correct header so that the later checks are reached too.
  auto bytes = *rc::gen::container<std::vector<std::uint8_t>>(
      *rc::gen::inRange<std::size_t>(0, 3 * kEncodedSize), rc::gen::arbitrary<std::uint8_t>());
  if (*rc::gen::arbitrary<bool>()) {
    if (bytes.size() > 0) bytes[0] = kMagic0;
    if (bytes.size() > 1) bytes[1] = kMagic1;
    if (bytes.size() > 2 && *rc::gen::arbitrary<bool>()) bytes[2] = kCodecVersion;
  }
  check_result(bytes, decode_exact(bytes));
}

PERRON_RC_PROP(Codec, MutatedEncodingsNeverCrashAndAreClassified, 0x6d75746174ULL, 2000, ()) {
  const EncodedMessage valid = encode(*valid_message());
  std::vector<std::uint8_t> bytes(valid.begin(), valid.end());
  const int mutations = *rc::gen::inRange(1, 6);
  for (int k = 0; k < mutations; ++k) {
    switch (*rc::gen::inRange(0, 5)) {
      case 0:  // flip one bit
        if (!bytes.empty()) {
          const auto at = *rc::gen::inRange<std::size_t>(0, bytes.size());
          bytes[at] ^= static_cast<std::uint8_t>(1u << *rc::gen::inRange(0, 8));
        }
        break;
      case 1:  // truncate
        bytes.resize(*rc::gen::inRange<std::size_t>(0, bytes.size() + 1));
        break;
      case 2:  // append
        bytes.push_back(*rc::gen::arbitrary<std::uint8_t>());
        break;
      case 3:  // a special double (NaN, infinities, extremes, -0) over a time or payload field
        if (bytes.size() >= 24) {
          const double special[] = {
              std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
              -std::numeric_limits<double>::infinity(), std::numeric_limits<double>::denorm_min(),
              std::numeric_limits<double>::max(),       -0.0};
          const double x = special[*rc::gen::inRange(0, 6)];
          const auto field = *rc::gen::inRange<std::size_t>(0, (bytes.size() - 16) / 8);
          const auto bits = std::bit_cast<std::uint64_t>(x);
          for (int b = 0; b < 8; ++b)
            bytes[16 + 8 * field + b] = static_cast<std::uint8_t>(bits >> (8 * b));
        }
        break;
      default:  // overwrite one byte
        if (!bytes.empty())
          bytes[*rc::gen::inRange<std::size_t>(0, bytes.size())] =
              *rc::gen::arbitrary<std::uint8_t>();
        break;
    }
  }
  const DecodeResult r = decode_exact(bytes);
  check_result(bytes, r);
  // A length change is always caught, whatever else was mutated (the header permitting).
  if (bytes.size() != kEncodedSize) RC_ASSERT(!r.ok());
}

TEST(Codec, LayoutIsTheDocumentedLittleEndianOne) {
  const AgentMessage m = make(0x01020304, 0x1112131415161718ULL, 0.5, 1.0, -2.0, 3.25, -0.0);
  const EncodedMessage b = encode(m);
  EXPECT_EQ(b[0], 0x50);
  EXPECT_EQ(b[1], 0x4d);
  EXPECT_EQ(b[2], 1);
  EXPECT_EQ(b[3], 0);
  const std::uint8_t sender[] = {0x04, 0x03, 0x02, 0x01};
  for (int k = 0; k < 4; ++k) EXPECT_EQ(b[4 + k], sender[k]) << k;
  for (int k = 0; k < 8; ++k) EXPECT_EQ(b[8 + k], 0x18 - k) << k;
  // Doubles: each 8-byte field, read least significant byte first, is the value's bit pattern.
  const double fields[] = {0.5, 1.0, -2.0, 3.25, -0.0};
  for (int f = 0; f < 5; ++f) {
    std::uint64_t bits = 0;
    for (int k = 0; k < 8; ++k) bits |= static_cast<std::uint64_t>(b[16 + 8 * f + k]) << (8 * k);
    EXPECT_EQ(bits, std::bit_cast<std::uint64_t>(fields[f])) << "field " << f;
  }
}

TEST(Codec, EachFailureHasItsStatusAndNamesTheValue) {
  const EncodedMessage valid = encode(make(7, 42, 1.0, 1.0, 0.1, 0.2, 0.3));
  auto with = [&](std::size_t at, std::uint8_t value) {
    std::vector<std::uint8_t> b(valid.begin(), valid.end());
    b[at] = value;
    return b;
  };
  auto with_double = [&](std::size_t at, double x) {
    std::vector<std::uint8_t> b(valid.begin(), valid.end());
    const auto bits = std::bit_cast<std::uint64_t>(x);
    for (int k = 0; k < 8; ++k) b[at + k] = static_cast<std::uint8_t>(bits >> (8 * k));
    return b;
  };
  struct Case {
    std::vector<std::uint8_t> bytes;
    DecodeStatus status;
    const char* says;
  };
  std::vector<std::uint8_t> longer(valid.begin(), valid.end());
  longer.push_back(0);
  const Case cases[] = {
      {{}, DecodeStatus::kTruncated, "0 bytes"},
      {{0x50}, DecodeStatus::kTruncated, "1 bytes"},
      {{0x50, 0x4d, 1}, DecodeStatus::kTruncated, "3 bytes"},
      {std::vector<std::uint8_t>(valid.begin(), valid.end() - 1), DecodeStatus::kTruncated, "55"},
      {longer, DecodeStatus::kOversized, "57 bytes"},
      {{0x51}, DecodeStatus::kMalformed, "0x51"},
      {with(1, 0x00), DecodeStatus::kMalformed, "magic byte 1"},
      {with(2, 2), DecodeStatus::kWrongVersion, "version 2"},
      {with(3, 9), DecodeStatus::kMalformed, "reserved"},
      {with(7, 0x80), DecodeStatus::kMalformed, "sender -2147483641"},
      {with_double(16, std::numeric_limits<double>::infinity()), DecodeStatus::kMalformed,
       "send time inf"},
      {with_double(24, std::nan("")), DecodeStatus::kNonFinitePayload, "v = nan"},
      {with_double(48, -std::numeric_limits<double>::infinity()), DecodeStatus::kNonFinitePayload,
       "ed = -inf"},
  };
  for (const Case& c : cases) {
    const DecodeResult r = decode_exact(c.bytes);
    EXPECT_EQ(r.status, c.status) << c.says << ": " << r.reason;
    EXPECT_NE(r.reason.find(c.says), std::string::npos) << r.reason;
  }
  // A version 2 message longer than version 1's is reported as the other version, not as size.
  std::vector<std::uint8_t> v2 = with(2, 2);
  v2.resize(200, 0);
  EXPECT_EQ(decode_exact(v2).status, DecodeStatus::kWrongVersion);
}

}  // namespace
}  // namespace perron::comm
