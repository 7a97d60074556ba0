// perron designer: computes and sends every present agent its own weight rows
// (include/perron/runtime/designer_process.hpp).
#include <fmt/format.h>

#include <iostream>

#include "cli.hpp"
#include "perron/runtime/designer_process.hpp"
#include "runtime_signals.hpp"

namespace perron::cli {

namespace {
struct DesignerArgs {
  std::string fleet, log = "designer.jsonl";
  std::optional<double> duration;
  bool quiet = false;
};
}  // namespace

Runner add_designer(CLI::App& app) {
  auto args = std::make_shared<DesignerArgs>();
  auto* cmd = app.add_subcommand("designer", "Run the weight designer of a fleet");
  cmd->add_option("--fleet", args->fleet, "Fleet TOML (scenario + [runtime])")->required();
  cmd->add_option("--log", args->log, "Log of joins, leaves and re-designs (JSON lines)")
      ->capture_default_str();
  cmd->add_option("--duration", args->duration, "Real time to run, s (default: until SIGTERM)");
  cmd->add_flag("--quiet", args->quiet, "No summary line on stderr");
  return [cmd, args]() -> int {
    if (!*cmd) return -1;
    install_stop_handlers();
    const runtime::Fleet fleet = runtime::load_fleet(args->fleet);
    runtime::DesignerRunOptions o;
    o.log = args->log;
    o.duration = args->duration;
    if (o.duration && !(*o.duration > 0)) throw InputError("--duration must be > 0");
    const runtime::DesignerStats s = runtime::run_designer(fleet, o, stop_requested());
    if (!args->quiet)
      std::cerr << fmt::format(
          "perron: designer: {} re-designs, {} joins, {} leaves, {} rows sent\n", s.redesigns,
          s.joins, s.leaves, s.rows_sent);
    return 0;
  };
}

}  // namespace perron::cli
