// perron simulate: run a scenario (default: the paper's built-in case) and write
// timeseries.csv, summary.json and the figures.
#include <fmt/core.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <iostream>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/plotting.hpp"
#include "perron/report.hpp"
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
  if (!args.record.empty()) scenario.record = args.record;
  if (args.record_every < 0)
    throw InputError(fmt::format("--record-every must be >= 1, got {}", args.record_every));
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
  const SimulationResult result = simulate(model, initial_state(scenario, model), options);
  progress.finish();

  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw InputError("cannot create output directory: " + ec.message(), out.string());
  write_file_atomic(out / "timeseries.csv", timeseries_csv(model, result));
  write_file_atomic(out / "summary.json", summary_json(scenario, model, result, stability));

  if (result.soc_out_of_range && !args.quiet) {
    const auto& x = *result.soc_out_of_range;
    std::cerr << fmt::format(
        "perron: warning: SoC of agent {} left [0, 1] at t = {:g} s (E = {:.6g}); "
        "the linear model has no SoC limits\n",
        model.graph.id(x.agent), x.time, x.value);
  }
  if (!result.completed) {
    std::cerr << "perron: error: " << scenario.file << ": simulation stopped: " << result.failure
              << "\n";
    return kExitRuntime;
  }
  if (!args.no_plots) {
    const PlotOutcome plot = plot_results(out);
    if (!plot.ok) {
      std::cerr << "perron: error: " << plot.message << "\n";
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
  cmd->add_option("--record-every", args->record_every,
                  "Write the traces of every K-th agent (0, K, 2K, ...)");
  return [cmd, args]() { return *cmd ? run_simulate(*args) : -1; };
}

}  // namespace perron::cli
