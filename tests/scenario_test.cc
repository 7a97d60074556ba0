// Scenario parsing: the built-in case is the example file, fields map onto the structs, and
// every bad input names FILE:LINE.
#include "perron/scenario.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/generators.hpp"
#include "perron/graph_io.hpp"
#include "test_paths.hpp"
#include "test_support.hpp"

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

namespace perron {
namespace {

namespace fs = std::filesystem;

// A scenario with [graph] agents/edges files in a fresh directory.
class ScenarioFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("perron-scenario-" + std::to_string(::getpid()) + "-" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string write(const std::string& name, const std::string& text) {
    std::ofstream(dir_ / name, std::ios::binary) << text;
    return (dir_ / name).string();
  }
  Scenario load(const std::string& agents, const std::string& edges) {
    write("agents.csv", agents);
    write("edges.csv", edges);
    return load_scenario(
        write("s.toml", "[graph]\nagents = \"agents.csv\"\nedges = \"edges.csv\"\n"));
  }
  fs::path dir_;
};

const std::string kHeader = "id,kappa,droop_q,inv_capacity,soc0,p0,q0,v0,leader\n";
const std::string kRows = "a,1,0.5,0.5,0.5,0,0,1,1\nb,1,0.5,0.5,0.5,0,0,1,0\n";
const std::string kEdges = "source,target\na,b\nb,a\n";

// A message quoting an input must hold no raw control byte.
void expect_printable(const std::string& text) {
  for (const char c : text) {
    const auto u = static_cast<unsigned char>(c);
    EXPECT_FALSE(u < 0x20 || u == 0x7f) << "raw byte " << int(u) << " in: " << printable(text);
  }
}

// Ids with a newline, a CR, NUL, ESC or a C1 control used to pass and then break the rows of
// timeseries.csv; they are refused where they are read, at their line.
TEST(Scenario, ControlCharactersInTomlIdsAreRefused) {
  for (const char* id : {"a\\nb", "a\\rb", "a\\u0000b", "\\u001b[31m", "a\\u007f", "a\\u0085"}) {
    std::string text = kMinimal;
    text.replace(text.find("id = \"b\""), 8, std::string("id = \"") + id + "\"");
    try {
      parse_scenario(text, "ids.toml");
      ADD_FAILURE() << "accepted id " << id;
    } catch (const InputError& e) {
      EXPECT_EQ(e.line(), 14) << e.what();
      EXPECT_NE(std::string(e.what()).find("control character"), std::string::npos) << e.what();
      expect_printable(e.what());
    }
  }
  // Printable non-ASCII ids stay valid.
  std::string text = kMinimal;
  text.replace(text.find("id = \"b\""), 8, "id = \"bätterie-ü\"");
  text.replace(text.find("to = \"b\""), 8, "to = \"bätterie-ü\"");
  text.replace(text.find("from = \"b\""), 10, "from = \"bätterie-ü\"");
  EXPECT_EQ(parse_scenario(text, "ok.toml").agents[1].id, "bätterie-ü");
}

TEST_F(ScenarioFiles, ControlCharactersInAgentsCsvIdsAreRefused) {
  for (const std::string id :
       {std::string("a\rb"), std::string("a\0b", 3), std::string("\x1b[2J")}) {
    try {
      load(kHeader + kRows + id + ",1,0.5,0.5,0.5,0,0,1,0\n", kEdges);
      ADD_FAILURE() << "accepted id " << printable(id);
    } catch (const InputError& e) {
      EXPECT_EQ(e.file(), (dir_ / "agents.csv").string());
      EXPECT_EQ(e.line(), 4) << e.what();
      EXPECT_NE(std::string(e.what()).find("control character"), std::string::npos) << e.what();
      expect_printable(e.what());
    }
  }
}

// The other readers accept a UTF-8 BOM; agents.csv used to refuse it ("header must be ...").
TEST_F(ScenarioFiles, AgentsCsvAcceptsAUtf8Bom) {
  const Scenario s = load("\xEF\xBB\xBF" + kHeader + kRows, kEdges);
  ASSERT_EQ(s.agents.size(), 2u);
  EXPECT_EQ(s.agents[0].id, "a");
  EXPECT_EQ(s.agents[1].line, 3);
}

TEST_F(ScenarioFiles, UnknownAgentInEdgesFileNamesItsLine) {
  try {
    load(kHeader + kRows, "source,target\na,b\nb,a\n\nb, zz\n");
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), (dir_ / "edges.csv").string());
    EXPECT_EQ(e.line(), 5) << e.what();
    EXPECT_NE(std::string(e.what()).find("unknown agent 'zz'"), std::string::npos) << e.what();
  }
}

TEST(Scenario, ReferenceOnAFollowerIsRefused) {
  expect_error(edit("kappa = 1.1", "kappa = 1.1\nreference = 1.02"), 18, "needs 'leader = true'");
  // On a leader it is the leader's own reference.
  EXPECT_EQ(parse_scenario(edit("leader = true", "leader = true\nreference = 1.02"), "ok.toml")
                .agents[0]
                .parameters.reference,
            1.02);
}

// Finite but extreme values made the weight design produce 0 or inf and were blamed on "weight
// of link ..." without a line; they are blamed on the agent, at its line.
TEST(Scenario, ExtremeValuesAreBlamedOnTheAgentsLine) {
  expect_error(edit("kappa = 1.1", "kappa = 1.1e154"), 13, "agent 'b': target kappa = 1.1e+154");
  expect_error(edit("droop_q = 0.5", "droop_q = 1e-320"), 7, "agent 'a': target 1/droop_q = inf");
  expect_error(edit("inv_capacity = 0.25", "inv_capacity = 1e155"), 13,
               "agent 'b': target 1/inv_capacity = 1e-155");
  // Each value inside its own bound sqrt(DBL_MAX / n), but together they make agent 'a''s
  // smallest weight underflow (w = v_a v_b / s_a with s_a = 8.1e307): the design refuses it, and
  // the error still carries agent 'a''s line in the scenario file.
  const Scenario s = parse_scenario(edit("kappa = 1.1", "kappa = 9e153"), "ok.toml");
  const InputError e = testing::expect_input_error([&] { scenario_model(s); });
  EXPECT_EQ(e.file(), "ok.toml");
  EXPECT_EQ(e.line(), s.agents[0].line);
  EXPECT_NE(std::string(e.what()).find("agent 'a'"), std::string::npos) << e.what();
}

TEST_F(ScenarioFiles, ExtremeValuesInAgentsCsvNameItsLine) {
  try {
    load(kHeader + kRows + "c,1,1e-320,0.5,0.5,0,0,1,0\n", "source,target\na,b\nb,c\nc,a\n");
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), (dir_ / "agents.csv").string());
    EXPECT_EQ(e.line(), 4) << e.what();
    EXPECT_NE(std::string(e.what()).find("agent 'c'"), std::string::npos) << e.what();
  }
}

// AgentSpec::line and EventSpec::line were written and never read: errors the model raises
// for one agent or one event now carry its line.
TEST(Scenario, ModelErrorsCarryTheAgentsAndTheEventsLine) {
  Scenario s = parse_scenario(kMinimal, "mini.toml");
  s.agents[1].parameters.kappa = -1.0;  // as a program building a Scenario might
  try {
    scenario_model(s);
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "mini.toml");
    EXPECT_EQ(e.line(), 13) << e.what();
    EXPECT_NE(std::string(e.what()).find("kappa"), std::string::npos) << e.what();
  }
  s = parse_scenario(std::string(kMinimal) +
                         "\n[[event]]\ntime = 1.0\nkind = \"load\"\nagent = \"a\"\ndP = 0.1\n"
                         "\n[[event]]\ntime = 2.0\nkind = \"load\"\nagent = \"b\"\ndQ = 0.1\n",
                     "mini.toml");
  const ClosedLoopModel model = scenario_model(s);
  EXPECT_EQ(scenario_options(s, model).events.size(), 2u);
  s.events[1].event.dQ = std::numeric_limits<double>::quiet_NaN();
  try {
    scenario_options(s, model);
    ADD_FAILURE();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "mini.toml");
    EXPECT_EQ(e.line(), 33) << e.what();
    EXPECT_NE(std::string(e.what()).find("[[event]]"), std::string::npos) << e.what();
  }
}

TEST(Scenario, RecordListingAnAgentTwiceIsRefused) {
  expect_error(std::string(kMinimal) + "\n[output]\nrecord = [\"a\", \"b\",\n  \"a\"]\n", 29,
               "listed twice");
  EXPECT_EQ(
      parse_scenario(std::string(kMinimal) + "\n[output]\nrecord = [\"b\", \"a\"]\n", "ok").record,
      (std::vector<std::string>{"b", "a"}));
}

TEST(Scenario, SampleLimitNamesTheCount) {
  expect_error(edit("output_interval = 0.5", "output_interval = 1e-7"), 5,
               "duration / output_interval = 50000000 exceeds 1e+07");
}

}  // namespace
}  // namespace perron

namespace perron {
namespace {

// Field-by-field equality of two scenarios (links compared by the ids they join, since an
// edge list read back orders agents by first appearance).
void expect_same_scenario(const Scenario& a, const Scenario& b) {
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.duration, b.duration);
  EXPECT_EQ(a.output_interval, b.output_interval);
  EXPECT_EQ(a.settling_tolerance, b.settling_tolerance);
  EXPECT_EQ(a.reference_voltage, b.reference_voltage);
  ASSERT_EQ(a.agents.size(), b.agents.size());
  for (std::size_t i = 0; i < a.agents.size(); ++i) {
    const AgentSpec &x = a.agents[i], &y = b.agents[i];
    EXPECT_EQ(x.id, y.id);
    EXPECT_EQ(x.leader, y.leader) << x.id;
    EXPECT_EQ(x.parameters.kappa, y.parameters.kappa) << x.id;
    EXPECT_EQ(x.parameters.droop_q, y.parameters.droop_q) << x.id;
    EXPECT_EQ(x.parameters.inv_capacity, y.parameters.inv_capacity) << x.id;
    EXPECT_EQ(x.parameters.pinning_gain, y.parameters.pinning_gain) << x.id;
    EXPECT_EQ(x.parameters.reference, y.parameters.reference) << x.id;
    EXPECT_EQ(x.soc0, y.soc0) << x.id;
    EXPECT_EQ(x.p0, y.p0) << x.id;
    EXPECT_EQ(x.q0, y.q0) << x.id;
    EXPECT_EQ(x.v0, y.v0) << x.id;
  }
  const auto joined = [](const Scenario& s) {
    std::set<std::pair<std::string, std::string>> out;
    for (const Link& l : s.links)
      out.insert({s.agents[static_cast<std::size_t>(l.source)].id,
                  s.agents[static_cast<std::size_t>(l.target)].id});
    return out;
  };
  EXPECT_EQ(joined(a), joined(b));
  EXPECT_EQ(a.links.size(), b.links.size());
  const ControlGains &g = a.gains, &h = b.gains;
  EXPECT_EQ(g.k_voltage, h.k_voltage);
  EXPECT_EQ(g.k_reactive, h.k_reactive);
  EXPECT_EQ(g.k_power, h.k_power);
  EXPECT_EQ(g.k_energy, h.k_energy);
  EXPECT_EQ(g.time_scale, h.time_scale);
  EXPECT_EQ(g.soc_reference, h.soc_reference);
  EXPECT_EQ(a.eigenvalue, b.eigenvalue);
  EXPECT_EQ(a.solver.rtol, b.solver.rtol);
  EXPECT_EQ(a.solver.atol, b.solver.atol);
  EXPECT_EQ(a.solver.method, b.solver.method);
  EXPECT_EQ(a.solver.max_steps, b.solver.max_steps);
  EXPECT_EQ(a.solver.controller, b.solver.controller);
  EXPECT_EQ(a.solver.error_bias, b.solver.error_bias);
  ASSERT_EQ(a.events.size(), b.events.size());
  for (std::size_t k = 0; k < a.events.size(); ++k) {
    const Event &e = a.events[k].event, &f = b.events[k].event;
    EXPECT_EQ(e.time, f.time) << k;
    EXPECT_EQ(e.kind, f.kind) << k;
    EXPECT_EQ(e.agent, f.agent) << k;
    EXPECT_EQ(e.dP, f.dP) << k;
    EXPECT_EQ(e.dQ, f.dQ) << k;
    EXPECT_EQ(e.value, f.value) << k;
  }
  EXPECT_EQ(a.record, b.record);
}

// Writes the scenario's three files into `dir` and reads them back.
Scenario write_and_load(const Scenario& s, const fs::path& dir, const std::string& comment) {
  fs::create_directories(dir);
  write_edge_csv(dir / "edges.csv", scenario_graph(s));
  write_file_atomic(dir / "agents.csv", agents_csv(s.agents, s.reference_voltage));
  write_file_atomic(dir / "scenario.toml", scenario_toml(s, "agents.csv", "edges.csv", comment));
  return load_scenario(dir / "scenario.toml");
}

TEST_F(ScenarioFiles, ScenarioTomlReadsBackToTheSameValues) {
  // Every optional field set, values that have no short decimal form, a name that needs
  // escaping, both event kinds (one reference event for every leader).
  Scenario s = parse_scenario(paper_case_toml(), "paper_case.toml");
  s.name = "a \"quoted\" \\ name\nwith a newline";
  s.duration = 81.3;
  s.output_interval = 0.1;
  s.settling_tolerance = 1.0 / 3.0;
  s.gains.soc_reference = 0.7;
  s.gains.time_scale = 1e-3 / 7.0;
  s.eigenvalue = 2.0 / 3.0;
  s.solver.controller = "pi";
  s.solver.error_bias = 1.5;
  s.solver.max_steps = 12345;
  EventSpec all;
  all.event.time = 0.3;
  all.event.kind = EventKind::kReference;
  all.event.value = 1.0 + 1e-15;
  s.events.insert(s.events.begin(), all);
  s.record = {"B3", "B1"};
  for (AgentSpec& a : s.agents) a.soc0 = std::nextafter(a.soc0, 2.0);
  const Scenario back = write_and_load(s, dir_, "a comment\nwith a newline");
  expect_same_scenario(s, back);
  // The comment stays one line.
  const std::string text = read_file(dir_ / "scenario.toml");
  EXPECT_EQ(text.rfind("# a comment\\x0awith a newline\n[scenario]\n", 0), 0u) << text;
  // Deterministic bytes.
  EXPECT_EQ(text, scenario_toml(s, "agents.csv", "edges.csv", "a comment\nwith a newline"));
}

TEST(Scenario, AgentsCsvRefusesWhatItCannotExpress) {
  Scenario s = parse_scenario(kMinimal, "mini.toml");
  EXPECT_NO_THROW(agents_csv(s.agents, s.reference_voltage));
  s.agents[0].parameters.pinning_gain = 2.0;
  testing::expect_input_error([&] { agents_csv(s.agents, s.reference_voltage); });
  s.agents[0].parameters.pinning_gain = 1.0;
  s.agents[1].id = "b\nc";
  testing::expect_input_error([&] { agents_csv(s.agents, s.reference_voltage); });
}

// The generated fleet (what `perron generate --scenario` writes) reads back to the same values.
TEST_F(ScenarioFiles, GeneratedFleetReadsBackToTheSameValues) {
  GeneratorOptions opt;
  opt.family = GraphFamily::kSmallWorld;
  opt.nodes = 120;
  opt.degree = 4;
  opt.seed = 11;
  const Graph graph = generate_graph(opt);
  const Scenario fleet =
      generated_fleet(graph, generate_capacities(graph.num_nodes(), 11), 11, 30.0, "sw-120");
  EXPECT_EQ(fleet.agents.size(), 120u);
  EXPECT_EQ(std::count_if(fleet.agents.begin(), fleet.agents.end(),
                          [](const AgentSpec& a) { return a.leader; }),
            3);  // agents 0, 50, 100
  EXPECT_EQ(fleet.output_interval, 0.3);
  for (const AgentSpec& a : fleet.agents) {
    EXPECT_GE(a.parameters.kappa, 0.95);
    EXPECT_LE(a.parameters.kappa, 1.05);
    EXPECT_GE(a.soc0, 0.5);
    EXPECT_LE(a.soc0, 0.9);
    EXPECT_EQ(a.parameters.droop_q, a.parameters.inv_capacity);
  }
  expect_same_scenario(fleet, write_and_load(fleet, dir_, "generated"));
}

// The gains have one home: the paper's file, generated fleets and the bench agree with it.
TEST(Scenario, PaperCaseCarriesTheFleetGains) {
  const ControlGains g = parse_scenario(paper_case_toml(), "paper_case.toml").gains,
                     f = fleet_gains();
  EXPECT_EQ(g.k_voltage, f.k_voltage);
  EXPECT_EQ(g.k_reactive, f.k_reactive);
  EXPECT_EQ(g.k_power, f.k_power);
  EXPECT_EQ(g.k_energy, f.k_energy);
  EXPECT_EQ(g.time_scale, f.time_scale);
  EXPECT_EQ(g.soc_reference, f.soc_reference);
}

}  // namespace
}  // namespace perron

namespace perron {
namespace {

// Defaults the README states: a leader with its own `reference` still starts at v0, whose
// default is [grid] reference_voltage (not the leader's reference), with V(0) = v0 exactly
// through Vn(0) = v0 + droop_q q0; dP and dQ of a load event default to 0.
TEST(Scenario, DocumentedDefaultsOfV0AndLoadSteps) {
  std::string text = edit("leader = true", "leader = true\nreference = 1.03\nq0 = 0.2");
  text = "[grid]\nreference_voltage = 0.99\n" + text +
         "\n[[event]]\ntime = 1.0\nkind = \"load\"\nagent = \"b\"\n";
  const Scenario s = parse_scenario(text, "d.toml");
  EXPECT_EQ(s.agents[0].parameters.reference, 1.03);
  EXPECT_EQ(s.agents[0].v0, 0.99);
  EXPECT_EQ(s.agents[1].v0, 0.99);
  const ClosedLoopModel model = scenario_model(s);
  const std::vector<double> x0 = initial_state(s, model);
  const std::size_t n = 2;
  for (std::size_t i = 0; i < n; ++i)  // V = Vn - KQ Q at t = 0
    EXPECT_DOUBLE_EQ(x0[i] - s.agents[i].parameters.droop_q * x0[n + i], 0.99);
  ASSERT_EQ(s.events.size(), 1u);
  EXPECT_EQ(s.events[0].event.dP, 0.0);
  EXPECT_EQ(s.events[0].event.dQ, 0.0);
}

}  // namespace
}  // namespace perron
