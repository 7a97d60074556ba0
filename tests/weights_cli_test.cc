// The weights and centrality commands at the process level: refusals of values the design
// cannot represent, the single-agent graph, and the certified default eigenvalue (issue 6).
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "cli_support.hpp"
#include "perron/atomic_file.hpp"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using perron::testing::CliRun;

class WeightsCli : public perron::testing::CliFixture {
 protected:
  // Bad input: exit 2, one line, and nothing on stdout.
  static void expect_input_error(const CliRun& r, const std::string& prefix,
                                 const std::string& fragment = "") {
    CliFixture::expect_input_error(r, prefix, fragment);
    EXPECT_TRUE(r.out.empty()) << r.out;
  }
};

const char* kEdges = "source,target\n1,2\n2,3\n3,4\n4,1\n1,3\n";
const char* kTarget = "node,value\n1,1.12\n2,1.05\n3,1.01\n4,1.1\n";

TEST_F(WeightsCli, EmptyEigenvalueIsRefusedNotDefaulted) {
  const std::string g = file("g.csv", kEdges), t = file("t.csv", kTarget);
  expect_input_error(perron("weights --graph " + g + " --target " + t + " --eigenvalue ''"),
                     "--eigenvalue", "empty value");
  expect_input_error(perron("weights --graph " + g + " --target " + t + " --eigenvalue 2x"), "",
                     "--eigenvalue = 2x");
  const CliRun ok = perron("weights --graph " + g + " --target " + t + " --eigenvalue 2.5");
  ASSERT_EQ(ok.code, 0) << ok.err;
  EXPECT_EQ(json::parse(ok.out)["eigenvalue"].get<double>(), 2.5);
}

TEST_F(WeightsCli, SubnormalEigenvalueIsRefusedNamingIt) {
  const std::string g = file("g.csv", kEdges), t = file("t.csv", kTarget);
  expect_input_error(perron("weights --graph " + g + " --target " + t + " --eigenvalue 1e-310"), "",
                     "1e-310");
}

TEST_F(WeightsCli, TargetsThatOverflowTheDesignNameTheTargetFileAndLine) {
  const std::string g = file("g.csv", kEdges);
  // Agent 3 hears agents 1 and 2: their targets square to an overflow in s_3.
  const std::string t = file("t.csv", "node,value\n1,1e155\n2,1e155\n3,1\n4,1\n");
  const CliRun r = perron("weights --graph " + g + " --target " + t + " --eigenvalue 1");
  expect_input_error(r, t + ":", "overflows");
  // The line is that of an agent whose row cannot be designed (agents 2, 3 or 4 hear 1 or 2).
  EXPECT_TRUE(r.err.find(t + ":3:") != std::string::npos ||
              r.err.find(t + ":4:") != std::string::npos ||
              r.err.find(t + ":5:") != std::string::npos)
      << r.err;
  EXPECT_EQ(r.err.find("weight of link"), std::string::npos) << r.err;
}

TEST_F(WeightsCli, SingleAgentIsRefusedByBothCommands) {
  const std::string g =
      file("one.mtx", "%%MatrixMarket matrix coordinate pattern general\n1 1 1\n1 1\n");
  const std::string t = file("t.csv", "node,value\n1,1\n");
  expect_input_error(perron("centrality --graph " + g), g + ":", "single agent");
  expect_input_error(perron("weights --graph " + g + " --target " + t), g + ":", "single agent");
}

TEST_F(WeightsCli, RingWithOneChordGetsItsTrueRootAndAConvergedCertificate) {
  // Issue 6: a 20000-agent ring with the chord 0 -> 2 gave rho = 1.5 (true 1.0000347) and a
  // certificate perron_root 1.75 beside bounds [1.5, 1.5]. rho solves
  // 1 - rho^-(n-1) - rho^-n = 0 (two cycles, of lengths n and n - 1, sharing a path).
  const int n = 20000;
  std::string edges = "source,target\n", target = "node,value\n";
  for (int i = 0; i < n; ++i) {
    edges += std::to_string(i) + "," + std::to_string((i + 1) % n) + "\n";
    target += std::to_string(i) + ",1\n";
  }
  edges += "0,2\n";
  const std::string g = file("ring.csv", edges), t = file("t.csv", target);
  const CliRun c = perron("centrality --graph " + g);
  ASSERT_EQ(c.code, 0) << c.err;
  const double rho = json::parse(c.out)["spectral_radius"].get<double>();
  EXPECT_NEAR(1.0 - std::pow(rho, -(n - 1)) - std::pow(rho, -n), 0.0, 2.0 * n * 1e-11);
  const CliRun w = perron("weights --graph " + g + " --target " + t);
  ASSERT_EQ(w.code, 0) << w.err;
  const json j = json::parse(w.out);
  EXPECT_EQ(j["spectral_radius"].get<double>(), rho);
  EXPECT_EQ(j["eigenvalue"].get<double>(), rho);
  const json& cert = j["certificate"];
  EXPECT_EQ(cert["independent_check"], "converged");
  const double lo = cert["perron_bounds"][0].get<double>(), hi = cert["perron_bounds"][1];
  const double root = cert["perron_root"].get<double>();
  EXPECT_LE(hi - lo, 1e-10 * hi);
  EXPECT_NEAR(root, rho, 1e-10 * rho);
  EXPECT_NEAR(lo, rho, 1e-10 * rho);
}

}  // namespace
