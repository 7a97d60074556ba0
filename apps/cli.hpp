#pragma once
// Shared pieces of the command-line front end: exit codes, JSON helpers, and one
// registration + run pair per subcommand (each subcommand lives in its own file).
//   exit 0: success; 1: numerical or run-time failure; 2: bad input or usage.
//   errors: one line on stderr, "perron: error: FILE:LINE: message".
#include <CLI/CLI.hpp>
#include <cmath>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>

namespace perron::cli {

inline constexpr int kExitRuntime = 1;
inline constexpr int kExitInput = 2;

inline nlohmann::json finite_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

// Writes text to stdout and flushes.
void write_stdout(const std::string& text);

// A subcommand: registers its options on `app` and returns the function that runs it (called
// only when the subcommand was given). The runner returns the exit code; InputError and other
// exceptions are mapped by main. main also checks the raw text of every numeric option (by
// the type CLI11 infers: floats finite, normal and non-empty; integers decimal and in range),
// so a subcommand validates only its own constraints (> 0, >= 1, ...).
using Runner = std::function<int()>;
Runner add_simulate(CLI::App& app);
Runner add_weights(CLI::App& app);
Runner add_centrality(CLI::App& app);
Runner add_analyze(CLI::App& app);
Runner add_generate(CLI::App& app);
Runner add_bench(CLI::App& app);
Runner add_powerflow(CLI::App& app);
// The deployable runtime (issue 9).
Runner add_keys(CLI::App& app);
Runner add_agent(CLI::App& app);
Runner add_designer(CLI::App& app);
Runner add_launch(CLI::App& app);
Runner add_plant(CLI::App& app);  // runtime: SunSpec Modbus plant server

}  // namespace perron::cli
