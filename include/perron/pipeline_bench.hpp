#pragma once
// The in-memory pipeline benchmark behind the "Scale and speed" figures: generate a fleet,
// check strong connectivity, compute the Perron root, design the three loops' weights (the raw
// closed-form kernel, no certificate) and simulate all loops, timing each stage. Each timing is
// the median of `repetitions` runs (std::chrono::steady_clock); no I/O is timed or done.
#include <cstdint>
#include <optional>
#include <string>

#include "perron/types.hpp"

namespace perron {

struct PipelineBenchOptions {
  std::string family = "random";  // a generators.hpp family name
  NodeIndex nodes = 100000;
  int degree = 5;
  std::uint64_t seed = 1;
  double duration = 10;  // simulated seconds; 0 skips the simulation
  double rtol = 1e-6;
  double atol = 1e-9;
  int repetitions = 3;
  std::string method = "dormand-prince-7-4-5";  // an ARKODE explicit table (simulator.hpp)
  std::optional<std::string> controller;        // SolverOptions::controller (empty: ARKODE's)
  std::optional<double> error_bias;             // SolverOptions::error_bias (empty: ARKODE's)

  // Bounds that turn a mistyped argument into an error instead of a run that does not end
  // (--duration 1e12, --error-bias 1e300, --repetitions 2147483647) or that allocates until
  // memory runs out. Each is far above what the "Scale and speed" runs use (10^6 agents,
  // degree 5, 10 s, 3 repetitions). The step count of an explicit method grows like
  // duration * rtol^(-1/order) * error_bias^(1/order), so all three are bounded.
  static constexpr NodeIndex kMaxNodes = 10'000'000;
  static constexpr double kMaxLinks = 1e8;     // nodes * degree
  static constexpr double kMaxDuration = 1e4;  // simulated seconds
  static constexpr int kMaxRepetitions = 1000;
  static constexpr double kMinRtol = 1e-14;       // ~ 50 ulp of 1: below it steps collapse
  static constexpr double kMaxErrorBias = 100.0;  // ARKODE's default is 1.5

  // Throws InputError naming the violated constraint (and the bound).
  void validate() const;
};

struct PipelineBenchReport {
  std::int64_t nodes = 0;
  std::int64_t links = 0;
  int threads = 1;              // OpenMP threads the right-hand side may use (1 without OpenMP)
  double generate_s = 0;        // graph + capacities
  double scc_s = 0;             // strongly_connected_components
  double perron_root_s = 0;     // perron_root of Z, certified relative gap <= 1e-10
  double design_weights_s = 0;  // min_norm_weights for the three loops
  double simulate_s = 0;        // simulate(), all loops, no traces recorded (0 if skipped)
  double simulated_time_s = 0;  // the simulated horizon reached (0 if skipped)
  long rhs_evaluations = 0;
  long steps = 0;
  std::int64_t peak_rss_bytes = 0;  // getrusage(RUSAGE_SELF).ru_maxrss, in bytes
};

// Throws InputError on bad options, RunFailure when a stage the later ones need fails (the
// Perron root does not converge, the simulation stops).
PipelineBenchReport run_pipeline_bench(const PipelineBenchOptions& options);

// One JSON object with the keys "nodes", "links", "threads", "generate_s", "scc_s",
// "perron_root_s", "design_weights_s", "simulate_s", "simulated_time_s", "rhs_evaluations",
// "steps", "peak_rss_bytes" (in that order).
std::string pipeline_bench_json(const PipelineBenchReport& report);

}  // namespace perron
