#include "perron/runtime/sunspec.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "perron/error.hpp"

namespace perron::runtime::sunspec {

namespace {

// 10^k for k = 0..10, exact in a double.
constexpr double kPow10[] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10};

// raw = round(value / 10^sf); dividing by 10^sf for sf > 0 and multiplying by 10^-sf for sf < 0
// keeps the only rounding in the final round().
double to_raw(double value, int sf) {
  return std::nearbyint(sf >= 0 ? value / kPow10[sf] : value * kPow10[-sf]);
}
double from_raw(double raw, int sf) { return sf >= 0 ? raw * kPow10[sf] : raw / kPow10[-sf]; }

// Saturates to [lo, hi] (the not-implemented value lies outside it for every type).
double clamp_raw(double raw, double lo, double hi) { return std::min(hi, std::max(lo, raw)); }

void put32(std::uint32_t v, std::span<std::uint16_t, 2> out) {
  out[0] = static_cast<std::uint16_t>(v >> 16);
  out[1] = static_cast<std::uint16_t>(v & 0xFFFFu);
}
std::uint32_t get32(std::span<const std::uint16_t, 2> in) {
  return (static_cast<std::uint32_t>(in[0]) << 16) | in[1];
}

template <std::size_t N>
std::span<std::uint16_t, N> at(std::span<std::uint16_t> map, std::uint16_t address) {
  return map.subspan(address - kBaseAddress).template first<N>();
}

}  // namespace

void check_scale_factor(int sf) {
  if (sf < kMinScaleFactor || sf > kMaxScaleFactor)
    throw InputError(fmt::format("scale factor must be in [{}, {}], got {}", kMinScaleFactor,
                                 kMaxScaleFactor, sf));
}

std::uint16_t encode_int16(double value, int sf) {
  check_scale_factor(sf);
  if (std::isnan(value)) return kNotImplementedInt16;
  const auto raw = static_cast<std::int16_t>(clamp_raw(to_raw(value, sf), -32767.0, 32767.0));
  return static_cast<std::uint16_t>(raw);
}
std::optional<double> decode_int16(std::uint16_t raw, int sf) {
  check_scale_factor(sf);
  if (raw == kNotImplementedInt16) return std::nullopt;
  return from_raw(static_cast<std::int16_t>(raw), sf);
}
std::uint16_t encode_uint16(double value, int sf) {
  check_scale_factor(sf);
  if (std::isnan(value)) return kNotImplementedUint16;
  return static_cast<std::uint16_t>(clamp_raw(to_raw(value, sf), 0.0, 65534.0));
}
std::optional<double> decode_uint16(std::uint16_t raw, int sf) {
  check_scale_factor(sf);
  if (raw == kNotImplementedUint16) return std::nullopt;
  return from_raw(raw, sf);
}
void encode_int32(double value, int sf, std::span<std::uint16_t, 2> out) {
  check_scale_factor(sf);
  if (std::isnan(value)) return put32(kNotImplementedInt32, out);
  const auto raw =
      static_cast<std::int32_t>(clamp_raw(to_raw(value, sf), -2147483647.0, 2147483647.0));
  put32(static_cast<std::uint32_t>(raw), out);
}
std::optional<double> decode_int32(std::span<const std::uint16_t, 2> in, int sf) {
  check_scale_factor(sf);
  const std::uint32_t v = get32(in);
  if (v == kNotImplementedInt32) return std::nullopt;
  return from_raw(static_cast<std::int32_t>(v), sf);
}
void encode_uint32(double value, int sf, std::span<std::uint16_t, 2> out) {
  check_scale_factor(sf);
  if (std::isnan(value)) return put32(kNotImplementedUint32, out);
  put32(static_cast<std::uint32_t>(clamp_raw(to_raw(value, sf), 0.0, 4294967294.0)), out);
}
std::optional<double> decode_uint32(std::span<const std::uint16_t, 2> in, int sf) {
  check_scale_factor(sf);
  const std::uint32_t v = get32(in);
  if (v == kNotImplementedUint32) return std::nullopt;
  return from_raw(v, sf);
}
void encode_uint64(std::uint64_t value, std::span<std::uint16_t, 4> out) {
  for (int k = 0; k < 4; ++k) out[k] = static_cast<std::uint16_t>(value >> (48 - 16 * k));
}
std::uint64_t decode_uint64(std::span<const std::uint16_t, 4> in) {
  std::uint64_t v = 0;
  for (int k = 0; k < 4; ++k) v = (v << 16) | in[k];
  return v;
}
std::uint16_t encode_sunssf(int sf) {
  check_scale_factor(sf);
  return static_cast<std::uint16_t>(static_cast<std::int16_t>(sf));
}
std::optional<int> decode_sunssf(std::uint16_t raw) {
  const int sf = static_cast<std::int16_t>(raw);
  if (raw == kNotImplementedSunssf || sf < kMinScaleFactor || sf > kMaxScaleFactor)
    return std::nullopt;
  return sf;
}
void encode_string(std::string_view text, std::span<std::uint16_t> out) {
  for (std::size_t r = 0; r < out.size(); ++r) {
    const auto hi = 2 * r < text.size() ? static_cast<unsigned char>(text[2 * r]) : 0u;
    const auto lo = 2 * r + 1 < text.size() ? static_cast<unsigned char>(text[2 * r + 1]) : 0u;
    out[r] = static_cast<std::uint16_t>((hi << 8) | lo);
  }
}
std::string decode_string(std::span<const std::uint16_t> in) {
  std::string s;
  for (std::uint16_t r : in) {
    for (const auto c : {static_cast<char>(r >> 8), static_cast<char>(r & 0xFF)}) {
      if (c == '\0') return s;
      s += c;
    }
  }
  return s;
}

void MapSettings::validate() const {
  require_positive(voltage_base, "voltage base");
  require_positive(power_base, "power base");
  for (int sf : {v_sf, w_sf, var_sf, soc_sf, wset_sf, varset_sf, vnset_sf, whrtg_sf})
    check_scale_factor(sf);
}

std::vector<std::uint16_t> encode_map(const DeviceImage& image, const MapSettings& s) {
  s.validate();
  std::vector<std::uint16_t> map(kMapSize, 0);
  const std::span<std::uint16_t> m(map);
  auto reg = [&](std::uint16_t address) -> std::uint16_t& { return map[address - kBaseAddress]; };
  reg(kBaseAddress) = kMarkerHigh;
  reg(kBaseAddress + 1) = kMarkerLow;
  const auto header = [&](std::uint16_t address, std::uint16_t id, std::uint16_t length) {
    reg(address) = id;
    reg(address + 1) = length;
  };

  header(kCommonAddress, common::kId, common::kLength);
  encode_string(s.manufacturer,
                m.subspan(kCommonAddress + common::kMn - kBaseAddress, common::kMnSize));
  encode_string(s.model, m.subspan(kCommonAddress + common::kMd - kBaseAddress, common::kMdSize));
  encode_string("1", m.subspan(kCommonAddress + common::kVr - kBaseAddress, common::kVrSize));
  encode_string(s.serial, m.subspan(kCommonAddress + common::kSN - kBaseAddress, common::kSNSize));
  reg(kCommonAddress + common::kDA) = 1;

  // Every point not served is "not implemented"; sunssf and int16 share 0x8000, the unsigned
  // and enum types 0xFFFF. The blocks are filled point by point for the points perron serves.
  const std::uint16_t ma = kMeasurementAddress;
  header(ma, measurement::kId, measurement::kLength);
  std::fill(m.begin() + (ma + 2 - kBaseAddress),
            m.begin() + (ma + 2 + measurement::kLength - kBaseAddress), kNotImplementedUint16);
  // int16 points: the summary (W, VA, Var, A, LLV, LNV), the temperatures (35..40) and, per
  // phase (blocks of 23 registers from 41), W, VA, Var, A, VLL, VLN.
  for (std::uint16_t off : {measurement::kW, measurement::kVA, measurement::kVar, measurement::kA,
                            measurement::kLLV, measurement::kLNV})
    reg(ma + off) = kNotImplementedInt16;
  for (std::uint16_t off = 35; off <= 40; ++off) reg(ma + off) = kNotImplementedInt16;
  for (std::uint16_t phase : {41, 64, 87})
    for (std::uint16_t off : {0, 1, 2, 4, 5, 6}) reg(ma + phase + off) = kNotImplementedInt16;
  for (std::uint16_t off = measurement::kA_SF; off <= measurement::kTmp_SF; ++off)
    reg(ma + off) = kNotImplementedSunssf;
  // MnAlrmInfo (string, 32 registers from 123): empty.
  std::fill(m.begin() + (ma + 123 - kBaseAddress), m.begin() + (ma + 155 - kBaseAddress), 0);
  reg(ma + measurement::kACType) = 1;  // single phase: the abstract plant has one V per BESS
  reg(ma + measurement::kSt) = 2;      // on
  reg(ma + measurement::kConnSt) = 2;  // connected
  reg(ma + measurement::kV_SF) = encode_sunssf(s.v_sf);
  reg(ma + measurement::kW_SF) = encode_sunssf(s.w_sf);
  reg(ma + measurement::kVar_SF) = encode_sunssf(s.var_sf);
  reg(ma + measurement::kHz_SF) = encode_sunssf(-2);  // Hz itself stays not implemented

  const std::uint16_t ca = kControlsAddress;
  header(ca, controls::kId, controls::kLength);
  std::fill(m.begin() + (ca + 2 - kBaseAddress),
            m.begin() + (ca + 2 + controls::kLength - kBaseAddress), kNotImplementedUint16);
  for (std::uint16_t off = controls::kPF_SF; off <= controls::kVarSetPct_SF; ++off)
    reg(ca + off) = kNotImplementedSunssf;
  // The int32 points (two registers each) that are not served.
  for (std::uint16_t off : {26, 28, 30, 42, 44, 46}) encode_int32(NAN, 0, at<2>(m, ca + off));
  reg(ca + controls::kWSetEna) = controls::kEnabled;
  reg(ca + controls::kWSetMod) = controls::kWSetModWatts;
  reg(ca + controls::kVarSetEna) = controls::kEnabled;
  reg(ca + controls::kVarSetMod) = controls::kVarSetModVars;
  reg(ca + controls::kWSet_SF) = encode_sunssf(s.wset_sf);
  reg(ca + controls::kVarSet_SF) = encode_sunssf(s.varset_sf);

  const std::uint16_t ba = kBatteryAddress;
  header(ba, battery::kId, battery::kLength);
  std::fill(m.begin() + (ba + 2 - kBaseAddress),
            m.begin() + (ba + 2 + battery::kLength - kBaseAddress), kNotImplementedUint16);
  for (std::uint16_t off = battery::kAHRtg_SF; off <= battery::kW_SF; ++off)
    reg(ba + off) = kNotImplementedSunssf;
  for (std::uint16_t off : {44, 47, 49}) reg(ba + off) = kNotImplementedInt16;  // A, W, ReqW
  reg(ba + battery::kLocRemCtl) = battery::kRemote;
  reg(ba + battery::kTyp) = battery::kLithiumIon;
  reg(ba + battery::kState) = battery::kStateConnected;
  reg(ba + battery::kSoC_SF) = encode_sunssf(s.soc_sf);
  reg(ba + battery::kWHRtg_SF) = encode_sunssf(s.whrtg_sf);
  reg(ba + battery::kW_SF) = encode_sunssf(s.w_sf);
  reg(ba + battery::kWHRtg) = encode_uint16(image.capacity_wh, s.whrtg_sf);

  const std::uint16_t la = kLockstepAddress;
  header(la, lockstep::kId, lockstep::kLength);
  encode_uint32(s.voltage_base, -2, at<2>(m, la + lockstep::kVBase));
  encode_uint32(s.power_base, 0, at<2>(m, la + lockstep::kSBase));
  reg(la + lockstep::kVBase_SF) = encode_sunssf(-2);
  reg(la + lockstep::kSBase_SF) = encode_sunssf(0);
  reg(la + lockstep::kVnSet_SF) = encode_sunssf(s.vnset_sf);
  reg(la + lockstep::kLockStep) = image.lock_step ? 1 : 0;
  encode_uint64(image.step_ack, at<4>(m, la + lockstep::kStepAck));

  // The set points the plant starts from (an agent that (re)starts can read them back).
  encode_int32(image.set_points.p * s.power_base, s.wset_sf, at<2>(m, ca + controls::kWSet));
  encode_int32(image.set_points.q * s.power_base, s.varset_sf, at<2>(m, ca + controls::kVarSet));
  encode_int32(image.set_points.vn * s.voltage_base, s.vnset_sf, at<2>(m, la + lockstep::kVnSet));

  header(kEndAddress, kEndModelId, 0);
  encode_dynamic(image, s, m);
  return map;
}

void encode_dynamic(const DeviceImage& image, const MapSettings& s, std::span<std::uint16_t> m) {
  auto reg = [&](std::uint16_t address) -> std::uint16_t& { return m[address - kBaseAddress]; };
  const Measurement& y = image.measurement;
  const std::uint16_t ma = kMeasurementAddress;
  reg(ma + measurement::kW) = encode_int16(y.p * s.power_base, s.w_sf);
  reg(ma + measurement::kVar) = encode_int16(y.q * s.power_base, s.var_sf);
  reg(ma + measurement::kLNV) = encode_int16(y.v * s.voltage_base, s.v_sf);
  reg(kBatteryAddress + battery::kSoC) = encode_uint16(100.0 * y.soc, s.soc_sf);
  reg(kBatteryAddress + battery::kW) = encode_int16(y.p * s.power_base, s.w_sf);
  const std::uint16_t la = kLockstepAddress;
  encode_uint64(image.step, at<4>(m, la + lockstep::kStep));
  // Plant time in whole microseconds (t >= 0 always; rounding, not truncation, so that k * h
  // reads back as the nearest microsecond).
  encode_uint64(static_cast<std::uint64_t>(std::llround(std::max(0.0, image.plant_time) * 1e6)),
                at<4>(m, la + lockstep::kPlantTm));
}

Layout discover(const RegisterReader& read) {
  const auto marker = read(kBaseAddress, 2);
  if (marker.size() != 2 || marker[0] != kMarkerHigh || marker[1] != kMarkerLow)
    throw RunFailure(fmt::format("no SunSpec marker \"SunS\" at {} (read {:#06x} {:#06x})",
                                 kBaseAddress, marker.size() > 0 ? marker[0] : 0,
                                 marker.size() > 1 ? marker[1] : 0));
  Layout layout;
  std::uint32_t address = kBaseAddress + 2;
  // A chain is at most (65536 - 40002) / 2 models of length 0; stop far earlier on junk.
  for (int k = 0; k < 256; ++k) {
    if (address + 2 > 0x10000u)
      throw RunFailure(
          fmt::format("SunSpec model chain runs past register 65535 (at {})", address));
    const auto h = read(static_cast<std::uint16_t>(address), 2);
    if (h.size() != 2)
      throw RunFailure(fmt::format("short read of the model header at {}", address));
    if (h[0] == kEndModelId) break;
    layout.models.push_back({h[0], h[1], static_cast<std::uint16_t>(address)});
    address += 2u + h[1];
    if (k == 255) throw RunFailure("SunSpec model chain has no end marker within 256 models");
  }
  std::string found;
  for (const auto& m : layout.models) found += (found.empty() ? "" : ", ") + std::to_string(m.id);
  const auto need = [&](std::uint16_t id, std::uint16_t length, const char* name) {
    const ModelHeader* hit = nullptr;
    for (const auto& m : layout.models) {
      if (m.id != id) continue;
      if (hit) throw RunFailure(fmt::format("SunSpec model {} ({}) appears twice", id, name));
      hit = &m;
    }
    if (!hit)
      throw RunFailure(fmt::format("SunSpec model {} ({}) missing; the device has models [{}]", id,
                                   name, found));
    if (hit->length != length)
      throw RunFailure(fmt::format("SunSpec model {} ({}) at {} has length {}, expected {}", id,
                                   name, hit->address, hit->length, length));
    return hit->address;
  };
  layout.common = need(common::kId, common::kLength, "common");
  layout.measurement = need(measurement::kId, measurement::kLength, "DER AC measurement");
  layout.controls = need(controls::kId, controls::kLength, "DER AC controls");
  layout.battery = need(battery::kId, battery::kLength, "battery");
  layout.lockstep = need(lockstep::kId, lockstep::kLength, "perron lock-step vendor model");
  return layout;
}

namespace {

int required_sf(std::uint16_t raw, const char* name) {
  const auto sf = decode_sunssf(raw);
  if (!sf) throw RunFailure(fmt::format("scale factor {} is not implemented ({:#06x})", name, raw));
  return *sf;
}

}  // namespace

ClientScales decode_scales(std::span<const std::uint16_t> mm, std::span<const std::uint16_t> cm,
                           std::span<const std::uint16_t> bm, std::span<const std::uint16_t> lm) {
  if (mm.size() < 2u + measurement::kLength || cm.size() < 2u + controls::kLength ||
      bm.size() < 2u + battery::kLength || lm.size() < 2u + lockstep::kLength)
    throw RunFailure("short read of a SunSpec model");
  ClientScales s;
  s.w_sf = required_sf(mm[measurement::kW_SF], "701 W_SF");
  s.var_sf = required_sf(mm[measurement::kVar_SF], "701 Var_SF");
  s.v_sf = required_sf(mm[measurement::kV_SF], "701 V_SF");
  s.wset_sf = required_sf(cm[controls::kWSet_SF], "704 WSet_SF");
  s.varset_sf = required_sf(cm[controls::kVarSet_SF], "704 VarSet_SF");
  s.soc_sf = required_sf(bm[battery::kSoC_SF], "802 SoC_SF");
  s.vnset_sf = required_sf(lm[lockstep::kVnSet_SF], "64900 VnSet_SF");
  const auto vb = decode_uint32(lm.subspan(lockstep::kVBase).first<2>(),
                                required_sf(lm[lockstep::kVBase_SF], "64900 VBase_SF"));
  const auto sb = decode_uint32(lm.subspan(lockstep::kSBase).first<2>(),
                                required_sf(lm[lockstep::kSBase_SF], "64900 SBase_SF"));
  if (!vb || !(*vb > 0.0)) throw RunFailure("vendor model 64900: VBase not implemented or 0");
  if (!sb || !(*sb > 0.0)) throw RunFailure("vendor model 64900: SBase not implemented or 0");
  s.voltage_base = *vb;
  s.power_base = *sb;
  s.lock_step = lm[lockstep::kLockStep] == 1;
  return s;
}

Measurement decode_measurement(std::uint16_t w, std::uint16_t var, std::uint16_t lnv,
                               std::uint16_t soc, const ClientScales& s) {
  const auto p = decode_int16(w, s.w_sf);
  const auto q = decode_int16(var, s.var_sf);
  const auto v = decode_int16(lnv, s.v_sf);
  const auto e = decode_uint16(soc, s.soc_sf);
  if (!p || !q || !v || !e)
    throw RunFailure(fmt::format("device reports a measurement as not implemented ({}{}{}{})",
                                 p ? "" : "701 W ", q ? "" : "701 Var ", v ? "" : "701 LNV ",
                                 e ? "" : "802 SoC"));
  return {*v / s.voltage_base, *q / s.power_base, *p / s.power_base, *e / 100.0};
}

RawSetPoints encode_set_points(const SetPoints& sp, const ClientScales& s) {
  RawSetPoints raw{};
  encode_int32(sp.p * s.power_base, s.wset_sf, raw.wset);
  encode_int32(sp.q * s.power_base, s.varset_sf, raw.varset);
  encode_int32(sp.vn * s.voltage_base, s.vnset_sf, raw.vnset);
  return raw;
}

std::optional<SetPoints> decode_set_points(const RawSetPoints& raw, const ClientScales& s) {
  const auto p = decode_int32(raw.wset, s.wset_sf);
  const auto q = decode_int32(raw.varset, s.varset_sf);
  const auto vn = decode_int32(raw.vnset, s.vnset_sf);
  if (!p || !q || !vn) return std::nullopt;
  return SetPoints{*vn / s.voltage_base, *q / s.power_base, *p / s.power_base};
}

}  // namespace perron::runtime::sunspec
