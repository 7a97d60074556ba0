#pragma once
// Fleet files: a scenario TOML (scenario.hpp, unchanged) plus a [runtime] table saying how the
// fleet runs as separate processes (`perron agent`, `perron designer`, `perron launch`):
//
//   [runtime]
//   period = 0.01              # s, every agent's sampling period h
//   lock_step = true           # reproducible: agent i steps k with its in-neighbours' step k
//   base_port = 47000          # designer at base_port, agent i at base_port + 1 + i (127.0.0.1)
//   keys = "keys"              # key directory (relative to the fleet file): ID.key, ID.secret
//   curve = true               # CurveZMQ; false only for debugging and the plaintext audit
//   staleness_timeout = 0.5    # s: a neighbour (mailbox) or agent (designer) silent this long
//                              # is gone; lock-step runs default to none for the mailbox
//   announce_interval = 0.1    # s between an agent's announcements to the designer
//   lock_step_timeout = 2.0    # s an agent waits for a lock-step neighbour before going on
//   duration = 80.0            # s of plant time (default: [scenario] duration)
//   device = "local"           # "local": the agent integrates its own abstract plant;
//                              # "modbus": the SunSpec Modbus TCP device (modbus_device.hpp)
//   modbus_port_base = 15020   # BESS i's Modbus server on modbus_port_base + i (perron plant)
//   [runtime.endpoints]        # optional, per agent id or "designer": remote endpoints
//   B3 = "tcp://10.0.0.7:47003"
//   [runtime.devices]          # optional, per agent id: a real inverter's "host:port"
//   B3 = "192.168.1.40:502"
//
// Keys of [runtime] map one to one onto RuntimeOptions; unknown keys are errors (FILE:LINE).
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <string_view>

#include "perron/scenario.hpp"

namespace perron::runtime {

inline constexpr const char* kDesignerName = "designer";

struct RuntimeOptions {
  double period = 0.01;
  bool lock_step = true;
  int base_port = 47000;
  std::string keys = "keys";  // as written (relative to the fleet file's directory)
  bool curve = true;
  std::optional<double> staleness_timeout;  // default: 0.5 s (real time), none in lock-step
  double announce_interval = 0.1;
  double lock_step_timeout = 2.0;
  std::optional<double> duration;
  std::map<std::string, std::string> endpoints;  // id (or "designer") -> tcp://host:port
  enum class DeviceKind { kLocal, kModbus };
  DeviceKind device = DeviceKind::kLocal;
  int modbus_port_base = 15020;
  std::map<std::string, std::string> devices;  // id -> host:port of its Modbus device

  // Throws InputError naming the violated constraint.
  void validate() const;
};

struct Fleet {
  Scenario scenario;
  RuntimeOptions runtime;
  std::filesystem::path directory;  // of the fleet file (keys are relative to it)

  double duration() const { return runtime.duration.value_or(scenario.duration); }
  std::filesystem::path keys_dir() const;
  // Where agent `i` (or the designer, i = -1) binds / is reached.
  std::string endpoint(NodeIndex i) const;
  // Host and port of agent i's Modbus device.
  std::pair<std::string, int> device_address(NodeIndex i) const;
  // The mailbox staleness timeout in effect (+inf when none).
  double mailbox_staleness() const;
  // The designer's leave timeout (staleness_timeout, default 0.5 s, in every mode).
  double leave_timeout() const;
};

// Parses a fleet file: the scenario without its [runtime] tables (their lines blanked, so that
// the scenario's messages keep their line numbers) and RuntimeOptions from [runtime].
Fleet parse_fleet(std::string_view toml_text, const std::string& file_name);
Fleet load_fleet(const std::filesystem::path& path);

}  // namespace perron::runtime
