// perron bench: the in-memory pipeline timings as JSON.
#include "cli.hpp"
#include "perron/pipeline_bench.hpp"

namespace perron::cli {

Runner add_bench(CLI::App& app) {
  auto options = std::make_shared<PipelineBenchOptions>();
  auto& ba = *options;
  auto* bench = app.add_subcommand(
      "bench", "Time the pipeline in memory on a generated graph (JSON on stdout)");
  bench->add_option("--family", ba.family, "random, ring, feeder or small-world")
      ->capture_default_str();
  bench->add_option("--nodes", ba.nodes, "Number of agents")->capture_default_str();
  bench->add_option("--degree", ba.degree, "Out-degree")->capture_default_str();
  bench->add_option("--seed", ba.seed, "Random seed")->capture_default_str();
  bench->add_option("--duration", ba.duration, "Simulated seconds (0 skips the simulation)")
      ->capture_default_str();
  bench->add_option("--rtol", ba.rtol, "Relative tolerance")->capture_default_str();
  bench->add_option("--atol", ba.atol, "Absolute tolerance")->capture_default_str();
  bench->add_option("--repetitions", ba.repetitions, "Runs per stage (the median is reported)")
      ->capture_default_str();
  bench->add_option("--method", ba.method, "ARKODE explicit table")->capture_default_str();
  bench->add_option("--controller", ba.controller,
                    "Step-size controller: pid, pi or i (default: ARKODE's)");
  bench->add_option("--error-bias", ba.error_bias, "ARKODE error bias, >= 1 (default: ARKODE's)");
  return [bench, options]() {
    if (!*bench) return -1;
    const PipelineBenchReport report = run_pipeline_bench(*options);
    write_stdout(pipeline_bench_json(report) + "\n");
    return 0;
  };
}

}  // namespace perron::cli
