// perron launch: the designer and one agent process per BESS on this machine (loopback), stopped
// in bounded time; their logs merged into timeseries.csv and summary.json (+ runtime statistics).
#include "perron/runtime/launch.hpp"

#include <fmt/format.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <optional>
#include <thread>

#include "cli.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/plotting.hpp"
#include "perron/runtime/agent_process.hpp"
#include "runtime_signals.hpp"

extern char** environ;

namespace perron::cli {

namespace {

namespace fs = std::filesystem;

struct LaunchArgs {
  std::string fleet, out = "perron-out";
  std::optional<double> duration;
  double timeout = 600.0;
  bool quiet = false;
  bool capture = false;
  bool no_plots = false;
};

pid_t spawn(const std::vector<std::string>& argv) {
  std::vector<char*> a;
  for (const std::string& s : argv) a.push_back(const_cast<char*>(s.c_str()));
  a.push_back(nullptr);
  pid_t pid = 0;
  if (posix_spawn(&pid, a[0], nullptr, nullptr, a.data(), environ) != 0)
    throw RunFailure("cannot start " + argv[0]);
  return pid;
}

// Waits for `pid` until `deadline`; returns its exit status, or -1 if still running.
int wait_until(pid_t pid, std::chrono::steady_clock::time_point deadline) {
  for (;;) {
    int status = 0;
    const pid_t r = waitpid(pid, &status, WNOHANG);
    if (r == pid) return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    if (std::chrono::steady_clock::now() >= deadline) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

// SIGTERM, then SIGKILL after a grace period: every child stops in bounded time.
int stop(pid_t pid) {
  kill(pid, SIGTERM);
  int code = wait_until(pid, std::chrono::steady_clock::now() + std::chrono::seconds(3));
  if (code < 0) {
    kill(pid, SIGKILL);
    code = wait_until(pid, std::chrono::steady_clock::now() + std::chrono::seconds(3));
  }
  return code;
}

int run_launch(const LaunchArgs& args) {
  install_stop_handlers();
  runtime::Fleet fleet = runtime::load_fleet(args.fleet);
  if (args.duration) {
    if (!(*args.duration > 0)) throw InputError("--duration must be > 0");
    fleet.runtime.duration = *args.duration;
  }
  if (!(args.timeout > 0)) throw InputError("--timeout must be > 0");
  if (fleet.runtime.curve) runtime::ensure_fleet_keys(fleet);
  const fs::path out(args.out), logs = out / "logs";
  std::error_code ec;
  fs::create_directories(logs, ec);
  if (ec) throw RunFailure("cannot create output directory: " + ec.message(), logs.string());
  const std::string exe = fs::read_symlink("/proc/self/exe").string();
  const std::string duration = format_number(fleet.duration());

  // The plant first (its Modbus servers), when the agents drive Modbus devices.
  pid_t plant = 0;
  if (fleet.runtime.device == runtime::RuntimeOptions::DeviceKind::kModbus)
    plant = spawn({exe, "plant", args.fleet, "--duration",
                   format_number(fleet.duration() + 2 * fleet.runtime.period), "--log",
                   (logs / "plant.csv").string()});
  const pid_t designer =
      spawn({exe, "designer", "--fleet", args.fleet, "--log", (logs / "designer.jsonl").string(),
             "--duration", format_number(args.timeout + 5), "--quiet"});
  // A common t0 a little ahead, so that every agent has bound and connected by then.
  const double t0 = runtime::steady_seconds() + 2.0 + 0.05 * fleet.scenario.agents.size();
  std::vector<pid_t> agents;
  for (const AgentSpec& a : fleet.scenario.agents) {
    std::vector<std::string> argv = {
        exe,          "agent",  "--fleet", args.fleet,
        "--id",       a.id,     "--log",   (logs / ("agent-" + a.id + ".csv")).string(),
        "--duration", duration, "--quiet"};
    if (args.capture) {
      argv.push_back("--capture");
      argv.push_back((logs / ("capture-" + a.id + ".bin")).string());
    }
    if (!fleet.runtime.lock_step) {
      argv.push_back("--start-at");
      argv.push_back(fmt::format("{:.6f}", t0));
    }
    agents.push_back(spawn(argv));
  }
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(args.timeout));
  int failures = 0;
  for (std::size_t i = 0; i < agents.size(); ++i) {
    int code = -1;
    while (code < 0 && std::chrono::steady_clock::now() < deadline && !stop_requested().load())
      code = wait_until(agents[i], std::min(deadline, std::chrono::steady_clock::now() +
                                                          std::chrono::milliseconds(100)));
    if (code < 0) code = stop(agents[i]);
    if (code != 0) {
      ++failures;
      std::cerr << fmt::format("perron: error: agent {} exited with status {}\n",
                               printable(fleet.scenario.agents[i].id), code);
    }
  }
  stop(designer);
  if (plant) stop(plant);
  if (stop_requested().load()) throw RunFailure("interrupted");
  const runtime::MergedRun merged = runtime::merge_agent_logs(fleet, logs);
  const OutputFile pair[] = {{out / "timeseries.csv", merged.timeseries},
                             {out / "summary.json", merged.summary}};
  write_files_atomic(pair);
  if (!args.no_plots) {
    // The figures of `perron simulate`, from the same files (the module beside this executable;
    // $PERRON_PYTHON, else Debian's /usr/bin/python3).
    PlotOptions plot;
    plot.quiet = args.quiet;
    if (const char* python = std::getenv("PERRON_PYTHON"); python && *python) plot.python = python;
    const std::optional<fs::path> script = plot_script_beside(exe);
    if (!script) throw RunFailure("plotting module perron_plot.py not found (use --no-plots)");
    plot.script = *script;
    const PlotOutcome outcome = plot_results(out, plot);
    if (!outcome.ok) throw RunFailure(outcome.message);
  }
  if (!args.quiet) std::cerr << "perron: launch: wrote " << printable(out.string()) << "\n";
  return failures ? kExitRuntime : 0;
}

}  // namespace

Runner add_launch(CLI::App& app) {
  auto args = std::make_shared<LaunchArgs>();
  auto* cmd = app.add_subcommand(
      "launch", "Run a fleet as processes on this machine (designer + one agent per BESS)");
  cmd->add_option("fleet", args->fleet, "Fleet TOML (scenario + [runtime])")->required();
  cmd->add_option("--duration", args->duration, "Plant time, s (default: the fleet's)");
  cmd->add_option("--out", args->out, "Output directory")->capture_default_str();
  cmd->add_option("--timeout", args->timeout, "Wall-clock bound for the whole run, s")
      ->capture_default_str();
  cmd->add_flag("--no-plots", args->no_plots, "Do not draw figures");
  cmd->add_flag("--capture", args->capture,
                "Every agent records the datagrams it sends (logs/capture-ID.bin; privacy audit)");
  cmd->add_flag("--quiet", args->quiet, "No summary line on stderr");
  return [cmd, args]() { return *cmd ? run_launch(*args) : -1; };
}

}  // namespace perron::cli
