// perron simulate: run a scenario (default: the paper's built-in case) and write
// timeseries.csv, summary.json and the figures.
#include <fmt/core.h>
#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/network/scenario_run.hpp"
#include "perron/plotting.hpp"
#include "perron/report.hpp"
#include "perron/report_communication.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"
#include "perron/stability.hpp"

namespace perron::cli {

namespace {

namespace fs = std::filesystem;

struct SimulateArgs {
  std::string scenario;
  std::string out = "perron-out";
  bool no_plots = false;
  bool allow_unstable = false;
  bool quiet = false;
  std::vector<std::string> record;  // overrides [output] record
  int record_every = 0;             // record agents 0, K, 2K, ...
};

// A progress bar on stderr for long runs: only when stderr is a terminal, not --quiet, and the
// run has taken more than two seconds; redrawn at most five times a second.
class ProgressBar {
 public:
  ProgressBar(double duration, bool enabled)
      : duration_(duration), enabled_(enabled && ::isatty(2)) {}
  ~ProgressBar() { finish(); }
  // Clears the bar so that later messages start on a clean line.
  void finish() {
    if (drawn_) std::cerr << "\r" << std::string(60, ' ') << "\r" << std::flush;
    drawn_ = false;
    enabled_ = false;
  }
  void update(double t) {
    if (!enabled_) return;
    const auto now = std::chrono::steady_clock::now();
    const double elapsed = std::chrono::duration<double>(now - start_).count();
    if (elapsed < 2.0 || std::chrono::duration<double>(now - last_).count() < 0.2) return;
    last_ = now;
    drawn_ = true;
    const double f = std::clamp(t / duration_, 0.0, 1.0);
    const int filled = static_cast<int>(f * 30);
    std::cerr << fmt::format("\rperron: [{}{}] {:5.1f}% t = {:g} s",
                             std::string(static_cast<std::size_t>(filled), '#'),
                             std::string(static_cast<std::size_t>(30 - filled), '.'), 100 * f, t)
              << std::flush;
  }

 private:
  double duration_;
  bool enabled_;
  bool drawn_ = false;
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now(), last_ = start_;
};

int run_simulate(const SimulateArgs& args) {
  Scenario scenario = args.scenario.empty()
                          ? parse_scenario(paper_case_toml(), "paper_case.toml (built in)")
                          : load_scenario(args.scenario);
  if (!args.record.empty() && args.record_every > 0)
    throw InputError("give --record or --record-every, not both");
  // A repeated id would give repeated columns in timeseries.csv.
  for (std::set<std::string> seen; const std::string& id : args.record)
    if (!seen.insert(id).second) throw InputError("--record lists agent '" + id + "' twice");
  if (!args.record.empty()) scenario.record = args.record;
  const ClosedLoopModel model = scenario_model(scenario);
  const ModelStability stability = analyze_model(model);
  if (!stability.spectra_computed && !args.quiet) {
    std::cerr << fmt::format(
        "perron: warning: {} agents: spectra not computed (above {}); the first-order loops are "
        "stable by theorem, the second-order gain condition is not verified\n",
        model.num_agents(), kDenseSpectrumMaxNodes);
  }
  if (auto why = instability_reason(stability, scenario.gains)) {
    if (!args.allow_unstable)
      throw InputError(*why + "; pass --allow-unstable to simulate anyway", scenario.file);
    if (!args.quiet)
      std::cerr << "perron: warning: " << *why << " — simulating anyway (--allow-unstable)\n";
  }
  SimulationOptions options = scenario_options(scenario, model);
  if (args.record_every > 0) {
    options.record.clear();
    for (NodeIndex i = 0; i < model.num_agents(); i += args.record_every)
      options.record.push_back(i);
  }
  ProgressBar progress(options.duration, !args.quiet);
  options.on_sample = [&progress](double t) { progress.update(t); };
  // [plant] model = "network": the same law on the AC network plant (network/scenario_run.hpp).
  // A [communication] table: the agent-level, sampled simulator with its channels and faults
  // (refused with the network plant by the scenario reader).
  std::optional<network::NetworkSimulationResult> network_result;
  std::optional<sim::AgentSimulationResult> agents;
  if (scenario.plant == PlantModel::kNetwork) {
    network_result = network::run_network_scenario(scenario, model, options);
  } else if (scenario.communication) {
    agents = sim::simulate_agents(model, initial_state(scenario, model),
                                  communication_options(scenario, model, options));
  }
  const SimulationResult result = network_result ? network_result->base
                                  : agents
                                      ? agents->base
                                      : simulate(model, initial_state(scenario, model), options);
  progress.finish();

  // Outputs that cannot be written are a failure of the environment (RunFailure, exit 1). The
  // pair is written as a set: a summary.json that cannot be replaced leaves the previous
  // timeseries.csv too, never a new timeseries beside an old summary.
  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw RunFailure("cannot create output directory: " + ec.message(), out.string());
  {
    const std::string timeseries = network_result
                                       ? network::network_timeseries_csv(model, *network_result)
                                       : timeseries_csv(model, result);
    const std::string summary =
        network_result ? network::network_summary_json(scenario, model, *network_result, stability)
        : agents       ? summary_json(scenario, model, *agents, stability)
                       : summary_json(scenario, model, result, stability);
    const OutputFile pair[] = {{out / "timeseries.csv", timeseries},
                               {out / "summary.json", summary}};
    write_files_atomic(pair);
  }

  if (result.soc_out_of_range && !args.quiet) {
    const auto& x = *result.soc_out_of_range;
    std::cerr << fmt::format(
        "perron: warning: SoC of agent {} left [0, 1] at t = {:g} s (E = {:.6g}); "
        "the linear model has no SoC limits\n",
        model.graph.id(x.agent), x.time, x.value);
  }
  if (result.solver_warnings > 0 && !args.quiet) {
    // The network plant integrates with IDA, the abstract plant with ARKODE.
    std::cerr << fmt::format("perron: warning: {} issued {} warning(s); the first: {}\n",
                             network_result ? "IDA" : "ARKODE", result.solver_warnings,
                             result.first_solver_warning);
  }
  if (!result.completed) {
    std::cerr << "perron: error: " << printable(scenario.file)
              << ": simulation stopped: " << printable(result.failure) << "\n";
    return kExitRuntime;
  }
  if (!args.no_plots) {
    // The CLI, not the library, decides which interpreter and module draw the figures: the
    // module installed with this executable (or copied beside it in the build tree), and
    // $PERRON_PYTHON, else Debian's /usr/bin/python3 (which has python3-matplotlib), else the
    // first python3 on $PATH.
    PlotOptions plot_options;
    plot_options.quiet = args.quiet;
    if (const char* python = std::getenv("PERRON_PYTHON"); python && *python) {
      plot_options.python = python;
    } else if (!fs::exists(plot_options.python, ec)) {
      const std::string path = std::getenv("PATH") ? std::getenv("PATH") : "";
      for (std::size_t begin = 0; begin <= path.size();) {
        const std::size_t end = std::min(path.find(':', begin), path.size());
        const fs::path candidate = fs::path(path.substr(begin, end - begin)) / "python3";
        if (end > begin && ::access(candidate.c_str(), X_OK) == 0) {
          plot_options.python = candidate;
          break;
        }
        begin = end + 1;
      }
    }
    const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
    const std::optional<fs::path> script = plot_script_beside(exe);
    if (!script) {
      std::cerr << "perron: error: plotting module perron_plot.py not found beside "
                << printable(exe.string()) << " (use --no-plots)\n";
      return kExitRuntime;
    }
    plot_options.script = *script;
    const PlotOutcome plot = plot_results(out, plot_options);
    if (!args.quiet) {
      for (const std::string& w : plot.warnings) std::cerr << "perron: warning: " << w << "\n";
    }
    if (!plot.ok) {
      std::cerr << "perron: error: " << printable(plot.message) << "\n";
      return kExitRuntime;
    }
  }
  if (!args.quiet) {
    std::cerr << fmt::format(
        "perron: {} — {} agents, {:g} s simulated ({} steps): voltage error {:.3g}, Q spread "
        "{:.3g}, "
        "SoC spread {:.3g}, P spread {:.3g}; wrote {}\n",
        scenario.name, model.num_agents(), result.end_time, result.steps,
        result.voltage.final_error, result.reactive.final_error, result.soc.final_error,
        result.active.final_error, out.string());
  }
  return 0;
}

}  // namespace

Runner add_simulate(CLI::App& app) {
  auto args = std::make_shared<SimulateArgs>();
  auto* cmd =
      app.add_subcommand("simulate", "Simulate a scenario (default: the paper's built-in case)");
  cmd->add_option("scenario", args->scenario, "Scenario TOML file (omit for the paper's case)");
  cmd->add_option("--out", args->out, "Output directory (timeseries.csv, summary.json, figures/)")
      ->capture_default_str();
  cmd->add_flag("--no-plots", args->no_plots, "Do not draw figures");
  cmd->add_flag("--allow-unstable", args->allow_unstable,
                "Simulate even when the gains make a loop unstable");
  cmd->add_flag("--quiet", args->quiet, "No progress bar, warnings or summary line on stderr");
  cmd->add_option("--record", args->record,
                  "Agents whose traces are written (comma-separated ids; default: [output] "
                  "record, else all)")
      ->delimiter(',');
  // record_every = 0 means "not given", so the given value is checked on its text: K = 0 would
  // otherwise silently record every agent.
  cmd->add_option("--record-every", args->record_every,
                  "Write the traces of every K-th agent (0, K, 2K, ...), K >= 1")
      ->check(CLI::Validator(
          [](const std::string& text) -> std::string {
            int k = 0;
            const auto r = std::from_chars(text.data(), text.data() + text.size(), k);
            if (r.ec == std::errc() && r.ptr == text.data() + text.size() && k < 1)
              return "must be >= 1, got " + text;
            return "";
          },
          ""));
  return [cmd, args]() { return *cmd ? run_simulate(*args) : -1; };
}

}  // namespace perron::cli
