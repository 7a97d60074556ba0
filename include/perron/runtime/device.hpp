#pragma once
// The device seam of an agent process: how one BESS controller reads its own inverter and
// writes its set points. The per-agent law (control_law.hpp) never sees this interface; the
// agent loop does:
//     reading = device.read();                         // Measurement of this BESS
//     rates   = secondary_rates(params, gains, reading.measurement, mailbox averages);
//     set     = set + period * rates;                   // zero-order hold over one period
//     device.write(set, reading.step);
// Implementations: a Modbus TCP client speaking the SunSpec models (src/runtime/, served by
// `perron plant`), and in-process devices for tests.
//
// Lock-step (reproducible runs): the plant advances by one period only after every agent has
// written its set points for the current step, and a read() returns the state of one step.
// Real-time devices report step = 0 and never wait.
#include <cstdint>
#include <optional>

#include "perron/plant.hpp"

namespace perron::runtime {

struct DeviceReading {
  Measurement measurement;  // V, Q, P, SoC of this BESS
  double plant_time = 0.0;  // the plant's clock at this reading, s
  std::uint64_t step = 0;   // lock-step: the plant step this reading belongs to (else 0)
};

class Device {
 public:
  virtual ~Device() = default;
  // Reads the current measurement. In lock-step, blocks (bounded by the implementation's
  // timeout, then throws RunFailure) until the plant has published a step newer than the last
  // one this device acknowledged.
  virtual DeviceReading read() = 0;
  // Writes the secondary set points; in lock-step also acknowledges `step` to the plant.
  virtual void write(const SetPoints& set_points, std::uint64_t step) = 0;
  // The set points the device holds now, when it can tell (an inverter that reads its set-point
  // registers back): an agent that starts or restarts continues from them instead of from its
  // file's initial state. Devices that cannot tell return nullopt (the default).
  virtual std::optional<SetPoints> read_set_points() { return std::nullopt; }
};

}  // namespace perron::runtime
