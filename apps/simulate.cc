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
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/plotting.hpp"
#include "perron/scenario.hpp"
#include "perron/scenario_run.hpp"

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
    clear();
    enabled_ = false;
  }
  // Erases the bar (redrawn on the next update), for a message in the middle of the run.
  void clear() {
    if (drawn_) std::cerr << "\r" << std::string(60, ' ') << "\r" << std::flush;
    drawn_ = false;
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
  // The run itself is the library's pipeline (scenario_run.hpp), shared with the Python
  // module; this command parses arguments, prints, writes the files and draws the figures.
  RunOptions options;
  options.record = args.record;
  options.record_every = args.record_every;
  options.allow_unstable = args.allow_unstable;
  // The bar's clock starts here, so it also counts the stability analysis (it shows after 2 s).
  ProgressBar progress(scenario.duration, !args.quiet);
  options.on_sample = [&progress](double t) { progress.update(t); };
  if (!args.quiet)
    options.on_warning = [&progress](const std::string& w) {
      progress.clear();
      std::cerr << "perron: warning: " << w << "\n";
    };
  const ScenarioRun run = run_scenario(std::move(scenario), options);
  progress.finish();
  const SimulationResult& result = run.result();
  const ClosedLoopModel& model = run.model;

  // Outputs that cannot be written are a failure of the environment (RunFailure, exit 1). The
  // pair is written as a set: a summary.json that cannot be replaced leaves the previous
  // timeseries.csv too, never a new timeseries beside an old summary.
  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw RunFailure("cannot create output directory: " + ec.message(), out.string());
  {
    // OutputFile holds views: the texts live in these locals until written.
    const std::string timeseries = run.timeseries_csv(), summary = run.summary_json();
    const OutputFile pair[] = {{out / "timeseries.csv", timeseries},
                               {out / "summary.json", summary}};
    write_files_atomic(pair);
  }

  if (!result.completed) {
    std::cerr << "perron: error: " << printable(run.scenario.file)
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
        run.scenario.name, model.num_agents(), result.end_time, result.steps,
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
