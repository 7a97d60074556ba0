// The command-line contract: outputs, JSON shapes, exit codes and one-line errors.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "cli_support.hpp"
#include "perron/atomic_file.hpp"
#include "perron/generators.hpp"
#include "perron/scenario.hpp"
#include "test_paths.hpp"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using perron::testing::CliRun;

class Cli : public perron::testing::CliFixture {};

const char* kEdges = "source,target\n1,2\n2,3\n3,4\n4,1\n1,3\n";
const char* kTarget = "node,value\n1,1.12\n2,1.05\n3,1.01\n4,1.1\n";

TEST_F(Cli, SimulateWithoutArgumentsRunsThePaperCase) {
  const CliRun r = perron("simulate --no-plots --out " + (dir_ / "out").string());
  ASSERT_EQ(r.code, 0) << r.err;
  const json s = json::parse(perron::read_file(dir_ / "out" / "summary.json"));
  EXPECT_EQ(s["scenario"], "paper-case");
  EXPECT_EQ(s["agents"], json({"B1", "B2", "B3", "B4"}));
  EXPECT_LE(s["voltage"]["max_abs_error"].get<double>(), 1e-4);
  EXPECT_LE(s["reactive_power"]["sharing_spread"].get<double>(), 1e-4);
  EXPECT_LE(s["soc"]["balance_spread"].get<double>(), 1e-4);
  EXPECT_LE(s["active_power"]["sharing_spread"].get<double>(), 1e-4);
  const double kappa[] = {1.12, 1.05, 1.01, 1.1};
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(s["voltage"]["target"][i].get<double>(), kappa[i], 1e-12);
  for (const char* key :
       {"voltage_decay_rate", "reactive_decay_rate", "soc_decay_rate", "gain_bound"}) {
    EXPECT_GT(s["stability"][key].get<double>(), 0.0) << key;
  }
  EXPECT_TRUE(s["stability"]["gain_condition_holds"].get<bool>());
  for (const char* key : {"voltage", "reactive_power", "soc", "active_power"}) {
    EXPECT_TRUE(s[key]["settling_time"].is_number()) << key;
  }
  const std::string csv = perron::read_file(dir_ / "out" / "timeseries.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')),
            "time,V[B1],V[B2],V[B3],V[B4],Q[B1],Q[B2],Q[B3],Q[B4],Vn[B1],Vn[B2],Vn[B3],Vn[B4],"
            "E[B1],E[B2],E[B3],E[B4],P[B1],P[B2],P[B3],P[B4]");
  EXPECT_EQ(csv.find("nan"), std::string::npos);
  // Determinism: a second run writes the same bytes.
  ASSERT_EQ(perron("simulate --no-plots --out " + (dir_ / "again").string()).code, 0);
  EXPECT_EQ(csv, perron::read_file(dir_ / "again" / "timeseries.csv"));
  EXPECT_EQ(perron::read_file(dir_ / "out" / "summary.json"),
            perron::read_file(dir_ / "again" / "summary.json"));
}

TEST_F(Cli, SimulateDrawsBothFigures) {
  if (std::system("/usr/bin/python3 -c 'import matplotlib' >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "no matplotlib";
  const CliRun r = perron("simulate --out " + (dir_ / "out").string());
  ASSERT_EQ(r.code, 0) << r.err;
  for (const char* f :
       {"voltage_reactive.png", "voltage_reactive.svg", "soc_power.png", "soc_power.svg"}) {
    EXPECT_GT(fs::file_size(dir_ / "out" / "figures" / f), 10000u) << f;
  }
}

TEST_F(Cli, WeightsJsonCsvAndPinvAgree) {
  const std::string g = file("edges.csv", kEdges), t = file("target.csv", kTarget);
  const CliRun r = perron("weights --graph " + g + " --target " + t);
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["nodes"], json({"1", "2", "3", "4"}));
  EXPECT_NEAR(j["spectral_radius"].get<double>(), 1.2207440846, 1e-9);  // root of x^4 = x + 1
  EXPECT_EQ(j["eigenvalue"], j["spectral_radius"]);
  ASSERT_EQ(j["weights"].size(), 5u);
  // Independent residual check of W v = lambda v from the printed weights.
  std::map<std::string, double> v{{"1", 1.12}, {"2", 1.05}, {"3", 1.01}, {"4", 1.1}}, wv;
  for (const auto& w : j["weights"]) {
    EXPECT_GT(w["weight"].get<double>(), 0.0);
    wv[w["target"].get<std::string>()] +=
        w["weight"].get<double>() * v[w["source"].get<std::string>()];
  }
  const double lambda = j["eigenvalue"].get<double>();
  for (const auto& [id, val] : v) EXPECT_NEAR(wv[id], lambda * val, 1e-12);
  EXPECT_LE(j["certificate"]["max_residual"].get<double>(), 1e-14);
  EXPECT_NEAR(j["certificate"]["perron_root"].get<double>(), lambda, 1e-10);

  const CliRun pinv =
      perron("weights --method pinv --eigenvalue 2.5 --graph " + g + " --target " + t);
  const CliRun closed = perron("weights --eigenvalue 2.5 --graph " + g + " --target " + t);
  ASSERT_EQ(pinv.code, 0) << pinv.err;
  const json a = json::parse(pinv.out), b = json::parse(closed.out);
  for (int k = 0; k < 5; ++k)
    EXPECT_NEAR(a["weights"][k]["weight"].get<double>(), b["weights"][k]["weight"].get<double>(),
                1e-12);

  const CliRun csv = perron("weights --format csv --graph " + g + " --target " + t);
  ASSERT_EQ(csv.code, 0);
  EXPECT_EQ(csv.out.rfind("source,target,weight\n", 0), 0u);
  EXPECT_EQ(std::count(csv.out.begin(), csv.out.end(), '\n'), 6);
}

TEST_F(Cli, CentralityMatchesNetworkx) {
  const std::string g = file("edges.csv", "source,target\na,b\nb,c\nc,a\nc,d\nd,a\nb,d\n");
  const CliRun r = perron("centrality --graph " + g);
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_TRUE(j["primitive"].get<bool>());
  EXPECT_LE(j["bounds"][0].get<double>(), j["spectral_radius"].get<double>());
  EXPECT_GE(j["bounds"][1].get<double>(), j["spectral_radius"].get<double>());
  if (std::system("/usr/bin/python3 -c 'import networkx' >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "no networkx";
  const std::string script =
      file("nx.py",
           "import networkx as nx, json, sys\n"
           "G = nx.DiGraph([('a','b'),('b','c'),('c','a'),('c','d'),('d','a'),('b','d')])\n"
           "c = nx.eigenvector_centrality(G, tol=1e-13, max_iter=100000)\n"
           "print(json.dumps([c[k] for k in ['a','b','c','d']]))\n");
  const std::string out = (dir_ / "nx.json").string();
  ASSERT_EQ(std::system(("/usr/bin/python3 " + script + " > " + out).c_str()), 0);
  const json nx = json::parse(perron::read_file(out));
  for (int i = 0; i < 4; ++i) EXPECT_NEAR(j["vector"][i].get<double>(), nx[i].get<double>(), 1e-8);
}

TEST_F(Cli, RingIsImprimitive) {
  const CliRun r =
      perron("centrality --graph " + file("ring.csv", "source,target\na,b\nb,c\nc,a\n"));
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_FALSE(j["primitive"].get<bool>());
  EXPECT_NEAR(j["spectral_radius"].get<double>(), 1.0, 1e-12);
}

TEST_F(Cli, AnalyzeGainCondition) {
  const std::string g = file("edges.csv", kEdges);
  const std::string t = file(
      "target.csv", "node,value\n1,1.111111111111\n2,2.222222222222\n3,1.25\n4,1.515151515152\n");
  const json ok =
      json::parse(perron("analyze --graph " + g + " --target " + t + " --kP 1 --kE 1").out);
  const json bad =
      json::parse(perron("analyze --graph " + g + " --target " + t + " --kP 1 --kE 5").out);
  EXPECT_TRUE(ok["second_order"]["condition_holds"].get<bool>());
  EXPECT_LT(ok["second_order"]["spectral_abscissa"].get<double>(), 0.0);
  EXPECT_FALSE(bad["second_order"]["condition_holds"].get<bool>());
  EXPECT_GT(bad["second_order"]["spectral_abscissa"].get<double>(), 0.0);
  EXPECT_NEAR(ok["second_order"]["gain_bound"].get<double>(), 0.4224, 1e-3);
  const CliRun scen =
      perron("analyze " + std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml");
  ASSERT_EQ(scen.code, 0) << scen.err;
  EXPECT_TRUE(json::parse(scen.out)["stable"].get<bool>());
}

// Sampled-data and delay certificates per loop (analysis/sampled_delay.hpp). The leaderless
// loop's period bound is recomputed from the eigenvalues the same output lists:
// min over non-zero lambda of -(I - W/rho) of 2 Re(-lambda) / |lambda|^2.
TEST_F(Cli, AnalyzeCertificateKeys) {
  const std::string g = file("edges.csv", kEdges), t = file("target.csv", kTarget);
  const json ok = json::parse(perron("analyze --graph " + g + " --target " + t).out);
  for (const char* loop : {"leaderless", "pinned", "second_order"}) {
    const json& l = ok[loop];
    EXPECT_EQ(l["certificate_status"], "verified") << loop;
    EXPECT_GT(l["max_sampling_period_s"].get<double>(), 0.0) << loop;
    EXPECT_GT(l["delay_margin_s"].get<double>(), 0.0) << loop;
    EXPECT_EQ(l["delay_independent"], std::string(loop) != "second_order") << loop;
    EXPECT_FALSE(l["delay_independent_reason"].get<std::string>().empty()) << loop;
  }
  double h = 1e300;
  for (const auto& z : ok["leaderless"]["rightmost_eigenvalues"]) {
    const double re = -z[0].get<double>(), im = -z[1].get<double>();
    if (std::hypot(re, im) < 1e-9) continue;  // the structural zero mode
    h = std::min(h, 2.0 * re / (re * re + im * im));
  }
  EXPECT_NEAR(ok["leaderless"]["max_sampling_period_s"].get<double>(), h, 1e-12 * h);
  // kE = 5: the undelayed second-order loop is unstable, so no period and no delay is safe.
  const json bad =
      json::parse(perron("analyze --graph " + g + " --target " + t + " --kP 1 --kE 5").out);
  EXPECT_EQ(bad["second_order"]["max_sampling_period_s"].get<double>(), 0.0);
  EXPECT_EQ(bad["second_order"]["delay_margin_s"].get<double>(), 0.0);
  const json scen = json::parse(
      perron("analyze " + std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml").out);
  for (const char* loop : {"voltage", "reactive_power", "soc"}) {
    const json& l = scen[loop];
    EXPECT_GT(l["max_sampling_period_s"].get<double>(), 0.0) << loop;
    EXPECT_GT(l["delay_margin_s"].get<double>(), 0.0) << loop;
    EXPECT_TRUE(l["delay_independent"].is_boolean()) << loop;
    EXPECT_EQ(l["certificate_status"], "verified") << loop;
    EXPECT_TRUE(l.contains("decay_rate")) << loop;  // the existing keys stay
  }
}

TEST_F(Cli, BadInputsGiveOneLineAndExitTwo) {
  const std::string t = file("target.csv", kTarget);
  expect_input_error(
      perron("weights --graph " + file("h.csv", "from,to\n1,2\n") + " --target " + t),
      dir_.string() + "/h.csv:1:");
  expect_input_error(
      perron("weights --graph " + file("f.csv", "source,target\n1,2\n2\n") + " --target " + t),
      dir_.string() + "/f.csv:3:");
  expect_input_error(perron("weights --graph " + file("e.csv", "") + " --target " + t),
                     dir_.string() + "/e.csv");
  expect_input_error(perron("weights --graph " + file("g.csv", kEdges) + " --target " +
                            file("neg.csv", "node,value\n1,1\n2,-1\n3,1\n4,1\n")),
                     dir_.string() + "/neg.csv:3:");
  expect_input_error(perron("weights --graph " + file("g.csv", kEdges) + " --target " +
                            file("unk.csv", "node,value\n1,1\n2,1\n3,1\n9,1\n")),
                     dir_.string() + "/unk.csv:5:", "unknown agent");
  expect_input_error(
      perron("centrality --graph " + file("nsc.csv", "source,target\n1,2\n2,1\n2,3\n")),
      dir_.string() + "/nsc.csv", "not strongly connected");
  expect_input_error(perron("simulate --no-plots " + file("bad.toml", "[scenario\nname = 1\n")),
                     dir_.string() + "/bad.toml:1:");
  std::string scenario =
      perron::read_file(std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml");
  const std::string unknown =
      std::string(scenario).replace(scenario.find("to = \"B2\""), 9, "to = \"B9\"");
  expect_input_error(perron("simulate --no-plots " + file("unknown.toml", unknown)),
                     dir_.string() + "/unknown.toml:", "unknown agent 'B9'");
  const std::string unstable =
      std::string(scenario).replace(scenario.find("k_power = 4.0"), 13, "k_power = 0.01");
  const fs::path out = dir_ / "never";
  const CliRun r =
      perron("simulate --no-plots --out " + out.string() + " " + file("unstable.toml", unstable));
  expect_input_error(r, dir_.string() + "/unstable.toml", "gain bound");
  EXPECT_FALSE(fs::exists(out));  // nothing written for refused input
  expect_input_error(perron("simulate --bogus"), "");
  expect_input_error(perron("weights --graph " + file("g.csv", kEdges)), "");  // --target missing
}

TEST_F(Cli, AllowUnstableSimulatesAndReportsDivergence) {
  std::string scenario =
      perron::read_file(std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml");
  scenario.replace(scenario.find("k_power = 4.0"), 13, "k_power = 0.01");
  scenario.replace(scenario.find("time_scale = 10.0"), 17, "time_scale = 0.1");
  scenario.replace(scenario.find("duration = 80.0"), 15, "duration = 800.0");
  const CliRun r = perron("simulate --no-plots --allow-unstable --out " + (dir_ / "out").string() +
                          " " + file("u.toml", scenario));
  EXPECT_EQ(r.code, 1) << r.err;
  const json s = json::parse(perron::read_file(dir_ / "out" / "summary.json"));
  EXPECT_TRUE(s["run"]["diverged"].get<bool>());
  EXPECT_FALSE(s["stability"]["gain_condition_holds"].get<bool>());
  const std::string csv = perron::read_file(dir_ / "out" / "timeseries.csv");
  EXPECT_EQ(csv.find("nan"), std::string::npos);
  EXPECT_EQ(csv.find("inf"), std::string::npos);
}

TEST_F(Cli, HelpExplainsEverySubcommand) {
  const CliRun r = perron("--help");
  EXPECT_EQ(r.code, 0);
  for (const char* sub : {"simulate", "weights", "centrality", "analyze"})
    EXPECT_NE(r.out.find(sub), std::string::npos) << sub;
  const CliRun s = perron("simulate --help");
  EXPECT_NE(s.out.find("--allow-unstable"), std::string::npos);
}

}  // namespace

namespace {

TEST_F(Cli, GenerateIsDeterministicAndFeedsTheOtherCommands) {
  const std::string a = (dir_ / "a").string(), b = (dir_ / "b").string(), c = (dir_ / "c").string();
  ASSERT_EQ(perron("generate --family small-world --nodes 300 --degree 4 --seed 7 --out " + a).code,
            0);
  ASSERT_EQ(perron("generate --family small-world --nodes 300 --degree 4 --seed 7 --out " + b).code,
            0);
  ASSERT_EQ(perron("generate --family small-world --nodes 300 --degree 4 --seed 8 --out " + c).code,
            0);
  EXPECT_EQ(perron::read_file(a + "/edges.csv"), perron::read_file(b + "/edges.csv"));
  EXPECT_EQ(perron::read_file(a + "/target.csv"), perron::read_file(b + "/target.csv"));
  EXPECT_NE(perron::read_file(a + "/edges.csv"), perron::read_file(c + "/edges.csv"));
  const CliRun w = perron("weights --graph " + a + "/edges.csv --target " + a + "/target.csv");
  ASSERT_EQ(w.code, 0) << w.err;
  EXPECT_LE(json::parse(w.out)["certificate"]["max_residual"].get<double>(), 1e-13);
  for (const char* family : {"ring", "feeder", "random"}) {
    const std::string d = (dir_ / family).string();
    ASSERT_EQ(perron(std::string("generate --family ") + family + " --nodes 50 --out " + d).code,
              0);
    const CliRun r = perron("centrality --graph " + d + "/edges.csv");
    ASSERT_EQ(r.code, 0) << family << r.err;
    EXPECT_EQ(json::parse(r.out)["primitive"].get<bool>(), std::string(family) != "ring") << family;
  }
  expect_input_error(perron("generate --family tree --nodes 10 --out " + a), "", "tree");
  expect_input_error(perron("generate --nodes 1 --out " + a), "", "nodes");
}

// A generated fleet with [graph] agents/edges files: simulate reaches the objectives for every
// agent while recording only the one listed in [output].
TEST_F(Cli, GeneratedScenarioSimulates) {
  const std::string d = (dir_ / "fleet").string();
  ASSERT_EQ(perron("generate --family random --nodes 400 --degree 4 --seed 3 --duration 60 "
                   "--scenario --out " +
                   d)
                .code,
            0);
  const CliRun r = perron("simulate --no-plots --out " + d + "/out " + d + "/scenario.toml");
  ASSERT_EQ(r.code, 0) << r.err;
  const json s = json::parse(perron::read_file(d + "/out/summary.json"));
  EXPECT_EQ(s["agents"].size(), 400u);
  EXPECT_LE(s["voltage"]["max_abs_error"].get<double>(), 1e-3);
  const std::string csv = perron::read_file(d + "/out/timeseries.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')), "time,V[0],Q[0],Vn[0],E[0],P[0]");
  // A bad agents file names its line.
  std::string agents = perron::read_file(d + "/agents.csv");
  const auto second_line = agents.find('\n') + 1;
  agents.replace(second_line, agents.find('\n', second_line) - second_line,
                 "0,1,-0.5,1,0.5,0,0,1,1");
  std::ofstream(d + "/agents.csv") << agents;
  expect_input_error(perron("simulate --no-plots --out " + d + "/out2 " + d + "/scenario.toml"),
                     d + "/agents.csv:2:", "droop_q");
}

TEST_F(Cli, TableOneModesFromTheExamples) {
  const std::string root = PERRON_SOURCE_DIR;
  ASSERT_EQ(perron("simulate --no-plots --out " + (dir_ / "c").string() + " " + root +
                   "/examples/consensus.toml")
                .code,
            0);
  const json c = json::parse(perron::read_file(dir_ / "c" / "summary.json"));
  for (const auto& v : c["voltage"]["final"]) EXPECT_NEAR(v.get<double>(), 1.02, 1e-4);
  ASSERT_EQ(perron("simulate --no-plots --out " + (dir_ / "h").string() + " " + root +
                   "/examples/containment.toml")
                .code,
            0);
  const json h = json::parse(perron::read_file(dir_ / "h" / "summary.json"));
  // After the reference change the leaders' references are 0.98 and 1.01 (kappa = 1).
  for (const auto& v : h["voltage"]["final"]) {
    EXPECT_GE(v.get<double>(), 0.98 - 1e-6);
    EXPECT_LE(v.get<double>(), 1.01 + 1e-6);
  }
  EXPECT_LE(h["voltage"]["max_abs_error"].get<double>(), 1e-4);
}

}  // namespace

namespace {

TEST_F(Cli, RecordSelectsTraces) {
  const CliRun a = perron("simulate --no-plots --record B2,B4 --out " + (dir_ / "a").string());
  ASSERT_EQ(a.code, 0) << a.err;
  std::string csv = perron::read_file(dir_ / "a" / "timeseries.csv");
  EXPECT_EQ(csv.substr(0, csv.find('\n')),
            "time,V[B2],V[B4],Q[B2],Q[B4],Vn[B2],Vn[B4],E[B2],E[B4],P[B2],P[B4]");
  // The objectives still cover every agent.
  EXPECT_EQ(json::parse(perron::read_file(dir_ / "a" / "summary.json"))["voltage"]["final"].size(),
            4u);
  ASSERT_EQ(perron("simulate --no-plots --record-every 3 --out " + (dir_ / "b").string()).code, 0);
  csv = perron::read_file(dir_ / "b" / "timeseries.csv");
  EXPECT_EQ(csv.substr(0, csv.find(',', 12)), "time,V[B1],V[B4]");
  expect_input_error(perron("simulate --no-plots --record B9 --out " + (dir_ / "c").string()), "",
                     "unknown agent 'B9'");
}

}  // namespace

namespace {

TEST_F(Cli, BenchPrintsTheContractKeys) {
  const CliRun r = perron("bench --nodes 500 --degree 3 --duration 1 --repetitions 1");
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  std::vector<std::string> keys;
  for (const auto& [k, v] : j.items()) keys.push_back(k);
  std::sort(keys.begin(), keys.end());
  std::vector<std::string> expected{
      "design_weights_s", "generate_s",       "links",           "nodes",
      "peak_rss_bytes",   "perron_root_s",    "rhs_evaluations", "scc_s",
      "simulate_s",       "simulated_time_s", "steps",           "threads"};
  EXPECT_EQ(keys, expected);
  EXPECT_EQ(j["links"].get<long>(), 1500);
  EXPECT_EQ(j["simulated_time_s"].get<double>(), 1.0);
  EXPECT_GE(j["rhs_evaluations"].get<long>(), j["steps"].get<long>());
  expect_input_error(perron("bench --nodes 10 --degree 20"), "", "degree");
  // Arguments that used to hang the command are refused at once, naming the bound.
  expect_input_error(perron("bench --nodes 20 --duration 1e12"), "", "duration must be in [0, ");
  expect_input_error(perron("bench --nodes 20 --error-bias 1e300"), "", "error_bias must be <= ");
  expect_input_error(perron("bench --nodes 20 --repetitions 2147483647"), "",
                     "repetitions must be in [1, ");
}

}  // namespace

namespace {

// Every numeric option of every command refuses what CLI11 would silently convert: nan, inf,
// out-of-range and subnormal numbers, and an empty value (CLI11 turns '' into 0 or the
// default). Refused input writes nothing.
TEST_F(Cli, NumericOptionsRefuseNonFiniteAndEmptyValues) {
  const std::string g = file("edges.csv", kEdges), t = file("target.csv", kTarget);
  const std::string out = (dir_ / "gen").string();
  for (const char* bad : {"nan", "inf", "-inf", "1e400", "''"}) {
    expect_input_error(
        perron("generate --scenario --nodes 10 --duration " + std::string(bad) + " --out " + out),
        "--duration: ");
    EXPECT_FALSE(fs::exists(out)) << bad;
  }
  expect_input_error(perron("weights --graph " + g + " --target " + t + " --eigenvalue ''"),
                     "--eigenvalue: ", "empty value");
  expect_input_error(perron("weights --graph " + g + " --target " + t + " --eigenvalue 1e-310"),
                     "--eigenvalue: ", "normal double range");
  expect_input_error(perron("analyze --graph " + g + " --target " + t + " --kP nan"),
                     "--kP: ", "finite");
  expect_input_error(perron("bench --nodes 20 --error-bias inf"), "--error-bias: ", "finite");
  expect_input_error(perron("bench --nodes ''"), "--nodes: ", "empty value");
  expect_input_error(perron("simulate --no-plots --record-every ''"),
                     "--record-every: ", "empty value");
  // Ordinary values still pass.
  ASSERT_EQ(perron("weights --graph " + g + " --target " + t + " --eigenvalue 2.5").code, 0);
}

// CLI11 reads integers with strtoull base 0: "-1" wrapped to 2^64 - 1, "2^64" saturated to it
// and "010" was octal 8.
TEST_F(Cli, IntegerOptionsRefuseOutOfRangeAndNonDecimal) {
  const std::string out = (dir_ / "gen").string();
  for (const char* bad : {"-1", "18446744073709551616", "010", "0x10"}) {
    expect_input_error(perron("generate --nodes 10 --seed " + std::string(bad) + " --out " + out),
                       "--seed: ", bad);
    expect_input_error(perron("bench --nodes 20 --seed " + std::string(bad)), "--seed: ", bad);
  }
  EXPECT_FALSE(fs::exists(out));
  const CliRun max = perron("generate --nodes 10 --seed 18446744073709551615 --out " + out);
  ASSERT_EQ(max.code, 0) << max.err;
  const CliRun other = perron("generate --nodes 10 --seed 18446744073709551614 --out " + out + "2");
  ASSERT_EQ(other.code, 0) << other.err;
  EXPECT_NE(perron::read_file(out + "/edges.csv"), perron::read_file(out + "2/edges.csv"));
}

TEST_F(Cli, UnknownSubcommandIsNamed) {
  expect_input_error(perron("simulat --no-plots"), "unknown subcommand 'simulat'", "simulate");
  expect_input_error(perron(""), "", "subcommand");
}

TEST_F(Cli, RecordEveryZeroAndRepeatedRecordIdsAreRefused) {
  const std::string out = (dir_ / "out").string();
  expect_input_error(perron("simulate --no-plots --record-every 0 --out " + out),
                     "--record-every: ", ">= 1");
  expect_input_error(perron("simulate --no-plots --record B1,B2,B1 --out " + out), "",
                     "'B1' twice");
  EXPECT_FALSE(fs::exists(out));
}

// An id with control bytes (here ESC and a CR) is quoted as \xNN in the one error line.
TEST_F(Cli, ErrorLinesNeverEchoControlBytes) {
  const CliRun r = perron("simulate --no-plots --record \"$(printf 'B\\033[31m\\rX')\" --out " +
                          (dir_ / "out").string());
  expect_input_error(r, "", "unknown agent 'B\\x1b[31m\\x0dX'");
  EXPECT_EQ(r.err.find('\x1b'), std::string::npos);
  EXPECT_EQ(r.err.find('\r'), std::string::npos);
}

}  // namespace

namespace {

// generate --scenario writes the library's fleet (generated_fleet, agents_csv, scenario_toml)
// instead of format strings of its own; it reads back with the paper's gains.
TEST_F(Cli, GeneratedScenarioIsTheLibrarysFleet) {
  const fs::path d = dir_ / "fleet";
  const CliRun r = perron(
      "generate --family small-world --nodes 120 --degree 4 --seed 11 --duration 30 --scenario "
      "--out " +
      d.string());
  ASSERT_EQ(r.code, 0) << r.err;
  perron::GeneratorOptions opt;
  opt.family = perron::GraphFamily::kSmallWorld;
  opt.nodes = 120;
  opt.degree = 4;
  opt.seed = 11;
  const perron::Graph graph = perron::generate_graph(opt);
  const perron::Scenario fleet = perron::generated_fleet(
      graph, perron::generate_capacities(120, 11), 11, 30.0, "small-world-120");
  EXPECT_EQ(perron::read_file(d / "agents.csv"),
            perron::agents_csv(fleet.agents, fleet.reference_voltage));
  const std::string toml = perron::read_file(d / "scenario.toml");
  const std::string expected = perron::scenario_toml(fleet, "agents.csv", "edges.csv");
  ASSERT_EQ(toml.rfind("# Generated by: perron generate --family small-world", 0), 0u) << toml;
  EXPECT_EQ(toml.substr(toml.find('\n') + 1), expected);
  const perron::Scenario back = perron::load_scenario(d / "scenario.toml");
  EXPECT_EQ(back.gains.k_power, perron::fleet_gains().k_power);
  EXPECT_EQ(back.gains.k_energy, perron::fleet_gains().k_energy);
  EXPECT_EQ(back.duration, 30.0);
  EXPECT_EQ(back.output_interval, 0.3);
  EXPECT_EQ(back.record, std::vector<std::string>{"0"});
  // A horizon the scenario reader would refuse is refused before anything is written.
  expect_input_error(
      perron("generate --nodes 10 --duration 0 --scenario --out " + (dir_ / "zero").string()),
      "--duration must be > 0");
  EXPECT_FALSE(fs::exists(dir_ / "zero"));
}

}  // namespace

namespace {

// The README's contract for a row at an event time: it holds the state just after the event.
// The paper case's load step at t = 20 s adds dQ = 0.06 to Q[B1] (and lowers V[B1] by
// droop_q dQ = 0.054, Vn being continuous); in one output interval (0.02 s) the secondary
// loop moves Q[B1] by ~1e-3, so the jump is in the row at t = 20 and not before it.
TEST_F(Cli, RowAtAnEventTimeHoldsTheStateAfterTheEvent) {
  const CliRun r = perron("simulate --no-plots --quiet --record B1 --out " + (dir_ / "o").string());
  ASSERT_EQ(r.code, 0) << r.err;
  std::istringstream csv(perron::read_file(dir_ / "o" / "timeseries.csv"));
  std::string line;
  std::getline(csv, line);
  ASSERT_EQ(line, "time,V[B1],Q[B1],Vn[B1],E[B1],P[B1]");
  std::vector<std::vector<double>> rows;
  while (std::getline(csv, line)) {
    std::vector<double> row;
    std::istringstream fields(line);
    for (std::string f; std::getline(fields, f, ',');) row.push_back(std::stod(f));
    rows.push_back(row);
  }
  std::size_t at = 0;
  while (at < rows.size() && std::abs(rows[at][0] - 20.0) > 1e-9) ++at;
  ASSERT_LT(at, rows.size());
  ASSERT_GE(at, 2u);
  const auto& before = rows[at - 1];
  const auto& event = rows[at];
  const auto& earlier = rows[at - 2];
  EXPECT_NEAR(event[2] - before[2], 0.06, 5e-3);         // Q jumps at the event row
  EXPECT_NEAR(event[1] - before[1], -0.9 * 0.06, 5e-3);  // V = Vn - KQ Q jumps with it
  EXPECT_NEAR(event[3], before[3], 1e-3);                // Vn is continuous
  EXPECT_LT(std::abs(before[2] - earlier[2]), 5e-3);     // no jump one row earlier
}

}  // namespace
