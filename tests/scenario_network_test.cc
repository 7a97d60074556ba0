// The network tables of a scenario file (src/scenario_network.cc): SI -> p.u. conversion
// checked through the physics it must preserve (the droop laws and the impedance loads in SI
// units at the solved power flow), the p.u. and SI forms of one network giving one solution,
// and every kind of bad input refused with the offending table's FILE:LINE.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <complex>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <numbers>
#include <string>

#include "cli_support.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/network/powerflow.hpp"
#include "perron/scenario.hpp"
#include "test_paths.hpp"

namespace perron {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

// Two agents on a 3-bus islanded feeder, SI units. Lines are counted in the tests below, so
// the layout of this text matters: each table header is on the line noted at its right.
constexpr std::string_view kAgents = R"(
[[agent]]
id = "A"
kappa = 1.0
droop_q = 1.0
inv_capacity = 1.0
leader = true

[[agent]]
id = "B"
kappa = 1.0
droop_q = 2.0
inv_capacity = 2.0

[[link]]
from = "A"
to = "B"

[[link]]
from = "B"
to = "A"
)";

std::string si_network(std::string_view extra = "") {
  return std::string(kAgents) + R"(
[plant]
model = "network"

[network]
mode = "islanded"
frequency = 50.0
units = "si"
base_voltage = 400.0
base_power = 2e4

[[bus]]
id = "1"

[[bus]]
id = "2"

[[bus]]
id = "3"

[[line]]
from = "1"
to = "2"
r = 0.2
x = 0.3

[[line]]
from = "2"
to = "3"
r = 0.1
x = 0.25

[[load]]
bus = "2"
model = "impedance"
r = 8.0
x = 3.0

[[load]]
bus = "3"
model = "power"
p = 6000.0
q = 2000.0

[[inverter]]
agent = "A"
bus = "1"
r = 0.04
x = 0.15
droop_p = 1e-4
droop_q = 1.2e-3
filter_cutoff = 31.4
capacity_kwh = 20.0

[[inverter]]
agent = "B"
bus = "3"
r = 0.05
x = 0.2
droop_p = 2e-4
droop_q = 2.0e-3
filter_cutoff = 31.4
capacity_kwh = 10.0
v_set = 404.0
)" + std::string(extra);
}

// The line of the first occurrence of `needle` in `text` (1-based).
int line_of(const std::string& text, std::string_view needle) {
  const auto at = text.find(needle);
  EXPECT_NE(at, std::string::npos) << needle;
  return 1 + static_cast<int>(std::count(text.begin(), text.begin() + at, '\n'));
}

network::PowerFlowResult solve(const Scenario& s) {
  const network::Network net(*s.network);
  return network::solve_power_flow(net);
}

TEST(ScenarioNetwork, SiValuesKeepTheirPhysicalMeaning) {
  // At the islanded droop equilibrium, in SI units: every inverter obeys
  //     omega_0 - omega = m_i P_i  [rad/s, W]  and  E_i = V_set,i - n_i Q_i  [V, var],
  // the impedance load draws |V|^2 R / (R^2 + X^2) and the constant-power load its p, q, and
  // the inverters supply the loads plus the losses.
  const Scenario s = parse_scenario(si_network(), "net.toml");
  ASSERT_TRUE(s.network);
  EXPECT_EQ(s.plant, PlantModel::kNetwork);
  const network::PowerFlowResult r = solve(s);
  ASSERT_TRUE(r.converged) << r.reason;
  ASSERT_EQ(r.inverters.size(), 2u);
  const double w0 = 2 * std::numbers::pi * 50.0, w = 2 * std::numbers::pi * r.frequency_hz;
  const double m[] = {1e-4, 2e-4}, n[] = {1.2e-3, 2.0e-3}, vset[] = {400.0, 404.0};
  for (int j = 0; j < 2; ++j) {
    EXPECT_NEAR(w0 - w, m[j] * r.inverters[j].p, 1e-9 * w0) << j;
    EXPECT_NEAR(r.inverters[j].internal_voltage, vset[j] - n[j] * r.inverters[j].q, 1e-8 * 400)
        << j;
  }
  EXPECT_GT(w0 - w, 0.0);  // the droops carry the load: the frequency sags
  const double v2 = r.buses[1].vm;
  const double load_p = v2 * v2 * 8.0 / (64.0 + 9.0) + 6000.0;
  const double load_q = v2 * v2 * 3.0 / (64.0 + 9.0) + 2000.0;
  EXPECT_NEAR(r.load.p, load_p, 1e-8 * load_p);
  EXPECT_NEAR(r.load.q, load_q, 1e-8 * load_q);
  EXPECT_NEAR(r.inverters[0].p + r.inverters[1].p, r.load.p + r.losses.p, 1e-8 * load_p);
  EXPECT_NEAR(r.inverters[0].q + r.inverters[1].q, r.load.q + r.losses.q, 1e-8 * load_p);
  // The dynamics keys are carried through unchanged.
  EXPECT_EQ(s.network->inverters[0].filter_cutoff, 31.4);
  EXPECT_EQ(s.network->inverters[1].capacity_kwh, 10.0);
}

TEST(ScenarioNetwork, PerUnitAndSiFormsGiveOneSolution) {
  // The same network written in p.u. by hand (Z_base = 400^2 / 2e4 = 8 ohm, S_base = 2e4 VA,
  // omega_0 = 100 pi, V_base = 400 V; impedance load z = (8 + 3j)/8 -> S = 1 / conj(z)).
  std::string pu = si_network();
  const auto replace = [&](std::string_view from, std::string_view to) {
    const auto at = pu.find(from);
    ASSERT_NE(at, std::string::npos) << from;
    pu.replace(at, from.size(), to);
  };
  const double zb = 8.0, sb = 2e4, w0 = 100 * std::numbers::pi;
  const auto num = [](double v) { return format_number(v); };
  replace("units = \"si\"", "units = \"pu\"");
  replace("r = 0.2\nx = 0.3", "r = " + num(0.2 / zb) + "\nx = " + num(0.3 / zb));
  replace("r = 0.1\nx = 0.25", "r = " + num(0.1 / zb) + "\nx = " + num(0.25 / zb));
  replace("r = 8.0\nx = 3.0", "r = 1.0\nx = 0.375");
  replace("p = 6000.0\nq = 2000.0", "p = 0.3\nq = 0.1");
  replace("r = 0.04\nx = 0.15\ndroop_p = 1e-4\ndroop_q = 1.2e-3",
          "r = 0.005\nx = " + num(0.15 / zb) + "\ndroop_p = " + num(1e-4 * sb / w0) +
              "\ndroop_q = " + num(1.2e-3 * sb / 400));
  replace("r = 0.05\nx = 0.2\ndroop_p = 2e-4\ndroop_q = 2.0e-3",
          "r = " + num(0.05 / zb) + "\nx = 0.025\ndroop_p = " + num(2e-4 * sb / w0) +
              "\ndroop_q = " + num(2e-3 * sb / 400));
  replace("v_set = 404.0", "v_set = 1.01");
  const network::PowerFlowResult a = solve(parse_scenario(si_network(), "si.toml"));
  const network::PowerFlowResult b = solve(parse_scenario(pu, "pu.toml"));
  ASSERT_TRUE(a.converged && b.converged);
  for (std::size_t i = 0; i < a.buses.size(); ++i) {
    EXPECT_NEAR(a.buses[i].vm_pu, b.buses[i].vm_pu, 1e-12);
    EXPECT_NEAR(a.buses[i].va_deg, b.buses[i].va_deg, 1e-10);
  }
  EXPECT_NEAR(a.frequency_hz, b.frequency_hz, 1e-12);
  EXPECT_NEAR(a.losses.p, b.losses.p, 1e-8);
}

TEST(ScenarioNetwork, InvertersFollowTheAgentsOrder) {
  // [[inverter]] tables in the other order: inverter i is still agent i's.
  std::string text = si_network();
  const auto a = text.find("[[inverter]]\nagent = \"A\"");
  const auto b = text.find("[[inverter]]\nagent = \"B\"");
  const std::string inv_a = text.substr(a, b - a);
  text.erase(a, b - a);
  text += "\n" + inv_a;
  const Scenario s = parse_scenario(text, "net.toml");
  ASSERT_EQ(s.network->inverters.size(), 2u);
  EXPECT_EQ(s.network->inverters[0].agent, "A");
  EXPECT_EQ(s.network->inverters[1].agent, "B");
}

TEST(ScenarioNetwork, AbstractPlantKeepsTheNetworkForThePowerFlow) {
  std::string text = si_network();
  text.replace(text.find("model = \"network\""), 17, "model = \"abstract\"");
  const Scenario s = parse_scenario(text, "net.toml");
  EXPECT_EQ(s.plant, PlantModel::kAbstract);
  ASSERT_TRUE(s.network);
  // Without network tables, nothing changes.
  const Scenario plain = parse_scenario(std::string(kAgents), "plain.toml");
  EXPECT_FALSE(plain.network);
  EXPECT_EQ(plain.plant, PlantModel::kAbstract);
  EXPECT_TRUE(plain.secondary);
  EXPECT_FALSE(
      parse_scenario(std::string(kAgents) + "[control]\nsecondary = false\n", "s.toml").secondary);
}

TEST(ScenarioNetwork, GridConnectedUsesThePcc) {
  std::string text = si_network("");
  text.replace(text.find("mode = \"islanded\""), 17, "mode = \"grid-connected\"\npcc = \"2\"");
  const Scenario s = parse_scenario(text, "net.toml");
  EXPECT_EQ(s.network->slack, 1);
  const network::PowerFlowResult r = solve(s);
  ASSERT_TRUE(r.converged) << r.reason;
  EXPECT_DOUBLE_EQ(r.buses[1].vm_pu, 1.0);
  EXPECT_DOUBLE_EQ(r.frequency_hz, 50.0);
  // Grid-connected droops hold their power set points (0 W here).
  for (const auto& v : r.inverters) EXPECT_NEAR(v.p, 0.0, 1e-6);
}

// One bad input: the text after `edit` and the table its error must name.
struct BadCase {
  const char* what;
  std::string text;
  std::string located_at;  // text whose line the error carries
  std::string fragment;    // in the message
};

std::vector<BadCase> bad_cases() {
  const auto edit = [](std::string_view from, std::string_view to) {
    std::string t = si_network();
    const auto at = t.find(from);
    EXPECT_NE(at, std::string::npos) << from;
    t.replace(at, from.size(), to);
    return t;
  };
  std::vector<BadCase> cases;
  cases.push_back({"bus no line reaches", si_network("\n[[bus]]\nid = \"9\"\n"), "id = \"9\"",
                   "bus 9 is not reached by any line"});
  cases.push_back({"line to an unknown bus",
                   edit("from = \"2\"\nto = \"3\"", "from = \"2\"\nto = \"7\""), "to = \"7\"",
                   "unknown bus '7'"});
  cases.push_back({"zero impedance", edit("r = 0.1\nx = 0.25", "r = 0.0\nx = 0.0"),
                   "r = 0.0\nx = 0.0", "zero impedance"});
  cases.push_back({"negative impedance", edit("r = 0.1\nx = 0.25", "r = -0.1\nx = 0.25"),
                   "r = -0.1", "negative impedance"});
  cases.push_back({"island without an inverter",
                   si_network("\n[[bus]]\nid = \"8\"\n\n[[bus]]\nid = \"9\"\n\n[[line]]\nfrom = "
                              "\"8\"\nto = \"9\"\nr = 1.0\nx = 1.0\n"),
                   "id = \"8\"", "island without an inverter"});
  cases.push_back({"inverter on an unknown bus",
                   edit("agent = \"B\"\nbus = \"3\"", "agent = \"B\"\nbus = \"5\""), "bus = \"5\"",
                   "unknown bus '5'"});
  cases.push_back({"inverter of an unknown agent",
                   edit("agent = \"B\"\nbus = \"3\"", "agent = \"C\"\nbus = \"3\""),
                   "agent = \"C\"", "unknown agent 'C'"});
  cases.push_back({"unknown key", edit("r = 8.0\nx = 3.0", "r = 8.0\nx = 3.0\nc = 1.0"), "c = 1.0",
                   "unknown key 'c'"});
  cases.push_back({"negative load resistance", edit("r = 8.0\nx = 3.0", "r = -8.0\nx = 3.0"),
                   "r = -8.0", "impedance load must have r >= 0"});
  cases.push_back({"bad load model", edit("model = \"power\"", "model = \"constant\""),
                   "model = \"constant\"", "'model' must be"});
  cases.push_back({"bad units", edit("units = \"si\"", "units = \"ohm\""), "units = \"ohm\"",
                   "'units' must be \"si\" or \"pu\""});
  cases.push_back(
      {"missing mode", edit("mode = \"islanded\"\n", ""), "[network]", "'mode' must be"});
  cases.push_back({"negative droop", edit("droop_p = 2e-4", "droop_p = -2e-4"), "droop_p = -2e-4",
                   "'droop_p' must be > 0"});
  cases.push_back({"agent without an inverter",
                   edit("[[inverter]]\nagent = \"B\"", "[[inverter]]\nagent = \"A\""),
                   "agent = \"A\"\nbus = \"3\"", "agent 'A' already has an inverter"});
  cases.push_back({"missing dynamics", edit("filter_cutoff = 31.4\ncapacity_kwh = 10.0\n", ""),
                   "agent = \"B\"\nbus", "missing required key 'filter_cutoff'"});
  cases.push_back({"efficiency out of range", si_network("efficiency = 1.5\n"), "efficiency = 1.5",
                   "'efficiency' must be in (0, 1]"});
  cases.push_back({"pcc when islanded", edit("units = \"si\"", "units = \"si\"\npcc = \"1\""),
                   "pcc = \"1\"", "'pcc'"});
  return cases;
}

TEST(ScenarioNetwork, BadInputNamesTheOffendingTable) {
  for (const BadCase& c : bad_cases()) {
    try {
      (void)parse_scenario(c.text, "bad.toml");
      ADD_FAILURE() << c.what << ": accepted";
    } catch (const InputError& e) {
      EXPECT_EQ(e.file(), "bad.toml") << c.what;
      // The error names the table that holds the offending key (its header or the key's
      // line, whichever the check can point at).
      const int at = line_of(c.text, c.located_at);
      const std::string header = c.text.substr(0, c.text.find(c.located_at));
      const int table =
          1 +
          static_cast<int>(std::count(header.begin(), header.begin() + header.rfind("\n["), '\n')) +
          1;
      EXPECT_TRUE(e.line() == at || e.line() == table)
          << c.what << ": line " << e.line() << ", expected " << at << " or " << table << ": "
          << e.what();
      EXPECT_NE(std::string(e.what()).find(c.fragment), std::string::npos)
          << c.what << ": " << e.what();
    }
  }
}

TEST(ScenarioNetwork, AgentWithoutInverterNamesTheAgent) {
  std::string text = si_network();
  const auto at = text.find("[[inverter]]\nagent = \"B\"");
  text.erase(at);
  try {
    (void)parse_scenario(text, "bad.toml");
    ADD_FAILURE() << "accepted";
  } catch (const InputError& e) {
    EXPECT_EQ(e.line(), line_of(text, "id = \"B\"") - 1);  // the [[agent]] header of B
    EXPECT_NE(std::string(e.what()).find("agent 'B' has no [[inverter]]"), std::string::npos);
  }
}

TEST(ScenarioNetwork, NetworkPlantNeedsANetwork) {
  EXPECT_THROW(parse_scenario(std::string(kAgents) + "[plant]\nmodel = \"network\"\n", "p.toml"),
               InputError);
  EXPECT_THROW(parse_scenario(std::string(kAgents) + "[plant]\nmodel = \"dc\"\n", "p.toml"),
               InputError);
  EXPECT_THROW(parse_scenario(std::string(kAgents) + "[[bus]]\nid = \"1\"\n", "p.toml"),
               InputError);
}

TEST(ScenarioNetwork, ScenarioTomlKeepsSecondaryAndRefusesNetworks) {
  const fs::path dir = fs::temp_directory_path() / ("perron-sn-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const Scenario s =
      parse_scenario(std::string(kAgents) + "[control]\nsecondary = false\n", "s.toml");
  write_edge_csv(dir / "edges.csv", scenario_graph(s));
  write_file_atomic(dir / "agents.csv", agents_csv(s.agents, s.reference_voltage));
  write_file_atomic(dir / "scenario.toml", scenario_toml(s, "agents.csv", "edges.csv"));
  EXPECT_FALSE(load_scenario(dir / "scenario.toml").secondary);
  fs::remove_all(dir);
  // No writer for the network tables: refused, not dropped.
  EXPECT_THROW(scenario_toml(parse_scenario(si_network(), "n.toml"), "a.csv", "e.csv"), InputError);
}

#ifdef PERRON_CLI
class ScenarioNetworkCli : public testing::CliFixture {};

TEST_F(ScenarioNetworkCli, BadNetworkIsOneLineWithFileAndLine) {
  for (const BadCase& c : bad_cases()) {
    const std::string path = file("bad.toml", c.text);
    expect_one_line(perron("powerflow " + path), 2, path + ":", c.fragment);
    // The scenario reader is the simulator's too.
    expect_one_line(
        perron("simulate " + path + " --out " + (dir_ / "out").string() + " --no-plots --quiet"), 2,
        path + ":", c.fragment);
  }
}

TEST_F(ScenarioNetworkCli, UnsolvableNetworkIsConvergedFalseWithTheReason) {
  // 6 MW at bus 3 of a 400 V feeder: beyond the voltage-collapse point, no power flow.
  std::string text = si_network();
  text.replace(text.find("p = 6000.0"), 10, "p = 6.0e6");
  const std::string path = file("heavy.toml", text);
  const testing::CliRun r = perron("powerflow " + path);
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_FALSE(j["converged"].get<bool>());
  EXPECT_FALSE(j["reason"].get<std::string>().empty());
  EXPECT_TRUE(j["buses"].empty());
  EXPECT_TRUE(j["inverters"].empty());
  EXPECT_TRUE(j["frequency_hz"].is_null());
}

TEST_F(ScenarioNetworkCli, MalformedCaseFileNamesItsLine) {
  const std::string m = file("bad.m",
                             "function mpc = bad\nmpc.version = '2';\nmpc.baseMVA = 1;\n"
                             "mpc.bus = [\n 1 3 0 0 0 0 1 1 0 0.4 1 1.1 0.9;\n 2 1 x 0 0 0 1 1 0 "
                             "0.4 1 1.1 0.9;\n];\n");
  std::string text = si_network();
  const auto from = text.find("[[bus]]");
  const auto to = text.find("[[load]]");
  text.replace(from, to - from, "");
  const std::string bases = "base_voltage = 400.0\nbase_power = 2e4";
  text.replace(text.find(bases), bases.size(), "case = \"bad.m\"\ncase_units = \"pu\"");
  const std::string path = file("net.toml", text);
  expect_one_line(perron("powerflow " + path), 2, m + ":6:");
  // A missing case file is the scenario's [network] case line.
  fs::remove(m);
  expect_one_line(perron("powerflow " + path), 2,
                  path + ":" + std::to_string(line_of(text, "case = ")) + ":", "not found");
}

TEST_F(ScenarioNetworkCli, PowerflowOfAScenarioPrintsTheContract) {
  const std::string path = file("net.toml", si_network());
  const testing::CliRun r = perron("powerflow " + path + " --format json");
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_TRUE(j["converged"].get<bool>());
  EXPECT_EQ(j["mode"], "islanded");
  EXPECT_FALSE(j.contains("slack"));
  EXPECT_LT(j["frequency_hz"].get<double>(), 50.0);
  ASSERT_EQ(j["buses"].size(), 3u);
  for (const auto& b : j["buses"]) {
    EXPECT_NEAR(b["vm"].get<double>(), 400.0 * b["vm_pu"].get<double>(), 1e-9);
    EXPECT_TRUE(b.contains("id") && b.contains("va_deg"));
  }
  ASSERT_EQ(j["inverters"].size(), 2u);
  for (const char* key : {"agent", "bus", "p", "q", "internal_voltage"})
    EXPECT_TRUE(j["inverters"][0].contains(key)) << key;
  EXPECT_TRUE(j["losses"].contains("p") && j["losses"].contains("q"));
  // Units and frequency belong to the scenario.
  expect_one_line(perron("powerflow " + path + " --units pu"), 2, path + ":", "--units");
}

// Every example network parses and its power flow converges (grid-connected examples report
// the slack's power).
TEST_F(ScenarioNetworkCli, ExampleNetworksConverge) {
  int count = 0;
  for (const auto& entry :
       fs::directory_iterator(fs::path(PERRON_SOURCE_DIR) / "examples" / "network")) {
    if (entry.path().extension() != ".toml") continue;
    ++count;
    const testing::CliRun r = perron("powerflow " + entry.path().string());
    ASSERT_EQ(r.code, 0) << entry.path() << ": " << r.err;
    const json j = json::parse(r.out);
    EXPECT_TRUE(j["converged"].get<bool>()) << entry.path() << ": " << j.dump();
    EXPECT_EQ(j.contains("slack"), j["mode"] == "grid-connected") << entry.path();
    for (const auto& b : j["buses"]) {
      EXPECT_GT(b["vm_pu"].get<double>(), 0.8) << entry.path() << " bus " << b["id"];
      EXPECT_LT(b["vm_pu"].get<double>(), 1.2) << entry.path() << " bus " << b["id"];
    }
  }
  EXPECT_GE(count, 4);
}
#endif

// The set-point mapping's keys (theory 10.4) map one to one onto NetworkPlantOptions; values
// out of range and network keys on the abstract plant are errors naming the key.
TEST(ScenarioNetwork, SetPointMappingKeysMapOntoThePlantOptions) {
  std::string text = si_network() +
                     "[control]\npriority_voltage = 0.8\nfrequency_restoration = false\n"
                     "k_frequency = 2.0\nk_frequency_consensus = 0.5\n";
  text.replace(text.find("units = \"si\""), 12,
               "units = \"si\"\nsetpoint_limits = false\nv_min = 0.9\nv_max = 1.1");
  const Scenario s = parse_scenario(text, "k.toml");
  ASSERT_TRUE(s.network);
  const network::NetworkPlantOptions& o = s.network->plant;
  EXPECT_EQ(o.priority_voltage, 0.8);
  EXPECT_FALSE(o.frequency_restoration);
  EXPECT_EQ(o.k_frequency, 2.0);
  EXPECT_EQ(o.k_frequency_consensus, 0.5);
  EXPECT_FALSE(o.setpoint_limits);
  EXPECT_EQ(o.v_min, 0.9);
  EXPECT_EQ(o.v_max, 1.1);
  // Defaults when absent.
  const Scenario d = parse_scenario(si_network(), "d.toml");
  EXPECT_EQ(d.network->plant.priority_voltage, 0.5);
  EXPECT_TRUE(d.network->plant.frequency_restoration);
  EXPECT_TRUE(d.network->plant.setpoint_limits);

  const auto error_of = [](const std::string& t) -> std::string {
    try {
      (void)parse_scenario(t, "bad.toml");
    } catch (const InputError& e) {
      return e.what();
    }
    return "accepted";
  };
  EXPECT_NE(error_of(si_network() + "[control]\npriority_voltage = 1.5\n").find("priority_voltage"),
            std::string::npos);
  EXPECT_NE(error_of(si_network() + "[control]\nk_frequency = 0\n").find("restoration gain"),
            std::string::npos);
  std::string limits = si_network();
  limits.replace(limits.find("units = \"si\""), 12, "units = \"si\"\nv_min = 1.3");
  EXPECT_NE(error_of(limits).find("v_min < v_max"), std::string::npos);
  EXPECT_NE(error_of(std::string(kAgents) + "[control]\npriority_voltage = 0.5\n")
                .find("'priority_voltage' needs [plant] model = \"network\""),
            std::string::npos);
  EXPECT_NE(error_of(si_network() + "[control]\npriority = 0.5\n").find("unknown key 'priority'"),
            std::string::npos);
}

}  // namespace
}  // namespace perron
