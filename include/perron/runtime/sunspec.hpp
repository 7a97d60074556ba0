#pragma once
// The SunSpec Modbus register map of one BESS: what `perron plant` serves and what the Modbus
// device client (modbus_device.hpp) reads and writes. Pure data and pure functions: no sockets.
//
// Layout (holding registers, 0-based protocol addresses; offsets from each model's ID register
// as defined by the SunSpec information model JSON of github.com/sunspec/models):
//
//   40000  "SunS" marker (0x5375 0x6E53)
//   40002  model 1    common                 L = 66    Mn, Md, Vr, SN
//   40070  model 701  DER AC measurement     L = 153   W, Var, LNV, Hz (+ W_SF, Var_SF, V_SF,
//   Hz_SF) 40225  model 704  DER AC controls        L = 69    WSet, VarSet (+ WSet_SF, VarSet_SF)
//   40296  model 802  battery base           L = 62    SoC, WHRtg, W (+ SoC_SF, WHRtg_SF, W_SF)
//   40360  model 64900 perron lock-step      L = 22    vendor model (IDs 64000-65535 are the
//                                                      vendors'): VnSet, StepAck, Step, PlantTm,
//                                                      VBase, SBase, LockStep
//   40384  end marker (ID 0xFFFF, L 0)
//
// A client never relies on these absolute addresses: it walks the chain from 40000 (each model
// is ID, L, then L registers) and finds each model by its ID.
//
// Units. The plant works in per unit; the registers hold physical SunSpec units with
//   V [V] = v [pu] * VBase,   W [W] = p [pu] * SBase,   Var [var] = q [pu] * SBase,
//   SoC [%] = 100 E,          WHRtg [Wh] = SBase T / (KP 3600)   (dE/dt = -KP P / T)
// where VBase and SBase are published in the vendor model. Fixed-point encoding: a register
// holds an integer r and the value is r * 10^sf, sf the point's scale factor (type sunssf,
// -10..10). Values beyond a type's range saturate to its extreme; NaN (or a point the device
// does not implement) is the type's "not implemented" value (int16 0x8000, uint16 0xFFFF,
// int32 0x80000000, uint32 0xFFFFFFFF, uint64 0xFFFF...FFFF, sunssf 0x8000).
//
// Lock-step: the plant publishes Step (uint64) and the plant time PlantTm (uint64, us); an
// agent writes its set points (704 WSet, VarSet, then the vendor VnSet and StepAck in one
// request, StepAck last, so that an acknowledgement always follows the set points it commits).
// The voltage set point (the droop's no-load voltage Vn) has no field in 704, hence the vendor
// model. In real time the plant publishes Step = 0 and ignores StepAck.
//
// Modbus has no authentication: this map belongs on the device's local segment.
#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "perron/plant.hpp"

namespace perron::runtime::sunspec {

inline constexpr std::uint16_t kBaseAddress = 40000;
inline constexpr std::uint16_t kMarkerHigh = 0x5375;  // "Su"
inline constexpr std::uint16_t kMarkerLow = 0x6E53;   // "nS"
inline constexpr std::uint16_t kEndModelId = 0xFFFF;

inline constexpr std::uint16_t kNotImplementedInt16 = 0x8000;
inline constexpr std::uint16_t kNotImplementedUint16 = 0xFFFF;
inline constexpr std::uint32_t kNotImplementedInt32 = 0x80000000u;
inline constexpr std::uint32_t kNotImplementedUint32 = 0xFFFFFFFFu;
inline constexpr std::uint64_t kNotImplementedUint64 = 0xFFFFFFFFFFFFFFFFull;
inline constexpr std::uint16_t kNotImplementedSunssf = 0x8000;
inline constexpr int kMinScaleFactor = -10, kMaxScaleFactor = 10;

// Point offsets from a model's ID register (ID at 0, L at 1), from the models' JSON.
namespace common {  // model 1
inline constexpr std::uint16_t kId = 1, kLength = 66;
inline constexpr std::uint16_t kMn = 2, kMd = 18, kOpt = 34, kVr = 42, kSN = 50, kDA = 66;
inline constexpr std::uint16_t kMnSize = 16, kMdSize = 16, kOptSize = 8, kVrSize = 8, kSNSize = 16;
}  // namespace common
namespace measurement {  // model 701, DER AC measurement
inline constexpr std::uint16_t kId = 701, kLength = 153;
inline constexpr std::uint16_t kACType = 2, kSt = 3, kInvSt = 4, kConnSt = 5;
inline constexpr std::uint16_t kW = 10, kVA = 11, kVar = 12, kPF = 13, kA = 14, kLLV = 15,
                               kLNV = 16, kHz = 17;  // Hz: uint32
inline constexpr std::uint16_t kA_SF = 113, kV_SF = 114, kHz_SF = 115, kW_SF = 116, kPF_SF = 117,
                               kVA_SF = 118, kVar_SF = 119, kTotWh_SF = 120, kTotVarh_SF = 121,
                               kTmp_SF = 122;
}  // namespace measurement
namespace controls {  // model 704, DER AC controls
inline constexpr std::uint16_t kId = 704, kLength = 69;
inline constexpr std::uint16_t kWSetEna = 22, kWSetMod = 23, kWSet = 24;  // WSet: int32
inline constexpr std::uint16_t kVarSetEna = 37, kVarSetMod = 38, kVarSetPri = 39,
                               kVarSet = 40;  // VarSet: int32
inline constexpr std::uint16_t kPF_SF = 57, kWMaxLim_SF = 58, kWSet_SF = 59, kWSetPct_SF = 60,
                               kVarSet_SF = 61, kVarSetPct_SF = 62;
inline constexpr std::uint16_t kWSetModWatts = 2, kVarSetModVars = 4, kEnabled = 1;
}  // namespace controls
namespace battery {  // model 802, battery base
inline constexpr std::uint16_t kId = 802, kLength = 62;
inline constexpr std::uint16_t kAHRtg = 2, kWHRtg = 3, kSoC = 11, kLocRemCtl = 17, kTyp = 21,
                               kState = 22, kW = 47;
inline constexpr std::uint16_t kAHRtg_SF = 52, kWHRtg_SF = 53, kWChaDisChaMax_SF = 54,
                               kDisChaRte_SF = 55, kSoC_SF = 56, kDoD_SF = 57, kSoH_SF = 58,
                               kV_SF = 59, kCellV_SF = 60, kA_SF = 61, kAMax_SF = 62, kW_SF = 63;
inline constexpr std::uint16_t kStateConnected = 3, kRemote = 0, kLithiumIon = 4;
}  // namespace battery
namespace lockstep {  // model 64900, perron's vendor model (not a SunSpec standard model)
inline constexpr std::uint16_t kId = 64900, kLength = 22;
inline constexpr std::uint16_t kVnSet = 2;      // int32, RW, sf VnSet_SF, V
inline constexpr std::uint16_t kStepAck = 4;    // uint64, RW: the step the agent acknowledges
inline constexpr std::uint16_t kStep = 8;       // uint64, R: the step the plant publishes
inline constexpr std::uint16_t kPlantTm = 12;   // uint64, R: plant time, microseconds
inline constexpr std::uint16_t kVBase = 16;     // uint32, sf VBase_SF, V
inline constexpr std::uint16_t kSBase = 18;     // uint32, sf SBase_SF, VA
inline constexpr std::uint16_t kLockStep = 20;  // enum16: 0 real time, 1 lock-step
inline constexpr std::uint16_t kVnSet_SF = 21, kVBase_SF = 22, kSBase_SF = 23;
}  // namespace lockstep

// Where every model of perron's map sits (the ID register of each), and the size of the map.
inline constexpr std::uint16_t kCommonAddress = kBaseAddress + 2;
inline constexpr std::uint16_t kMeasurementAddress = kCommonAddress + 2 + common::kLength;
inline constexpr std::uint16_t kControlsAddress = kMeasurementAddress + 2 + measurement::kLength;
inline constexpr std::uint16_t kBatteryAddress = kControlsAddress + 2 + controls::kLength;
inline constexpr std::uint16_t kLockstepAddress = kBatteryAddress + 2 + battery::kLength;
inline constexpr std::uint16_t kEndAddress = kLockstepAddress + 2 + lockstep::kLength;
inline constexpr std::uint16_t kMapSize = kEndAddress + 2 - kBaseAddress;

// --- Fixed-point encodings (value = raw * 10^sf) -----------------------------------------------

// Throws InputError unless kMinScaleFactor <= sf <= kMaxScaleFactor.
void check_scale_factor(int sf);

std::uint16_t encode_int16(double value, int sf);
std::optional<double> decode_int16(std::uint16_t raw, int sf);
std::uint16_t encode_uint16(double value, int sf);
std::optional<double> decode_uint16(std::uint16_t raw, int sf);
// 32-bit points span two registers, high word first (SunSpec's big-endian word order).
void encode_int32(double value, int sf, std::span<std::uint16_t, 2> out);
std::optional<double> decode_int32(std::span<const std::uint16_t, 2> in, int sf);
void encode_uint32(double value, int sf, std::span<std::uint16_t, 2> out);
std::optional<double> decode_uint32(std::span<const std::uint16_t, 2> in, int sf);
// Unscaled counters (Step, StepAck, PlantTm).
void encode_uint64(std::uint64_t value, std::span<std::uint16_t, 4> out);
std::uint64_t decode_uint64(std::span<const std::uint16_t, 4> in);
std::uint16_t encode_sunssf(int sf);                  // checked
std::optional<int> decode_sunssf(std::uint16_t raw);  // nullopt: 0x8000 or outside -10..10
// Strings: two characters per register, high byte first, NUL padded (truncated to the size).
void encode_string(std::string_view text, std::span<std::uint16_t> out);
std::string decode_string(std::span<const std::uint16_t> in);

// --- The map of one BESS ------------------------------------------------------------------------

// The per-unit bases and the scale factors a plant publishes (static for the device's life, as
// SunSpec requires of sunssf points). The defaults resolve 1e-4 pu in W/Var (int16, range
// +-3.27 pu), 4.3e-5 pu in V, 1e-4 in SoC, 1e-6 pu in the int32 set points.
struct MapSettings {
  double voltage_base = 230.0;  // VBase, V (line to neutral)
  double power_base = 10000.0;  // SBase, VA
  int v_sf = -2, w_sf = 0, var_sf = 0, soc_sf = -2;
  int wset_sf = -2, varset_sf = -2, vnset_sf = -4;
  int whrtg_sf = 0;  // capacity; raised by the plant so that the nameplate fits a uint16
  std::string manufacturer = "perron", model = "perron plant", serial;
  // Throws InputError naming the violated constraint (bases finite > 0, every sf in range).
  void validate() const;
};

// What a plant publishes for one BESS and what an agent writes (in per unit).
struct DeviceImage {
  Measurement measurement;
  SetPoints set_points;      // the last ones written (initially the plant's initial set points)
  double capacity_wh = 0.0;  // nameplate energy, Wh (NaN: not implemented)
  std::uint64_t step = 0, step_ack = 0;
  double plant_time = 0.0;  // s
  bool lock_step = false;
};

// The whole map, registers kBaseAddress .. kBaseAddress + kMapSize - 1.
std::vector<std::uint16_t> encode_map(const DeviceImage& image, const MapSettings& settings);
// Overwrites only the points the plant updates every period (measurement, step, time).
void encode_dynamic(const DeviceImage& image, const MapSettings& settings,
                    std::span<std::uint16_t> map);

// A model found on the chain: its ID, its length L and the address of its ID register.
struct ModelHeader {
  std::uint16_t id = 0, length = 0, address = 0;
};

// The models of a device, found by walking the chain from kBaseAddress; each required model
// (1, 701, 704, 802, 64900) present once with the length this code knows.
struct Layout {
  std::vector<ModelHeader> models;
  std::uint16_t common = 0, measurement = 0, controls = 0, battery = 0, lockstep = 0;
};

// Reads `count` registers from `address` (a Modbus read, or a span in tests); throws on failure.
using RegisterReader =
    std::function<std::vector<std::uint16_t>(std::uint16_t address, std::uint16_t count)>;

// Walks the chain: checks "SunS", then ID/L pairs until the end marker (bounded by the 16-bit
// address space and by a model count). Throws RunFailure naming what is wrong: no marker (with
// the two registers read), a required model missing (listing the models found), a model whose
// length differs from the known one, a chain that runs past the address space.
Layout discover(const RegisterReader& read);

// The scale factors and bases a client needs, read once from the static points.
struct ClientScales {
  int w_sf = 0, var_sf = 0, v_sf = 0, soc_sf = 0, wset_sf = 0, varset_sf = 0, vnset_sf = 0;
  double voltage_base = 1.0, power_base = 1.0;
  bool lock_step = false;
};
// Decodes them from the static blocks: 701's W_SF..Var_SF, 704's WSet_SF/VarSet_SF, 802's
// SoC_SF, the vendor model (each span starting at the model's ID register, of length L + 2).
// Throws RunFailure when a scale factor or base is not implemented or out of range.
ClientScales decode_scales(std::span<const std::uint16_t> measurement_model,
                           std::span<const std::uint16_t> controls_model,
                           std::span<const std::uint16_t> battery_model,
                           std::span<const std::uint16_t> lockstep_model);

// Per-unit value of a measurement from the raw points (W, Var, LNV of 701; SoC of 802); throws
// RunFailure when a point reads "not implemented".
Measurement decode_measurement(std::uint16_t w, std::uint16_t var, std::uint16_t lnv,
                               std::uint16_t soc, const ClientScales& scales);
// The raw set points: WSet, VarSet (704) and VnSet (vendor), each int32 (two registers).
struct RawSetPoints {
  std::uint16_t wset[2], varset[2], vnset[2];
};
RawSetPoints encode_set_points(const SetPoints& set_points, const ClientScales& scales);
// nullopt when any of them reads "not implemented".
std::optional<SetPoints> decode_set_points(const RawSetPoints& raw, const ClientScales& scales);

}  // namespace perron::runtime::sunspec
