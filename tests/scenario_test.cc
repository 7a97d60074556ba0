// Scenario parsing: the built-in case is the example file, fields map onto the structs, and
// every bad input names FILE:LINE.
#include "perron/scenario.hpp"

#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"

namespace perron {
namespace {

const char* kMinimal = R"(
[scenario]
name = "mini"
duration = 5.0
output_interval = 0.5

[[agent]]
id = "a"
droop_q = 0.5
inv_capacity = 0.5
leader = true

[[agent]]
id = "b"
droop_q = 0.5
inv_capacity = 0.25
kappa = 1.1

[[link]]
from = "a"
to = "b"

[[link]]
from = "b"
to = "a"
)";

TEST(Scenario, BuiltInCaseIsTheExampleFile) {
  EXPECT_EQ(read_file(std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml"),
            std::string(paper_case_toml()));
  const Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  ASSERT_EQ(s.agents.size(), 4u);
  const double kappa[] = {1.12, 1.05, 1.01, 1.1}, k[] = {0.9, 0.45, 0.8, 0.66};
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ(s.agents[static_cast<std::size_t>(i)].parameters.kappa, kappa[i]);
    EXPECT_EQ(s.agents[static_cast<std::size_t>(i)].parameters.droop_q, k[i]);
    EXPECT_EQ(s.agents[static_cast<std::size_t>(i)].parameters.inv_capacity, k[i]);
  }
  EXPECT_EQ(s.events.size(), 8u);
  EXPECT_EQ(scenario_graph(s).num_links(), 5);
}

TEST(Scenario, MinimalDefaults) {
  const Scenario s = parse_scenario(kMinimal, "mini.toml");
  EXPECT_EQ(s.name, "mini");
  EXPECT_EQ(s.agents[0].parameters.pinning_gain, 1.0);
  EXPECT_EQ(s.agents[1].parameters.pinning_gain, 0.0);
  EXPECT_EQ(s.agents[1].parameters.kappa, 1.1);
  EXPECT_FALSE(s.eigenvalue.has_value());
}

void expect_error(const std::string& text, int line, const std::string& fragment) {
  try {
    parse_scenario(text, "bad.toml");
    ADD_FAILURE() << "no error for: " << fragment;
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "bad.toml");
    EXPECT_EQ(e.line(), line) << e.what();
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
  }
}

// Replace the first occurrence of `from` in kMinimal.
std::string edit(const std::string& from, const std::string& to) {
  std::string s = kMinimal;
  const auto pos = s.find(from);
  EXPECT_NE(pos, std::string::npos);
  return s.replace(pos, from.size(), to);
}

TEST(Scenario, ErrorsNameFileAndLine) {
  expect_error(edit("duration = 5.0", "duration = "), 4, "");  // TOML syntax
  expect_error(edit("kappa = 1.1", "kapa = 1.1"), 17, "unknown key 'kapa'");
  expect_error(edit("kappa = 1.1", "kappa = -1.1"), 17, "'kappa' must be > 0");
  expect_error(edit("to = \"b\"", "to = \"c\""), 21, "unknown agent 'c'");
  expect_error(edit("id = \"b\"", "id = \"a\""), 14, "duplicate agent id 'a'");
  expect_error(edit("leader = true", "leader = false"), 7, "no leader");
  expect_error(edit("inv_capacity = 0.25\n", ""), 13, "missing required key 'inv_capacity'");
  expect_error(std::string(kMinimal) + "\n[[event]]\ntime = 9.0\nkind = \"load\"\nagent = \"a\"\n",
               28, "'time' must be in [0, duration");
  expect_error(std::string(kMinimal) + "\n[[event]]\ntime = 1.0\nkind = \"boom\"\n", 29,
               "'kind' must be");
  expect_error(std::string(kMinimal) +
                   "\n[[event]]\ntime = 1.0\nkind = \"reference\"\nagent = \"b\"\nvalue = 1.0\n",
               30, "not a leader");
  expect_error(edit("duration = 5.0", "duration = \"long\""), 4, "must be a number");
  expect_error(std::string(kMinimal) + "\n[solver]\nmethod = \"euler\"\n", 27,
               "solver.method 'euler'");
  expect_error(std::string(kMinimal) + "\n[solver]\ncontroller = \"p\"\n", 27,
               "solver.controller 'p'");
  expect_error(std::string(kMinimal) + "\n[solver]\nerror_bias = 0.5\n", 27,
               "solver.error_bias must be >= 1");
}

TEST(Scenario, DuplicateLinkNamesItsLine) {
  const Scenario s =
      parse_scenario(std::string(kMinimal) + "\n[[link]]\nfrom = \"a\"\nto = \"b\"\n", "dup.toml");
  try {
    scenario_graph(s);
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_EQ(e.line(), 27);
    EXPECT_NE(std::string(e.what()).find("duplicate link a -> b"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace perron
