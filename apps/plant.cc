// perron plant FLEET.toml: serves the fleet's plant as one SunSpec Modbus TCP server per BESS
// on 127.0.0.1 (BESS i on port_base + i), integrating it in real time or in lock-step
// (runtime/plant_server.hpp). Prints one JSON line when every server listens and one when the
// plant has stopped (at its duration, on SIGTERM/SIGINT, or on a stalled lock-step: exit 1);
// writes the plant's log (timeseries.csv columns) atomically to --log.
#include <csignal>
#include <memory>
#include <string>

#include "cli.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/runtime/fleet.hpp"
#include "perron/runtime/plant_server.hpp"

namespace perron::cli {

namespace {

volatile std::sig_atomic_t g_stop_signal = 0;
extern "C" void on_stop_signal(int sig) { g_stop_signal = sig; }

struct PlantArgs {
  std::string fleet;
  bool lock_step = false;
  std::optional<double> duration, period;
  std::optional<int> port_base;
  std::string log = "plant.csv";
};

int run_plant(const PlantArgs& args) {
  // The one fleet reader (runtime/fleet.hpp), as `perron launch` and `perron agent` read the same
  // file: every [runtime] key is checked (unknown keys are errors), and the plant uses period,
  // lock_step, duration and modbus_port_base with launch's defaults.
  const runtime::Fleet fleet = runtime::load_fleet(args.fleet);
  runtime::PlantServerOptions options;
  options.lock_step = args.lock_step || fleet.runtime.lock_step;
  options.period = args.period.value_or(fleet.runtime.period);
  options.duration = args.duration.value_or(fleet.duration());
  options.port_base = args.port_base.value_or(fleet.runtime.modbus_port_base);
  if (options.port_base < 1)
    throw InputError("--port-base must be in [1, 65535], got " + std::to_string(options.port_base));
  options.validate();
  const runtime::ScenarioPlant plant(fleet.scenario, options.map);
  runtime::PlantServer server(plant.setup(), options);

  std::signal(SIGTERM, on_stop_signal);
  std::signal(SIGINT, on_stop_signal);
  server.start();
  write_stdout(nlohmann::json{{"listening", server.ports()},
                              {"host", options.host},
                              {"lock_step", options.lock_step},
                              {"period", options.period},
                              {"duration", options.duration}}
                   .dump() +
               "\n");
  while (!server.wait_for(0.05)) {
    if (g_stop_signal) server.request_stop();
  }
  const runtime::PlantOutcome out = server.wait();
  write_file_atomic(args.log, server.log_csv());
  write_stdout(nlohmann::json{{"completed", out.completed},
                              {"stopped_by_signal", g_stop_signal != 0},
                              {"end_time", out.end_time},
                              {"steps", out.steps},
                              {"requests", out.requests},
                              {"exceptions", out.exceptions},
                              {"late_periods", out.late_periods},
                              {"failure", out.failure.empty() ? nlohmann::json()
                                                              : nlohmann::json(out.failure)},
                              {"log", args.log}}
                   .dump() +
               "\n");
  if (!out.failure.empty()) throw RunFailure(out.failure, args.fleet);
  return 0;
}

}  // namespace

Runner add_plant(CLI::App& app) {
  auto args = std::make_shared<PlantArgs>();
  auto* cmd = app.add_subcommand(
      "plant", "Serve a fleet's plant over SunSpec Modbus TCP, one server per BESS on 127.0.0.1");
  cmd->add_option("fleet", args->fleet, "Fleet file (a scenario plus a [runtime] table)")
      ->required();
  cmd->add_flag("--lock-step", args->lock_step,
                "Advance one period only when every agent acknowledged the step (also when "
                "[runtime] lock_step, default true)");
  cmd->add_option("--duration", args->duration,
                  "Plant time to run, s (default: [runtime] duration, else [scenario] duration)");
  cmd->add_option("--period", args->period, "Plant period, s (default: [runtime] period)");
  cmd->add_option("--port-base", args->port_base,
                  "BESS i is served on port P + i (default: [runtime] modbus_port_base, 15020)");
  cmd->add_option("--log", args->log, "Where the plant's log is written (CSV)");
  return [cmd, args]() { return *cmd ? run_plant(*args) : -1; };
}

}  // namespace perron::cli
