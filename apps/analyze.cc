// perron analyze: spectra, decay rates and the second-order gain condition of a scenario's
// loops, or of one graph and target.
#include <fmt/core.h>
#include <fmt/format.h>

#include <algorithm>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/json_reports.hpp"
#include "perron/model_stability.hpp"
#include "perron/perron_root.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "perron/stability.hpp"
#include "perron/weights.hpp"

namespace perron::cli {

namespace {

struct AnalyzeArgs {
  std::string scenario, graph, target, leader;
  std::optional<double> kP, kE, time_scale, k_first_order;
};

int run_analyze(const AnalyzeArgs& args) {
  if (!args.scenario.empty()) {
    if (!args.graph.empty() || !args.target.empty() || !args.leader.empty()) {
      throw InputError("give either SCENARIO.toml or --graph/--target/--leader, not both");
    }
    // A scenario's gains are its [control] table, the ones `simulate` runs: analysing others
    // under the scenario's name would report a verdict for a run that does not exist.
    std::vector<std::string> given;
    if (args.kP) given.push_back(fmt::format("--kP {}", *args.kP));
    if (args.kE) given.push_back(fmt::format("--kE {}", *args.kE));
    if (args.time_scale) given.push_back(fmt::format("--time-scale {}", *args.time_scale));
    if (args.k_first_order) given.push_back(fmt::format("--gain {}", *args.k_first_order));
    if (!given.empty()) {
      throw InputError(fmt::format("{} given with a scenario: --kP, --kE, --time-scale and --gain "
                                   "apply to --graph only; set the scenario's gains in its "
                                   "[control] table",
                                   fmt::join(given, ", ")),
                       args.scenario);
    }
    write_stdout(analyze_scenario_report(load_scenario(args.scenario)));
  } else {
    if (args.graph.empty() || args.target.empty()) {
      throw InputError("analyze needs SCENARIO.toml or both --graph and --target");
    }
    GraphAnalysisOptions options;
    if (!args.leader.empty()) options.leader = args.leader;
    options.gain = args.k_first_order.value_or(1.0);
    options.k_power = args.kP.value_or(1.0);
    options.k_energy = args.kE.value_or(1.0);
    options.time_scale = args.time_scale.value_or(1.0);
    options.validate();
    const Graph graph = read_graph(args.graph);
    require_analyzable(graph, args.graph);
    const std::vector<double> target = read_node_values(args.target, graph);
    write_stdout(analyze_graph_report(graph, target, options, args.graph));
  }
  return 0;
}

}  // namespace

Runner add_analyze(CLI::App& app) {
  auto args = std::make_shared<AnalyzeArgs>();
  auto* cmd =
      app.add_subcommand("analyze", "Spectra, decay rates and the second-order gain condition");
  cmd->add_option("scenario", args->scenario, "Scenario TOML file");
  cmd->add_option("--graph", args->graph, "Edge list CSV (with --target)");
  cmd->add_option("--target", args->target,
                  "Target vector CSV: the Perron vector of every loop analysed");
  cmd->add_option("--leader", args->leader,
                  "Leader of the pinned first-order loop (--graph; default the first node)");
  cmd->add_option("--kP", args->kP,
                  "Power (velocity) gain of the second-order loop (--graph; default 1)");
  cmd->add_option("--kE", args->kE,
                  "Energy (position) gain of the second-order loop (--graph; default 1)");
  cmd->add_option("--time-scale", args->time_scale,
                  "Time scale T of dE/dt = -(1/T) KP P (--graph; default 1)");
  cmd->add_option("--gain", args->k_first_order,
                  "Gain of the first-order loops (--graph; default 1)");
  return [cmd, args]() { return *cmd ? run_analyze(*args) : -1; };
}

}  // namespace perron::cli
