// Every fault example (examples/faults/*.toml) runs from the CLI and its summary reports the
// outcome: a "communication" block with message counters, one report per event, and for the
// partition example the components and lost objectives, then re-convergence after healing.
// The same scenario gives the same output bytes with 1 and 2 OpenMP threads.
#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_support.hpp"
#include "perron/atomic_file.hpp"
#include "test_paths.hpp"

namespace perron::testing {
namespace {

class AgentExamples : public CliFixture {};

const std::filesystem::path kFaults = std::filesystem::path(PERRON_SOURCE_DIR) / "examples/faults";

TEST_F(AgentExamples, EveryFaultExampleRunsAndReportsItsOutcome) {
  int count = 0;
  for (const auto& entry : std::filesystem::directory_iterator(kFaults)) {
    if (entry.path().extension() != ".toml") continue;
    ++count;
    const std::string name = entry.path().stem().string();
    const std::string out = (dir_ / name).string();
    const CliRun r =
        perron("simulate " + entry.path().string() + " --no-plots --quiet --out " + out);
    ASSERT_EQ(r.code, 0) << name << ": " << r.err;
    const auto j = nlohmann::json::parse(read_file(out + "/summary.json"));
    ASSERT_TRUE(j.contains("communication")) << name;
    const auto& c = j["communication"];
    EXPECT_GT(c["messages"]["sent"].get<long>(), 0) << name;
    EXPECT_TRUE(c["healed"].get<bool>()) << name;
    // The last event (the recovery, or the load step) re-converges before the end. In the
    // partition and failover examples the faults before it leave objectives unmet (null).
    const auto& events = c["events"];
    ASSERT_FALSE(events.empty()) << name;
    EXPECT_FALSE(events.back()["reconverge_time"].is_null()) << name;
    EXPECT_LT(events.back()["objectives_after"]["voltage_max_abs_error"].get<double>(), 1e-3);
    if (name == "partition" || name == "leader_failover")
      EXPECT_TRUE(events.front()["reconverge_time"].is_null()) << name;
    if (name == "partition") {
      ASSERT_EQ(c["partitions"].size(), 1u);
      const auto& comps = c["partitions"][0]["components"];
      ASSERT_EQ(comps.size(), 2u);
      int trackers = 0;
      for (const auto& k : comps) trackers += k["can_track_reference"].get<bool>();
      EXPECT_EQ(trackers, 1);  // only the component with the leader B1
    }
    if (name == "bernoulli_loss") {
      const double sent = c["messages"]["sent"], lost = c["messages"]["lost"];
      EXPECT_NEAR(lost / sent, 0.3, 0.01);
    }
    if (name == "delay_50ms") {
      EXPECT_GE(c["max_age_used"].get<double>(), 0.05);
      EXPECT_GT(c["messages"]["delivered_late"].get<long>(), 0);
    }
    if (name == "leader_failover") {
      bool failover = false;
      for (const auto& e : c["events"]) failover = failover || e["kind"] == "leader_failover";
      EXPECT_TRUE(failover);
    }
  }
  EXPECT_EQ(count, 6);
}

TEST_F(AgentExamples, SameBytesForOneAndTwoThreads) {
  const std::string scenario = (kFaults / "bernoulli_loss.toml").string();
  for (const char* threads : {"1", "2"}) {
    const CliRun r =
        run(std::string("OMP_NUM_THREADS=") + threads + " " + PERRON_CLI + " simulate " + scenario +
            " --no-plots --quiet --out " + (dir_ / threads).string());
    ASSERT_EQ(r.code, 0) << r.err;
  }
  for (const char* f : {"/timeseries.csv", "/summary.json"}) {
    const std::string a = read_file((dir_ / "1").string() + f);
    EXPECT_FALSE(a.empty());
    EXPECT_EQ(a, read_file((dir_ / "2").string() + f)) << f;
  }
}

TEST_F(AgentExamples, BadCommunicationKeysAreOneLineErrors) {
  const std::string base = read_file((kFaults / "link_failure.toml").string());
  expect_input_error(
      perron("simulate " +
             file("a.toml", base + "\n[[link_override]]\nsource = \"B1\"\ntarget = \"B4\"\n") +
             " --no-plots"),
      dir_.string() + "/a.toml:", "no [[link]] from 'B1' to 'B4'");
  std::string typo = base;
  typo.replace(typo.find("period = 0.02"), 13, "perid = 0.02");
  expect_input_error(perron("simulate " + file("b.toml", typo) + " --no-plots"),
                     dir_.string() + "/b.toml:", "unknown key 'perid'");
  std::string lossy = base;
  lossy.replace(lossy.find("period = 0.02"), 13, "period = 0.02\nloss = 1.5");
  expect_input_error(perron("simulate " + file("c.toml", lossy) + " --no-plots"),
                     dir_.string() + "/c.toml:", "loss must be in [0, 1)");
}

}  // namespace
}  // namespace perron::testing
