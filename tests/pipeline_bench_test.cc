// The pipeline benchmark: a small run returns consistent fields; the stage timings are
// checked against a wall clock around the whole call (they are disjoint parts of it).
#include "perron/pipeline_bench.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <string>

#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

TEST(PipelineBench, SmallRunIsConsistent) {
  PipelineBenchOptions o;
  o.nodes = 2000;
  o.degree = 5;
  o.duration = 1.0;
  o.repetitions = 1;
  const auto t0 = std::chrono::steady_clock::now();
  const PipelineBenchReport r = run_pipeline_bench(o);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(r.nodes, 2000);
  EXPECT_EQ(r.links, 2000 * 5);
  EXPECT_GE(r.threads, 1);
  EXPECT_GT(r.steps, 0);
  EXPECT_GE(r.rhs_evaluations, r.steps);
  EXPECT_GT(r.peak_rss_bytes, 0);
  EXPECT_DOUBLE_EQ(r.simulated_time_s, 1.0);
  // With one repetition each stage time is one disjoint interval inside the call: every stage
  // does work (> 0) and together they cannot exceed the wall time around the call. A stage
  // timed in the wrong unit (ms for s) or timed twice breaks the sum.
  double sum = 0.0;
  for (double t : {r.generate_s, r.scc_s, r.perron_root_s, r.design_weights_s, r.simulate_s}) {
    EXPECT_GT(t, 0.0);
    sum += t;
  }
  EXPECT_LE(sum, wall);
  // Simulating dominates at this size; a simulate_s that did not time the simulation would
  // be far below the other stages.
  EXPECT_GT(r.simulate_s, r.scc_s);

  const auto j = nlohmann::json::parse(pipeline_bench_json(r));
  for (const char* key :
       {"nodes", "links", "threads", "generate_s", "scc_s", "perron_root_s", "design_weights_s",
        "simulate_s", "simulated_time_s", "rhs_evaluations", "steps", "peak_rss_bytes"})
    EXPECT_TRUE(j.contains(key)) << key;
  EXPECT_EQ(j.size(), 12u);
  EXPECT_EQ(j["links"].get<long>(), 10000);
  EXPECT_EQ(j["steps"].get<long>(), r.steps);
}

TEST(PipelineBench, ZeroDurationSkipsSimulation) {
  PipelineBenchOptions o;
  o.nodes = 500;
  o.degree = 3;
  o.duration = 0.0;
  o.repetitions = 2;
  const PipelineBenchReport r = run_pipeline_bench(o);
  EXPECT_EQ(r.links, 1500);
  EXPECT_EQ(r.steps, 0);
  EXPECT_EQ(r.rhs_evaluations, 0);
  EXPECT_EQ(r.simulate_s, 0.0);
  EXPECT_EQ(r.simulated_time_s, 0.0);
  EXPECT_GT(r.peak_rss_bytes, 0);
}

TEST(PipelineBench, OtherMethodsAndFamilies) {
  PipelineBenchOptions o;
  o.nodes = 300;
  o.duration = 0.5;
  o.repetitions = 1;
  o.method = "verner-8-5-6";
  EXPECT_GT(run_pipeline_bench(o).steps, 0);
  o.family = "small-world";
  o.method = "cash-karp-6-4-5";
  EXPECT_GT(run_pipeline_bench(o).steps, 0);
}

TEST(PipelineBench, RejectsBadOptions) {
  PipelineBenchOptions o;
  o.nodes = 100;
  o.repetitions = 0;
  EXPECT_THROW(run_pipeline_bench(o), InputError);
  o.repetitions = 1;
  o.duration = -1.0;
  EXPECT_THROW(run_pipeline_bench(o), InputError);
  o.duration = 1.0;
  o.method = "euler";
  EXPECT_THROW(run_pipeline_bench(o), InputError);
  o.method = "dormand-prince-7-4-5";
  o.family = "lattice";
  EXPECT_THROW(run_pipeline_bench(o), InputError);
  o.family = "random";
  o.nodes = 1;
  EXPECT_THROW(run_pipeline_bench(o), InputError);
}

// Absurd arguments used to run without end (or allocate until memory ran out); each bound is
// named in the message and the value at the bound itself is accepted by validate().
TEST(PipelineBench, BoundsNameTheLimit) {
  const auto refused = [](const PipelineBenchOptions& o, const std::string& fragment) {
    const InputError e = testing::expect_input_error([&] { o.validate(); });
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
  };
  PipelineBenchOptions o;
  o.nodes = 100;
  o.validate();
  o.duration = 1e12;
  refused(o, "duration must be in [0, 10000]");
  o.duration = PipelineBenchOptions::kMaxDuration;
  o.validate();
  o.repetitions = 2147483647;
  refused(o, "repetitions must be in [1, 1000]");
  o.repetitions = PipelineBenchOptions::kMaxRepetitions;
  o.validate();
  o.error_bias = 1e300;
  refused(o, "error_bias must be <= 100");
  o.error_bias = PipelineBenchOptions::kMaxErrorBias;
  o.validate();
  o.rtol = 1e-300;
  refused(o, "rtol must be >= 1e-14");
  o.rtol = PipelineBenchOptions::kMinRtol;
  o.validate();
  o.nodes = PipelineBenchOptions::kMaxNodes + 1;
  o.degree = 1;
  refused(o, "nodes must be <= 10000000");
  o.nodes = 1'000'000;
  o.degree = 101;
  refused(o, "nodes * degree must be <= 1e+08");
}

}  // namespace
}  // namespace perron
