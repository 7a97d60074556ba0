// The SunSpec register map: fixed-point encodings round-trip within half a quantum, saturate at
// the type's extremes (never onto the "not implemented" value), map NaN to "not implemented"
// and back; the served map is a valid SunSpec chain whose models sit where the JSON models put
// their points; discovery rejects a missing marker, a missing model and a wrong length.
#include "perron/runtime/sunspec.hpp"

#include <gtest/gtest.h>
#include <rapidcheck.h>

#include <cmath>
#include <vector>

#include "perron/error.hpp"
#include "rapidcheck_support.hpp"

namespace perron::runtime::sunspec {
namespace {

double quantum(int sf) { return std::pow(10.0, sf); }

PERRON_RC_PROP(SunspecEncoding, Int16RoundTripWithinHalfQuantum, 901, 300, ()) {
  const int sf = *rc::gen::inRange(-4, 3);
  const double limit = 32767 * quantum(sf);
  const double x =
      *rc::gen::map(rc::gen::inRange(-1000000, 1000001), [&](int k) { return limit * k / 1e6; });
  const auto back = decode_int16(encode_int16(x, sf), sf);
  RC_ASSERT(back.has_value());
  RC_ASSERT(std::abs(*back - x) <= 0.5 * quantum(sf) * (1 + 1e-9));
}

PERRON_RC_PROP(SunspecEncoding, Int32AndUint32RoundTrip, 902, 300, ()) {
  const int sf = *rc::gen::inRange(-6, 2);
  const double x = *rc::gen::inRange(-2000000000, 2000000000) * quantum(sf) * 0.999;
  std::uint16_t r[2];
  encode_int32(x, sf, r);
  const auto back = decode_int32(r, sf);
  RC_ASSERT(back.has_value());
  RC_ASSERT(std::abs(*back - x) <= 0.5 * quantum(sf) * (1 + 1e-9) + 1e-12 * std::abs(x));
  encode_uint32(std::abs(x), sf, r);
  const auto ub = decode_uint32(r, sf);
  RC_ASSERT(ub.has_value());
  RC_ASSERT(std::abs(*ub - std::abs(x)) <= 0.5 * quantum(sf) * (1 + 1e-9) + 1e-12 * std::abs(x));
}

PERRON_RC_PROP(SunspecEncoding, Uint64RoundTripExactly, 903, 300, ()) {
  const auto v = *rc::gen::arbitrary<std::uint64_t>();
  std::uint16_t r[4];
  encode_uint64(v, r);
  RC_ASSERT(decode_uint64(r) == v);
}

TEST(SunspecEncoding, SaturatesAtTheTypeRangeNeverOnNotImplemented) {
  EXPECT_EQ(encode_int16(1e9, 0), 32767);
  EXPECT_EQ(encode_int16(-1e9, 0), static_cast<std::uint16_t>(-32767));  // 0x8001, not 0x8000
  EXPECT_EQ(*decode_int16(encode_int16(-1e9, -2), -2), -327.67);
  EXPECT_EQ(encode_uint16(1e9, 0), 65534);  // 0xFFFF is "not implemented"
  EXPECT_EQ(encode_uint16(-5.0, 0), 0);
  std::uint16_t r[2];
  encode_int32(-1e30, 0, r);
  EXPECT_EQ(*decode_int32(r, 0), -2147483647.0);
  encode_uint32(1e30, 0, r);
  EXPECT_EQ(*decode_uint32(r, 0), 4294967294.0);
  // Infinities saturate too (they are values, not "unknown").
  EXPECT_EQ(encode_int16(INFINITY, 0), 32767);
}

TEST(SunspecEncoding, NanIsNotImplementedAndBack) {
  EXPECT_EQ(encode_int16(NAN, 0), kNotImplementedInt16);
  EXPECT_EQ(encode_uint16(NAN, 0), kNotImplementedUint16);
  EXPECT_FALSE(decode_int16(0x8000, 0).has_value());
  EXPECT_FALSE(decode_uint16(0xFFFF, 0).has_value());
  std::uint16_t r[2];
  encode_int32(NAN, -3, r);
  EXPECT_EQ(r[0], 0x8000);
  EXPECT_EQ(r[1], 0x0000);
  EXPECT_FALSE(decode_int32(r, -3).has_value());
  encode_uint32(NAN, 0, r);
  EXPECT_FALSE(decode_uint32(r, 0).has_value());
  // Neighbouring raw values are ordinary numbers.
  EXPECT_EQ(*decode_int16(0x8001, 0), -32767.0);
  EXPECT_EQ(*decode_uint16(0xFFFE, 0), 65534.0);
}

TEST(SunspecEncoding, ScaleFactorsAreCheckedBothWays) {
  for (int sf = -10; sf <= 10; ++sf) EXPECT_EQ(decode_sunssf(encode_sunssf(sf)), sf);
  EXPECT_FALSE(decode_sunssf(kNotImplementedSunssf).has_value());
  EXPECT_FALSE(decode_sunssf(11).has_value());
  EXPECT_FALSE(decode_sunssf(static_cast<std::uint16_t>(-11)).has_value());
  EXPECT_THROW(encode_sunssf(11), InputError);
  EXPECT_THROW(encode_int16(1.0, -11), InputError);
}

TEST(SunspecEncoding, StringsArePackedHighByteFirstAndTruncated) {
  std::uint16_t r[3];
  encode_string("SunSpec", r);  // 7 characters into 6 bytes
  EXPECT_EQ(r[0], 0x5375);      // 'S' 'u'
  EXPECT_EQ(decode_string(r), "SunSpe");
  encode_string("ab", r);
  EXPECT_EQ(r[1], 0);
  EXPECT_EQ(decode_string(r), "ab");
}

DeviceImage sample_image() {
  DeviceImage image;
  image.measurement = {1.0123, 0.2345, -0.3456, 0.6789};
  image.set_points = {1.05, 0.2, -0.3};
  image.capacity_wh = 27777.0;
  image.step = 42;
  image.step_ack = 41;
  image.plant_time = 0.41;
  image.lock_step = true;
  return image;
}

RegisterReader reader_of(const std::vector<std::uint16_t>& map) {
  return [&map](std::uint16_t address, std::uint16_t count) {
    if (address < kBaseAddress || address + count > kBaseAddress + map.size())
      throw RunFailure("read outside the map");
    const auto first = map.begin() + (address - kBaseAddress);
    return std::vector<std::uint16_t>(first, first + count);
  };
}

TEST(SunspecMap, IsAValidChainAtTheDocumentedAddresses) {
  const MapSettings settings;
  const auto map = encode_map(sample_image(), settings);
  ASSERT_EQ(map.size(), kMapSize);
  EXPECT_EQ(map[0], 0x5375);
  EXPECT_EQ(map[1], 0x6E53);
  const Layout layout = discover(reader_of(map));
  ASSERT_EQ(layout.models.size(), 5u);
  EXPECT_EQ(layout.common, 40002);
  EXPECT_EQ(layout.measurement, 40070);
  EXPECT_EQ(layout.controls, 40225);
  EXPECT_EQ(layout.battery, 40296);
  EXPECT_EQ(layout.lockstep, 40360);
  EXPECT_EQ(kEndAddress, 40384);
  // Each model's ID register + 2 + L is the next model's ID register.
  for (std::size_t k = 0; k + 1 < layout.models.size(); ++k)
    EXPECT_EQ(layout.models[k].address + 2 + layout.models[k].length, layout.models[k + 1].address);
  EXPECT_EQ(map[kEndAddress - kBaseAddress], 0xFFFF);
  EXPECT_EQ(map[kEndAddress + 1 - kBaseAddress], 0);
  EXPECT_EQ(decode_string(std::span(map).subspan(kCommonAddress + common::kMn - kBaseAddress,
                                                 common::kMnSize)),
            "perron");
}

TEST(SunspecMap, MeasurementAndSetPointsRoundTripWithinResolution) {
  const MapSettings settings;
  const DeviceImage image = sample_image();
  const auto map = encode_map(image, settings);
  const std::span<const std::uint16_t> m(map);
  auto model = [&](std::uint16_t address, std::uint16_t length) {
    return m.subspan(address - kBaseAddress, length + 2u);
  };
  const ClientScales s = decode_scales(
      model(kMeasurementAddress, measurement::kLength), model(kControlsAddress, controls::kLength),
      model(kBatteryAddress, battery::kLength), model(kLockstepAddress, lockstep::kLength));
  EXPECT_EQ(s.voltage_base, settings.voltage_base);
  EXPECT_EQ(s.power_base, settings.power_base);
  EXPECT_TRUE(s.lock_step);
  auto reg = [&](std::uint16_t address) { return map[address - kBaseAddress]; };
  const Measurement y = decode_measurement(
      reg(kMeasurementAddress + measurement::kW), reg(kMeasurementAddress + measurement::kVar),
      reg(kMeasurementAddress + measurement::kLNV), reg(kBatteryAddress + battery::kSoC), s);
  // Half a quantum of each point, in per unit.
  EXPECT_NEAR(y.v, image.measurement.v, 0.5e-2 / settings.voltage_base + 1e-15);
  EXPECT_NEAR(y.q, image.measurement.q, 0.5 / settings.power_base + 1e-15);
  EXPECT_NEAR(y.p, image.measurement.p, 0.5 / settings.power_base + 1e-15);
  EXPECT_NEAR(y.soc, image.measurement.soc, 0.5e-4 + 1e-15);

  RawSetPoints raw{};
  std::copy_n(&map[kControlsAddress + controls::kWSet - kBaseAddress], 2, raw.wset);
  std::copy_n(&map[kControlsAddress + controls::kVarSet - kBaseAddress], 2, raw.varset);
  std::copy_n(&map[kLockstepAddress + lockstep::kVnSet - kBaseAddress], 2, raw.vnset);
  const auto sp = decode_set_points(raw, s);
  ASSERT_TRUE(sp.has_value());
  EXPECT_NEAR(sp->p, image.set_points.p, 0.5e-2 / settings.power_base + 1e-15);
  EXPECT_NEAR(sp->q, image.set_points.q, 0.5e-2 / settings.power_base + 1e-15);
  EXPECT_NEAR(sp->vn, image.set_points.vn, 0.5e-4 / settings.voltage_base + 1e-15);
  // And the client's own encoding is the inverse of its decoding.
  const auto again = decode_set_points(encode_set_points(*sp, s), s);
  EXPECT_EQ(again->p, sp->p);
  EXPECT_EQ(again->vn, sp->vn);

  std::uint16_t step[4];
  std::copy_n(&map[kLockstepAddress + lockstep::kStep - kBaseAddress], 4, step);
  EXPECT_EQ(decode_uint64(step), 42u);
  std::copy_n(&map[kLockstepAddress + lockstep::kPlantTm - kBaseAddress], 4, step);
  EXPECT_EQ(decode_uint64(step), 410000u);
}

TEST(SunspecMap, NotImplementedMeasurementIsARunFailure) {
  ClientScales s;
  EXPECT_THROW(decode_measurement(kNotImplementedInt16, 0, 0, 0, s), RunFailure);
  EXPECT_THROW(decode_measurement(0, 0, 0, kNotImplementedUint16, s), RunFailure);
  RawSetPoints raw{};
  encode_int32(NAN, 0, raw.vnset);
  EXPECT_FALSE(decode_set_points(raw, s).has_value());
}

TEST(SunspecDiscovery, NamesWhatIsWrong) {
  const auto good = encode_map(sample_image(), MapSettings{});
  auto expect_failure = [](std::vector<std::uint16_t> map, const std::string& needle) {
    try {
      discover(reader_of(map));
      ADD_FAILURE() << "no failure for " << needle;
    } catch (const RunFailure& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
    }
  };
  auto map = good;
  map[0] = 0x1234;
  expect_failure(map, "no SunSpec marker");
  map = good;
  map[kBatteryAddress - kBaseAddress] = 803;  // battery model replaced by another
  expect_failure(map,
                 "model 802 (battery) missing; the device has models [1, 701, 704, 803, 64900]");
  map = good;
  map[kControlsAddress + 1 - kBaseAddress] = 68;  // 704 one register shorter: the chain shifts
  expect_failure(map, "model 704 (DER AC controls) at 40225 has length 68, expected 69");
  map = good;
  map[kEndAddress - kBaseAddress] = 0;  // no end marker: the walk runs off the map
  expect_failure(map, "read outside the map");
}

TEST(SunspecSettings, ValidateNamesTheConstraint) {
  MapSettings s;
  s.power_base = 0.0;
  EXPECT_THROW(s.validate(), InputError);
  s = {};
  s.w_sf = 12;
  EXPECT_THROW(s.validate(), InputError);
}

}  // namespace
}  // namespace perron::runtime::sunspec
