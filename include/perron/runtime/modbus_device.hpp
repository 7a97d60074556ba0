#pragma once
// The Modbus TCP device of an agent process: a libmodbus client that speaks the SunSpec map of
// sunspec.hpp to one BESS inverter (`perron plant` serves it; a real inverter with the standard
// models and perron's vendor model 64900 would do). Implements runtime::Device.
//
//   construction: connect, walk the SunSpec chain from 40000 (marker "SunS", models 1, 701,
//                 704, 802, 64900 with their known lengths), read the static scale factors and
//                 per-unit bases; any failure is a RunFailure naming it.
//   read():       in lock-step, poll the published Step until it is newer than the last step
//                 this device acknowledged (bounded by `timeout`, then RunFailure); read 701 W,
//                 Var, LNV and 802 SoC; in real time, re-read the plant time and retry when
//                 the plant updated between the reads (a torn reading).
//   write(s, k):  704 WSet, VarSet, then the vendor VnSet + StepAck = k in one request, so the
//                 acknowledgement is the last thing the plant sees of this step.
// A dropped connection (reset, refused, timed out) is re-established, the chain re-discovered
// and the call retried, until `timeout` has passed since the call began.
#include <chrono>
#include <cstdint>
#include <optional>
#include <string>

#include "perron/runtime/device.hpp"
#include "perron/runtime/sunspec.hpp"

typedef struct _modbus modbus_t;

namespace perron::runtime {

struct ModbusDeviceOptions {
  std::string host = "127.0.0.1";
  int port = 1502;
  int unit_id = 1;              // Modbus unit identifier (1..247; TCP servers often ignore it)
  double timeout = 5.0;         // s: bound of every call (lock-step wait, reconnection) and of
                                // each Modbus response
  double poll_interval = 2e-4;  // s: between polls of Step in lock-step
  // Throws InputError naming the violated constraint.
  void validate() const;
};

struct ModbusDeviceCounters {
  std::uint64_t reads = 0, writes = 0;
  std::uint64_t reconnects = 0;  // connections re-established after a failure
  std::uint64_t torn_reads = 0;  // real time: the plant moved between the reads, read again
  std::uint64_t step_polls = 0;  // lock-step: polls of Step that found no new step
};

class ModbusDevice final : public Device {
 public:
  explicit ModbusDevice(ModbusDeviceOptions options);
  ~ModbusDevice() override;
  ModbusDevice(const ModbusDevice&) = delete;
  ModbusDevice& operator=(const ModbusDevice&) = delete;

  DeviceReading read() override;
  void write(const SetPoints& set_points, std::uint64_t step) override;
  // The set points the device holds now (what the plant integrates): an agent that starts or
  // restarts continues from them.
  std::optional<SetPoints> read_set_points() override;

  const sunspec::Layout& layout() const { return layout_; }
  const sunspec::ClientScales& scales() const { return scales_; }
  bool lock_step() const { return scales_.lock_step; }
  const ModbusDeviceCounters& counters() const { return counters_; }

 private:
  using Clock = std::chrono::steady_clock;
  void connect(Clock::time_point deadline);
  void disconnect();
  void discover();
  // Runs `op` (Modbus calls that throw ModbusError on failure), reconnecting and retrying on a
  // connection failure until `deadline`.
  template <class Op>
  auto with_retry(Clock::time_point deadline, const char* what, Op&& op);
  std::vector<std::uint16_t> read_registers(std::uint16_t address, std::uint16_t count);
  void write_registers(std::uint16_t address, std::span<const std::uint16_t> values);
  std::string where() const;

  ModbusDeviceOptions options_;
  modbus_t* ctx_ = nullptr;
  sunspec::Layout layout_;
  sunspec::ClientScales scales_;
  std::uint64_t last_ack_ = 0;
  bool ever_connected_ = false;
  ModbusDeviceCounters counters_;
};

}  // namespace perron::runtime
