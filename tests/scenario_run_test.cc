// run_scenario (scenario_run.hpp), the pipeline of `perron simulate` and perron.simulate: it
// picks the run by the scenario's tables and adds nothing to the components it calls (the
// oracle: the same components called directly give the same texts), applies the record
// options, refuses unstable gains naming the caller's option, and reports its warnings both
// through the callback and in the result, in the same order.
#include "perron/scenario_run.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <vector>

#include "perron/error.hpp"
#include "perron/network/scenario_run.hpp"
#include "perron/report.hpp"
#include "perron/report_communication.hpp"
#include "perron/scenario_communication.hpp"
#include "perron/stability.hpp"
#include "test_paths.hpp"

namespace perron {
namespace {

const std::filesystem::path kExamples = std::filesystem::path(PERRON_SOURCE_DIR) / "examples";

Scenario paper() { return parse_scenario(paper_case_toml(), "paper_case.toml"); }

TEST(ScenarioRun, EachKindEqualsItsComponentCalledDirectly) {
  {
    const Scenario s = paper();
    const ScenarioRun run = run_scenario(s);
    ASSERT_EQ(run.kind, RunKind::kContinuous);
    const ClosedLoopModel model = scenario_model(s);
    const SimulationResult r = simulate(model, initial_state(s, model), scenario_options(s, model));
    EXPECT_EQ(run.timeseries_csv(), timeseries_csv(model, r));
    EXPECT_EQ(run.summary_json(), summary_json(s, model, r, analyze_model(model)));
  }
  {
    const Scenario s = load_scenario(kExamples / "faults/link_failure.toml");
    const ScenarioRun run = run_scenario(s);
    ASSERT_EQ(run.kind, RunKind::kAgents);
    ASSERT_TRUE(run.agents && !run.network && !run.continuous);
    const ClosedLoopModel model = scenario_model(s);
    const sim::AgentSimulationResult r =
        sim::simulate_agents(model, initial_state(s, model),
                             communication_options(s, model, scenario_options(s, model)));
    EXPECT_EQ(run.timeseries_csv(), timeseries_csv(model, r.base));
    EXPECT_EQ(run.summary_json(), summary_json(s, model, r, analyze_model(model)));
  }
  {
    const Scenario s = load_scenario(kExamples / "network/bidram_4der.toml");
    const ScenarioRun run = run_scenario(s);
    ASSERT_EQ(run.kind, RunKind::kNetwork);
    const ClosedLoopModel model = scenario_model(s);
    const network::NetworkSimulationResult r =
        network::run_network_scenario(s, model, scenario_options(s, model));
    EXPECT_EQ(run.timeseries_csv(), network::network_timeseries_csv(model, r));
    EXPECT_EQ(run.summary_json(), network::network_summary_json(s, model, r, analyze_model(model)));
    EXPECT_EQ(&run.result(), &run.network->base);
  }
}

TEST(ScenarioRun, RecordOptions) {
  RunOptions every;
  every.record_every = 2;
  const ScenarioRun a = run_scenario(paper(), every);
  EXPECT_EQ(a.result().recorded, (std::vector<NodeIndex>{0, 2}));

  RunOptions ids;
  ids.record = {"B3", "B1"};
  const ScenarioRun b = run_scenario(paper(), ids);
  EXPECT_EQ(b.result().recorded, (std::vector<NodeIndex>{2, 0}));
  EXPECT_EQ(b.scenario.record, ids.record);

  // No traces, the same summary (the objectives are tracked online).
  RunOptions none;
  none.record_none = true;
  const ScenarioRun c = run_scenario(paper(), none);
  EXPECT_TRUE(c.result().recorded.empty());
  for (const auto& row : c.result().rows) EXPECT_TRUE(row.empty());
  EXPECT_EQ(c.summary_json(), run_scenario(paper()).summary_json());

  RunOptions both = ids;
  both.record_every = 2;
  both.names.record = "record";
  both.names.record_every = "record_every";
  EXPECT_THROW(
      {
        try {
          run_scenario(paper(), both);
        } catch (const InputError& e) {
          EXPECT_STREQ(e.what(), "give record or record_every, not both");
          throw;
        }
      },
      InputError);
  RunOptions twice;
  twice.record = {"B1", "B2", "B1"};
  try {
    run_scenario(paper(), twice);
    ADD_FAILURE() << "a repeated id was accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("--record lists agent 'B1' twice"), std::string::npos);
  }
}

TEST(ScenarioRun, UnstableGainsAreRefusedUnlessAllowedAndWarnedAbout) {
  std::string text(paper_case_toml());
  const std::string from = "k_power = 4.0";
  ASSERT_NE(text.find(from), std::string::npos);
  // Below the SoC loop's second-order bound for kE = 10, T = 10 s (kP > 0.650, docs/theory.md).
  text.replace(text.find(from), from.size(), "k_power = 0.2");
  const Scenario s = parse_scenario(text, "unstable.toml");
  const ClosedLoopModel model = scenario_model(s);
  const auto why = instability_reason(analyze_model(model), s.gains);
  ASSERT_TRUE(why);  // the oracle: the stability analysis itself

  RunOptions o;
  o.names.allow_unstable = "allow_unstable=True";
  try {
    run_scenario(s, o);
    ADD_FAILURE() << "unstable gains were simulated";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(*why + "; pass allow_unstable=True to simulate anyway"),
              std::string::npos)
        << e.what();
  }
  o.allow_unstable = true;
  std::vector<std::string> seen;
  o.on_warning = [&](const std::string& w) { seen.push_back(w); };
  int samples = 0;
  o.on_sample = [&](double) { ++samples; };
  const ScenarioRun run = run_scenario(s, o);
  ASSERT_FALSE(run.warnings.empty());
  EXPECT_EQ(seen, run.warnings);
  EXPECT_EQ(run.warnings.front(), *why + " — simulating anyway (allow_unstable=True)");
  EXPECT_GT(samples, 0);
}

}  // namespace
}  // namespace perron
