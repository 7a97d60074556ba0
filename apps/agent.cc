// perron agent: one BESS controller process (see include/perron/runtime/agent_process.hpp).
#include <fmt/format.h>

#include <iostream>

#include "cli.hpp"
#include "perron/error.hpp"
#include "perron/runtime/agent_process.hpp"
#include "runtime_signals.hpp"

namespace perron::cli {

namespace {
struct AgentArgs {
  std::string fleet, id, log;
  std::optional<double> duration, start_at;
  double startup_timeout = 30.0;
  std::string capture;
  bool quiet = false;
};
}  // namespace

Runner add_agent(CLI::App& app) {
  auto args = std::make_shared<AgentArgs>();
  auto* cmd = app.add_subcommand("agent", "Run one BESS controller process of a fleet");
  cmd->add_option("--fleet", args->fleet, "Fleet TOML (scenario + [runtime])")->required();
  cmd->add_option("--id", args->id, "This agent's id")->required();
  cmd->add_option("--log", args->log, "Per-period CSV log (default: agent-ID.csv); stats .json");
  cmd->add_option("--duration", args->duration, "Plant time to run, s (default: the fleet's)");
  cmd->add_option("--start-at", args->start_at,
                  "The fleet's common t0 on this machine's steady clock, s (perron launch)");
  cmd->add_option("--startup-timeout", args->startup_timeout,
                  "s to wait for the designer's first row")
      ->capture_default_str();
  cmd->add_option("--capture", args->capture,
                  "Append every datagram sent (plaintext, length-prefixed) to this file (audit)");
  cmd->add_flag("--quiet", args->quiet, "No summary line on stderr");
  return [cmd, args]() -> int {
    if (!*cmd) return -1;
    install_stop_handlers();
    const runtime::Fleet fleet = runtime::load_fleet(args->fleet);
    NodeIndex id = -1;
    for (std::size_t i = 0; i < fleet.scenario.agents.size(); ++i)
      if (fleet.scenario.agents[i].id == args->id) id = static_cast<NodeIndex>(i);
    if (id < 0) throw InputError("unknown agent '" + printable(args->id) + "'", args->fleet);
    runtime::AgentRunOptions o;
    o.log = args->log.empty() ? "agent-" + args->id + ".csv" : args->log;
    o.duration = args->duration;
    o.start_time = args->start_at;
    o.startup_timeout = args->startup_timeout;
    o.capture = args->capture;
    const runtime::AgentStats s = runtime::run_agent(fleet, id, o, stop_requested());
    if (!args->quiet) {
      std::uint64_t rejected = 0;
      for (const auto& [why, k] : s.rejected) rejected += k;
      std::cerr << fmt::format(
          "perron: agent {}: {} periods, {} missed, latency p50 {:.3g} ms p99 {:.3g} ms, {} "
          "rejected{}\n",
          printable(s.id), s.periods, s.missed_periods, 1e3 * runtime::quantile(s.latencies, 0.5),
          1e3 * runtime::quantile(s.latencies, 0.99), rejected,
          s.stopped_by_signal ? " (stopped by signal)" : "");
    }
    return 0;
  };
}

}  // namespace perron::cli
