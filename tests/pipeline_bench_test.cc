// The pipeline benchmark: a small run returns consistent fields (no timing assertions).
#include "perron/pipeline_bench.hpp"

#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "perron/error.hpp"

namespace perron {
namespace {

TEST(PipelineBench, SmallRunIsConsistent) {
  PipelineBenchOptions o;
  o.nodes = 2000;
  o.degree = 5;
  o.duration = 1.0;
  o.repetitions = 1;
  const PipelineBenchReport r = run_pipeline_bench(o);
  EXPECT_EQ(r.nodes, 2000);
  EXPECT_EQ(r.links, 2000 * 5);
  EXPECT_GE(r.threads, 1);
  EXPECT_GT(r.steps, 0);
  EXPECT_GE(r.rhs_evaluations, r.steps);
  EXPECT_GT(r.peak_rss_bytes, 0);
  EXPECT_DOUBLE_EQ(r.simulated_time_s, 1.0);
  for (double t : {r.generate_s, r.scc_s, r.perron_root_s, r.design_weights_s, r.simulate_s})
    EXPECT_GE(t, 0.0);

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

}  // namespace
}  // namespace perron
