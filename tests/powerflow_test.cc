// Tests of the network model, the MATPOWER reader and the grid-connected power flow. The
// power flow is checked against the equations themselves, written here independently in
// complex arithmetic (S_i = V_i conj(sum_k Y_ik V_k)), against central finite differences for
// its Jacobian, and by the power balance S_slack = S_load + S_losses with the losses computed
// from the line flows. tests/powerflow_oracle.py compares with an independent numpy Newton.
#include "perron/network/powerflow.hpp"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <numbers>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "perron/error.hpp"
#include "perron/network/matpower.hpp"
#include "perron/network/network.hpp"
#include "test_paths.hpp"
#include "test_support.hpp"

namespace perron::network {
namespace {

using cd = std::complex<double>;
using perron::testing::expect_input_error;

// A small case file, one statement or row per line so that line numbers are easy to state.
std::string small_case(const std::string& branch_rows, const std::string& extra = "") {
  return "function mpc = small\n"                     // 1
         "mpc.version = '2';\n"                       // 2
         "mpc.baseMVA = 10;\n"                        // 3
         "mpc.bus = [\n"                              // 4
         "  1 3 0 0 0 0 1 1 0 12.66 1 1.1 0.9;\n"     // 5
         "  2 1 100 60 0 0 1 1 0 12.66 1 1.1 0.9;\n"  // 6
         "  3 1 90 40 0 0 1 1 0 12.66 1 1.1 0.9;\n"   // 7
         "];\n"                                       // 8
         "mpc.gen = [\n"                              // 9
         "  1 0 0 10 -10 1 100 1 10 0;\n"             // 10
         "];\n"                                       // 11
         "mpc.branch = [\n" +                         // 12
         branch_rows +                                // 13...
         "];\n" +
         extra;
}
const std::string kGoodBranches =
    "  1 2 0.0922 0.0470 0 0 0 0 0 0 1 -360 360;\n"   // 13
    "  2 3 0.4930 0.2511 0 0 0 0 0 0 1 -360 360;\n";  // 14

MatpowerOptions ohm_kw() {
  MatpowerOptions o;
  o.units = MatpowerUnits::kOhmKw;
  return o;
}

void expect_error_at(const std::string& text, int line, const std::string& fragment,
                     const MatpowerOptions& options = ohm_kw()) {
  const InputError e = expect_input_error([&] { (void)parse_matpower(text, "case.m", options); });
  EXPECT_EQ(e.file(), "case.m") << e.located();
  EXPECT_EQ(e.line(), line) << e.located();
  EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.located();
  EXPECT_EQ(std::string(e.what()).find('\n'), std::string::npos) << "one line: " << e.what();
}

TEST(MatpowerReader, ReadsTheSmallCase) {
  const Network net = parse_matpower(small_case(kGoodBranches), "case.m", ohm_kw());
  ASSERT_EQ(net.num_buses(), 3);
  ASSERT_EQ(net.lines().size(), 2u);
  EXPECT_EQ(net.slack(), 0);
  // Z_base = 12.66^2 / 10 ohm, S_base = 10 MVA = 1e4 kW.
  const double zb = 12.66 * 12.66 / 10.0;
  EXPECT_DOUBLE_EQ(net.lines()[0].r, 0.0922 / zb);
  EXPECT_DOUBLE_EQ(net.lines()[1].x, 0.2511 / zb);
  ASSERT_EQ(net.loads().size(), 2u);
  EXPECT_DOUBLE_EQ(net.loads()[0].p, 100.0 / 1e4);
  EXPECT_DOUBLE_EQ(net.loads()[1].q, 40.0 / 1e4);
  EXPECT_EQ(net.lines()[1].where.line, 14);
  // The same file in p.u. takes the numbers as they are.
  MatpowerOptions pu;
  pu.units = MatpowerUnits::kPu;
  const Network raw = parse_matpower(small_case(kGoodBranches), "case.m", pu);
  EXPECT_DOUBLE_EQ(raw.lines()[0].r, 0.0922);
  EXPECT_DOUBLE_EQ(raw.loads()[0].p, 100.0 / 10.0);
}

TEST(MatpowerReader, SyntaxVariantsGiveTheSameNetwork) {
  // Comments, tabs, commas, several rows on one line, '...' continuation, a trailing row
  // without ';', out-of-service branches and unused matrices must all read the same.
  const std::string variant =
      "% a comment line\n"
      "function mpc = small % trailing comment\n"
      "mpc.version = '2';\n"
      "mpc.baseMVA = 10.0;\n"
      "mpc.bus = [ 1,3,0,0,0,0,1,1,0,12.66,1,1.1,0.9; 2\t1\t100\t60 0 0 1 1 0 12.66 1 1.1 0.9\n"
      "  3 1 90 40 0 0 ...   continued\n"
      "    1 1 0 12.66 1 1.1 0.9\n"
      "];\n"
      "mpc.gen = [1 0 0 10 -10 1 100 1 10 0];\n"
      "mpc.gencost = [2 0 0 3 0.01 40 0];\n"
      "mpc.bus_name = {'a'; 'b'; 'c'};\n"
      "mpc.branch = [\n"
      "  1 2 0.0922 0.0470 0 0 0 0 0 0 1 -360 360  % first\n"
      "  2 3 2 2 0 0 0 0 0 0 0 -360 360;  % open tie switch\n"
      "  2 3 4.930e-1 .2511 0 0 0 0 1 0 1 -360 360\n"
      "];\n";
  const Network a = parse_matpower(small_case(kGoodBranches), "a.m", ohm_kw());
  const Network b = parse_matpower(variant, "b.m", ohm_kw());
  ASSERT_EQ(a.num_buses(), b.num_buses());
  ASSERT_EQ(a.lines().size(), b.lines().size());
  for (std::size_t k = 0; k < a.lines().size(); ++k) {
    EXPECT_EQ(a.lines()[k].from, b.lines()[k].from);
    EXPECT_EQ(a.lines()[k].to, b.lines()[k].to);
    EXPECT_DOUBLE_EQ(a.lines()[k].r, b.lines()[k].r);
    EXPECT_DOUBLE_EQ(a.lines()[k].x, b.lines()[k].x);
  }
  ASSERT_EQ(a.loads().size(), b.loads().size());
  for (std::size_t k = 0; k < a.loads().size(); ++k) {
    EXPECT_DOUBLE_EQ(a.loads()[k].p, b.loads()[k].p);
    EXPECT_DOUBLE_EQ(a.loads()[k].q, b.loads()[k].q);
  }
  EXPECT_EQ(b.buses()[2].where.line, 6);  // the row starts on line 6, continues on 7
}

TEST(MatpowerReader, MalformedFilesNameFileAndLine) {
  expect_error_at(small_case("  1 2 0.0922 0.0470 0 0 0 0 0 0 1 -360;\n" + kGoodBranches), 14,
                  "columns");
  expect_error_at(small_case("  1 2 0.0922 abc 0 0 0 0 0 0 1 -360 360;\n"), 13, "'abc'");
  expect_error_at(small_case("  1 2 0.0922 0.04x 0 0 0 0 0 0 1 -360 360;\n"), 13,
                  "malformed number");
  expect_error_at(small_case(kGoodBranches + "  3 4 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n"), 15,
                  "unknown bus 4");
  expect_error_at(
      small_case("  1 2 0 0 0 0 0 0 0 0 1 -360 360;\n  2 3 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n"), 13,
      "zero impedance");
  expect_error_at(
      small_case("  1 2 -0.1 0.1 0 0 0 0 0 0 1 -360 360;\n  2 3 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n"),
      13, "negative impedance");
  expect_error_at(small_case("  1 2 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n"), 7,
                  "bus 3 is not reached by any line");
  expect_error_at(
      small_case("  1 2 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n  1 1 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n"),
      14, "connects a bus to itself");
  expect_error_at(small_case(kGoodBranches + "  2 3 0.1 0.1 0 0 0 0 1.05 0 1 -360 360;\n"), 15,
                  "transformer");
  expect_error_at(small_case(kGoodBranches, "mpc.gen = [1 0 0 1 -1 1 100 1 1 0];\n"), 16,
                  "assigned twice");
  expect_error_at(
      small_case(kGoodBranches + "  2 3 0.1 0.1 0 0 0 0 0 0 1 -360 360;\n", "x = [1 2\n"), 17,
      "never closed");
  // The conversion code of MATPOWER's case33bw.m is refused unless the units are declared.
  const std::string code = "Vbase = mpc.bus(1, 10) * 1e3;\n";  // line 16
  expect_error_at(small_case(kGoodBranches, code), 16, "--units", MatpowerOptions{});
  EXPECT_NO_THROW((void)parse_matpower(small_case(kGoodBranches, code), "case.m", ohm_kw()));
  // Control bytes from the input are not echoed raw.
  const InputError e = expect_input_error([&] {
    (void)parse_matpower(small_case("  1 2 0.1 \x1b[31m 0 0 0 0 0 0 1 -360 360;\n"), "case.m",
                         ohm_kw());
  });
  EXPECT_EQ(std::string(e.what()).find('\x1b'), std::string::npos) << e.what();
  EXPECT_EQ(e.line(), 13);
}

TEST(MatpowerReader, UnsupportedContentIsRefusedWithItsLine) {
  std::string two_slacks = small_case(kGoodBranches);
  two_slacks.replace(two_slacks.find("  3 1 90"), 8, "  3 3 90");
  expect_error_at(two_slacks, 7, "second reference bus");
  std::string pv = small_case(kGoodBranches, "");
  pv.replace(pv.find("  1 0 0 10 -10"), 14, "  2 0 0 10 -10");
  expect_error_at(pv, 10, "only the reference bus may have a generator");
  std::string no_branch = "mpc.baseMVA = 10;\nmpc.bus = [1 3 0 0 0 0 1 1 0 12.66 1 1.1 0.9];\n";
  const InputError e =
      expect_input_error([&] { (void)parse_matpower(no_branch, "case.m", ohm_kw()); });
  EXPECT_EQ(e.file(), "case.m");
  EXPECT_NE(std::string(e.what()).find("mpc.branch"), std::string::npos);
  const InputError missing =
      expect_input_error([&] { (void)read_matpower("/nonexistent/dir/case.m", ohm_kw()); });
  EXPECT_EQ(missing.file(), "/nonexistent/dir/case.m");
  EXPECT_THROW((void)parse_matpower_units("kw"), InputError);
}

// ---- Random networks ----

// A random feeder: a random tree on n buses (bus 0 the slack) plus `extra` chords (meshed),
// lines r, x in [0.005, 0.04] p.u., a load at every other bus with p in [0, 0.04], q in
// [0, 0.02] p.u. (scaled by 4/n beyond 4 buses) and a random model (power, impedance or ZIP), some
// lines with charging.
NetworkSpec random_feeder(int n, int extra, std::mt19937_64& rng) {
  // Loads shrink with the size so that the feeder stays well inside its loadability.
  const double scale = std::min(1.0, 4.0 / n);
  std::uniform_real_distribution<double> z(0.005, 0.04), pl(0.0, 0.04 * scale),
      ql(0.0, 0.02 * scale), frac(0.0, 1.0);
  NetworkSpec s;
  s.base_mva = 1.0;
  s.slack = 0;
  s.slack_vm = 1.0 + 0.05 * (frac(rng) - 0.5);
  s.slack_va_deg = 10.0 * (frac(rng) - 0.5);
  std::set<std::pair<int, int>> seen;
  for (int i = 0; i < n; ++i) s.buses.push_back({"b" + std::to_string(i), 0.4, {}});
  for (int i = 1; i < n; ++i) {
    const int parent = std::uniform_int_distribution<int>(0, i - 1)(rng);
    seen.insert({parent, i});
    s.lines.push_back({parent, i, z(rng), z(rng), frac(rng) < 0.3 ? 0.01 * frac(rng) : 0.0, {}});
  }
  for (int e = 0; e < extra; ++e) {
    int a = std::uniform_int_distribution<int>(0, n - 1)(rng);
    int b = std::uniform_int_distribution<int>(0, n - 1)(rng);
    if (a == b) continue;
    if (a > b) std::swap(a, b);
    if (!seen.insert({a, b}).second) continue;
    s.lines.push_back({a, b, z(rng), z(rng), 0.0, {}});
  }
  for (int i = 1; i < n; ++i) {
    Load d;
    d.bus = i;
    d.p = pl(rng);
    d.q = ql(rng);
    const double m = frac(rng);
    d.model = m < 0.4 ? LoadModel::kPower : m < 0.7 ? LoadModel::kImpedance : LoadModel::kZip;
    const double z1 = frac(rng), i1 = frac(rng) * (1 - z1);
    d.zip_p = {z1, i1, 1.0 - z1 - i1};
    d.zip_q = {0.5 * z1, 0.5 * i1, 1.0 - 0.5 * z1 - 0.5 * i1};
    s.loads.push_back(d);
  }
  return s;
}

// The load's consumption at |V| = v, written out here from the ZIP definition.
cd load_at(const Load& d, double v) {
  const auto fp = Network::p_fractions(d), fq = Network::q_fractions(d);
  return {d.p * (fp.z * v * v + fp.i * v + fp.p), d.q * (fq.z * v * v + fq.i * v + fq.p)};
}

// The reported bus voltages as phasors (p.u.).
std::vector<cd> bus_phasors(const PowerFlowResult& r) {
  std::vector<cd> v(r.buses.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    v[i] = std::polar(r.buses[i].vm_pu, r.buses[i].va_deg * std::numbers::pi / 180.0);
  }
  return v;
}

// Currents injected into the lines at each bus, I = Y V line by line (pi model), and the
// lines' losses.
struct LineFlows {
  std::vector<cd> current;
  cd losses = 0.0;
};
LineFlows line_flows(const Network& net, const std::vector<cd>& v) {
  LineFlows f{std::vector<cd>(v.size(), 0.0), 0.0};
  for (const Line& l : net.lines()) {
    const cd y = 1.0 / cd(l.r, l.x), hb(0.0, l.b / 2);
    const cd i_from = y * (v[l.from] - v[l.to]) + hb * v[l.from];
    const cd i_to = y * (v[l.to] - v[l.from]) + hb * v[l.to];
    f.current[l.from] += i_from;
    f.current[l.to] += i_to;
    f.losses += v[l.from] * std::conj(i_from) + v[l.to] * std::conj(i_to);
  }
  return f;
}

// The power the loads consume at each bus at these voltages, and in total.
struct Consumption {
  std::vector<cd> at_bus;
  cd total = 0.0;
};
Consumption consumption(const Network& net, const std::vector<cd>& v) {
  Consumption c{std::vector<cd>(v.size(), 0.0), 0.0};
  for (const Load& d : net.loads()) {
    const cd s = load_at(d, std::abs(v[d.bus]));
    c.at_bus[d.bus] += s;
    c.total += s;
  }
  return c;
}

// Checks a converged result against the network equations in complex form, and the balance
// S_slack = S_load + S_losses with the losses from the line flows.
void expect_solves_network(const Network& net, const PowerFlowResult& r, double tol) {
  ASSERT_TRUE(r.converged) << r.reason;
  const int n = net.num_buses();
  ASSERT_EQ(static_cast<int>(r.buses.size()), n);
  const std::vector<cd> v = bus_phasors(r);
  EXPECT_NEAR(std::abs(v[net.slack()]), net.slack_vm(), 1e-14);
  const auto [current, losses] = line_flows(net, v);
  const auto [consumed, total_load] = consumption(net, v);
  for (int i = 0; i < n; ++i) {
    if (i == net.slack()) continue;
    const cd injected = v[i] * std::conj(current[i]);
    EXPECT_NEAR(std::abs(injected + consumed[i]), 0.0, tol) << "bus " << net.buses()[i].id;
  }
  const cd slack = v[net.slack()] * std::conj(current[net.slack()]) + consumed[net.slack()];
  EXPECT_NEAR(r.slack_pu.p, slack.real(), tol);
  EXPECT_NEAR(r.slack_pu.q, slack.imag(), tol);
  EXPECT_NEAR(r.losses_pu.p, losses.real(), tol);
  EXPECT_NEAR(r.losses_pu.q, losses.imag(), tol);
  // Power balance: what the slack supplies is consumed by the loads or lost in the lines.
  EXPECT_NEAR(r.slack_pu.p - total_load.real(), r.losses_pu.p, 10 * tol);
  EXPECT_NEAR(r.slack_pu.q - total_load.imag(), r.losses_pu.q, 10 * tol);
  EXPECT_GT(r.losses_pu.p, 0.0);  // resistive lines dissipate
}

// The CSR Jacobian against central differences of the residual, at a random point near the
// flat start (so that every term counts); entries outside the pattern must be zero as well.
void expect_jacobian_matches_differences(const Network& net, std::mt19937_64& rng) {
  const PowerFlowEquations eqs(net);
  const int m = eqs.size();
  std::vector<double> x = eqs.initial_guess();
  std::uniform_real_distribution<double> d(-0.1, 0.1);
  for (double& xi : x) xi += d(rng);
  std::vector<double> values(eqs.columns().size());
  eqs.jacobian_values(x.data(), values.data());
  std::vector<double> dense(static_cast<std::size_t>(m * m), 0.0);
  for (int r = 0; r < m; ++r) {
    ASSERT_TRUE(std::is_sorted(eqs.columns().begin() + eqs.row_offsets()[r],
                               eqs.columns().begin() + eqs.row_offsets()[r + 1]));
    for (long k = eqs.row_offsets()[r]; k < eqs.row_offsets()[r + 1]; ++k) {
      dense[r * m + eqs.columns()[k]] = values[k];
    }
  }
  std::vector<double> fp(m), fm(m);
  const double h = 1e-6;
  for (int c = 0; c < m; ++c) {
    std::vector<double> xp = x, xm = x;
    xp[c] += h;
    xm[c] -= h;
    eqs.residual(xp.data(), fp.data());
    eqs.residual(xm.data(), fm.data());
    for (int r = 0; r < m; ++r) {
      const double fd = (fp[r] - fm[r]) / (2 * h);
      EXPECT_NEAR(dense[r * m + c], fd, 1e-7 * (1.0 + std::abs(fd))) << "row " << r << " col " << c;
    }
  }
}

TEST(PowerFlow, JacobianMatchesFiniteDifferences) {
  std::mt19937_64 rng(11);
  for (int trial = 0; trial < 5; ++trial) {
    SCOPED_TRACE("trial " + std::to_string(trial));
    expect_jacobian_matches_differences(Network(random_feeder(6 + 3 * trial, trial, rng)), rng);
  }
}

TEST(PowerFlow, RandomRadialAndMeshedFeedersSolveTheNetworkEquations) {
  std::mt19937_64 rng(2026);
  for (int trial = 0; trial < 40; ++trial) {
    const int n = 2 + trial;
    const int extra = trial % 2 == 0 ? 0 : 1 + trial / 4;  // radial, then meshed
    const Network net(random_feeder(n, extra, rng));
    for (const bool line_search : {true, false}) {
      PowerFlowOptions o;
      o.line_search = line_search;
      const PowerFlowResult r = solve_power_flow(net, o);
      SCOPED_TRACE("trial " + std::to_string(trial) + (line_search ? " linesearch" : " none"));
      expect_solves_network(net, r, 1e-9);
      EXPECT_LE(r.iterations, 8);  // Newton's quadratic convergence from a flat start
    }
  }
}

TEST(PowerFlow, Case33bwBalancesPower) {
  const Network net =
      read_matpower(std::string(PERRON_SOURCE_DIR) + "/examples/network/case33bw.m", ohm_kw());
  ASSERT_EQ(net.num_buses(), 33);
  ASSERT_EQ(net.lines().size(), 32u);
  const PowerFlowResult r = solve_power_flow(net);
  expect_solves_network(net, r, 1e-9);
  // Constant-power loads: the load is the nameplate 3715 kW + j2300 kvar.
  EXPECT_NEAR(r.load.p, 3.715e6, 1e-6);
  EXPECT_NEAR(r.load.q, 2.300e6, 1e-6);
  EXPECT_NEAR(r.slack.p - r.load.p, r.losses.p, 1e-3);
  // SI conversion: V = vm_pu * 12.66 kV.
  for (const BusVoltage& b : r.buses) EXPECT_DOUBLE_EQ(b.vm, b.vm_pu * 12660.0);
}

TEST(PowerFlow, FailureIsAValueAndPrintsNothing) {
  std::mt19937_64 rng(5);
  NetworkSpec spec = random_feeder(12, 2, rng);
  for (Load& d : spec.loads) {  // far beyond the feeder's loadability: no solution exists
    d.model = LoadModel::kPower;
    d.p *= 1000.0;
    d.q *= 1000.0;
  }
  const Network net(spec);
  for (const bool line_search : {true, false}) {
    PowerFlowOptions o;
    o.line_search = line_search;
    ::testing::internal::CaptureStderr();
    ::testing::internal::CaptureStdout();
    const PowerFlowResult r = solve_power_flow(net, o);
    const std::string err = ::testing::internal::GetCapturedStderr();
    const std::string out = ::testing::internal::GetCapturedStdout();
    EXPECT_FALSE(r.converged);
    EXPECT_FALSE(r.reason.empty());
    EXPECT_EQ(r.reason.find('\n'), std::string::npos);
    EXPECT_TRUE(r.buses.empty()) << "no voltages from a failed power flow";
    EXPECT_EQ(err, "");
    EXPECT_EQ(out, "");
  }
}

TEST(PowerFlow, OnlyASlackBusIsTrivial) {
  NetworkSpec s;
  s.buses.push_back({"pcc", 0.4, {}});
  s.slack = 0;
  s.slack_vm = 1.02;
  const PowerFlowResult r = solve_power_flow(Network(s));
  ASSERT_TRUE(r.converged);
  EXPECT_EQ(r.iterations, 0);
  EXPECT_DOUBLE_EQ(r.buses[0].vm_pu, 1.02);
  EXPECT_DOUBLE_EQ(r.losses.p, 0.0);
}

TEST(NetworkModel, ValidationNamesTheOffendingItem) {
  std::mt19937_64 rng(3);
  const NetworkSpec good = random_feeder(5, 0, rng);
  const auto message = [](NetworkSpec s) {
    return std::string(expect_input_error([&] { Network n(std::move(s)); }).what());
  };
  NetworkSpec s = good;
  s.buses[3].id = "b1";
  EXPECT_NE(message(s).find("bus b1 appears twice"), std::string::npos);
  s = good;
  s.lines[2].to = 9;
  EXPECT_NE(message(s).find("line 3"), std::string::npos);
  s = good;
  s.loads[0].bus = -1;
  EXPECT_NE(message(s).find("load 1"), std::string::npos);
  s = good;
  s.slack = -1;
  EXPECT_NE(message(s).find("slack"), std::string::npos);
  s = good;
  s.buses.push_back({"lonely", 0.4, {"f.toml", 12}});
  const InputError e = expect_input_error([&] { Network n(s); });
  EXPECT_EQ(e.located(), "f.toml:12: bus lonely is not reached by any line");
  s = good;
  s.loads[1].model = LoadModel::kZip;
  s.loads[1].zip_p = {0.5, 0.5, 0.5};
  EXPECT_NE(message(s).find("ZIP"), std::string::npos);
  s = good;
  s.base_mva = 0.0;
  EXPECT_NE(message(s).find("base power"), std::string::npos);
  PowerFlowOptions o;
  o.tolerance = 0.0;
  EXPECT_THROW(o.validate(), InputError);
}

#ifdef PERRON_CLI
// The CLI contract: a malformed file is one line "perron: error: FILE:LINE: ..." and exit 2; a
// power flow that does not converge is a result with exit 0.
TEST(PowerFlowCli, MalformedCaseIsOneLineWithFileAndLine) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("perron_pf_" + std::to_string(::getpid()));
  fs::create_directories(dir);
  const std::string bad = (dir / "bad.m").string();
  std::ofstream(bad) << small_case("  1 2 0.0922 abc 0 0 0 0 0 0 1 -360 360;\n");
  const std::string err = (dir / "err.txt").string();
  const std::string cmd =
      std::string(PERRON_CLI) + " powerflow " + bad + " --units ohm-kw >/dev/null 2>" + err;
  const int status = std::system(cmd.c_str());
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 2);
  std::ifstream in(err);
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(text.rfind("perron: error: " + bad + ":13: ", 0), 0u) << text;
  EXPECT_EQ(std::count(text.begin(), text.end(), '\n'), 1) << text;
  fs::remove_all(dir);
}
#endif

}  // namespace
}  // namespace perron::network

namespace perron::network {
namespace {

// Robustness: any edit of a valid case file is read into a valid Network or refused with an
// InputError carrying the file name; never a crash, another exception, or a non-finite value.
TEST(MatpowerReader, MutatedFilesAreReadOrRefusedCleanly) {
  std::ifstream in(std::string(PERRON_SOURCE_DIR) + "/examples/network/case33bw.m");
  const std::string text((std::istreambuf_iterator<char>(in)), {});
  ASSERT_GT(text.size(), 1000u);
  std::mt19937_64 rng(77);
  const std::string alphabet = "0123456789.-+eE;,[]%'\n\t ...abcInf=(){}\x01\x7f";
  int read = 0, refused = 0;
  for (int trial = 0; trial < 400; ++trial) {
    std::string s = text;
    const int edits = 1 + static_cast<int>(rng() % 4);
    for (int k = 0; k < edits; ++k) {
      const std::size_t at = rng() % s.size();
      switch (rng() % 3) {
        case 0:
          s[at] = alphabet[rng() % alphabet.size()];
          break;
        case 1:
          s.erase(at, 1 + rng() % 8);
          break;
        default:
          s.insert(at, 1, alphabet[rng() % alphabet.size()]);
          break;
      }
    }
    try {
      const Network net = parse_matpower(s, "m.m", ohm_kw());
      ++read;
      for (const Line& l : net.lines()) {
        ASSERT_TRUE(std::isfinite(l.r) && std::isfinite(l.x) && std::isfinite(l.b));
      }
      const PowerFlowResult r = solve_power_flow(net);
      for (const BusVoltage& b : r.buses) ASSERT_TRUE(std::isfinite(b.vm_pu));
    } catch (const InputError& e) {
      ++refused;
      EXPECT_EQ(e.file(), "m.m");
      const std::string what = e.what();
      EXPECT_EQ(what.find('\n'), std::string::npos) << what;
      EXPECT_EQ(what.find('\x01'), std::string::npos) << what;
    }
  }
  EXPECT_GT(read, 0);
  EXPECT_GT(refused, 0);
}

}  // namespace
}  // namespace perron::network

namespace perron::network {
namespace {

// A random feeder with `k` droop inverters at distinct random buses; islanded unless `grid`.
NetworkSpec random_with_inverters(int n, int extra, int k, bool grid, std::mt19937_64& rng) {
  NetworkSpec s = random_feeder(n, extra, rng);
  std::uniform_real_distribution<double> zc(0.005, 0.03), mp(0.005, 0.05), nq(0.01, 0.1),
      ps(0.0, 0.02), vs(1.0, 1.05), qs(-0.01, 0.01);
  std::vector<int> buses(static_cast<std::size_t>(n));
  std::iota(buses.begin(), buses.end(), 0);
  std::shuffle(buses.begin(), buses.end(), rng);
  for (int j = 0; j < k; ++j) {
    Inverter v;
    v.agent = "B" + std::to_string(j + 1);
    v.bus = buses[j];
    v.r = zc(rng);
    v.x = zc(rng);
    v.droop_p = mp(rng);
    v.droop_q = nq(rng);
    v.p_set = ps(rng);
    v.q_set = qs(rng);
    v.v_set = vs(rng);
    s.inverters.push_back(v);
  }
  if (!grid) {
    s.mode = NetworkMode::kIslanded;
    s.slack = -1;
  }
  return s;
}

// Checks a converged result against the droop and network equations, written out here in
// complex form from the reported bus voltages and EMFs: every bus balances, every inverter
// delivers what is reported, sits on both of its droop lines at the one frequency, and the
// inverters (and slack) supply the loads plus the losses.
void expect_solves_droop_network(const Network& net, const PowerFlowResult& r, double tol) {
  ASSERT_TRUE(r.converged) << r.reason;
  const int nb = net.num_buses();
  ASSERT_EQ(r.inverters.size(), net.inverters().size());
  const std::vector<cd> v = bus_phasors(r);
  auto [current, losses] = line_flows(net, v);  // current: into the network at each bus
  cd generated = 0.0;
  const bool islanded = net.mode() == NetworkMode::kIslanded;
  for (std::size_t j = 0; j < net.inverters().size(); ++j) {
    const Inverter& inv = net.inverters()[j];
    const InverterOutput& out = r.inverters[j];
    const cd e =
        std::polar(out.internal_voltage_pu, out.internal_angle_deg * std::numbers::pi / 180);
    const cd i_out = (e - v[inv.bus]) / cd(inv.r, inv.x);  // from the EMF into the bus
    current[inv.bus] -= i_out;
    const cd s = e * std::conj(i_out);
    losses += s - v[inv.bus] * std::conj(i_out);
    generated += s;
    EXPECT_NEAR(out.p_pu, s.real(), tol);
    EXPECT_NEAR(out.q_pu, s.imag(), tol);
    // The droops: omega = 1 - m (P - p_set), E = v_set - n (Q - q_set).
    EXPECT_NEAR(r.frequency_pu, 1.0 - inv.droop_p * (s.real() - inv.p_set), tol) << inv.agent;
    EXPECT_NEAR(std::abs(e), inv.v_set - inv.droop_q * (s.imag() - inv.q_set), tol) << inv.agent;
  }
  if (islanded) EXPECT_NEAR(r.inverters[0].internal_angle_deg, 0.0, 1e-12);  // the reference
  if (!islanded) EXPECT_EQ(r.frequency_pu, 1.0);
  const auto [consumed, total_load] = consumption(net, v);
  for (int i = 0; i < nb; ++i) {
    if (i == net.slack()) continue;
    EXPECT_NEAR(std::abs(v[i] * std::conj(current[i]) + consumed[i]), 0.0, tol)
        << "bus " << net.buses()[i].id;
  }
  cd slack = 0.0;
  if (!islanded) slack = v[net.slack()] * std::conj(current[net.slack()]) + consumed[net.slack()];
  EXPECT_NEAR(r.losses_pu.p, losses.real(), tol);
  EXPECT_NEAR(r.losses_pu.q, losses.imag(), tol);
  EXPECT_NEAR(generated.real() + slack.real(), total_load.real() + losses.real(), 10 * tol);
  EXPECT_NEAR(generated.imag() + slack.imag(), total_load.imag() + losses.imag(), 10 * tol);
}

TEST(DroopPowerFlow, JacobianMatchesFiniteDifferences) {
  std::mt19937_64 rng(19);
  for (int trial = 0; trial < 6; ++trial) {
    SCOPED_TRACE("trial " + std::to_string(trial));
    const bool grid = trial % 3 == 2;
    expect_jacobian_matches_differences(
        Network(random_with_inverters(5 + 2 * trial, trial, 1 + trial % 4, grid, rng)), rng);
  }
}

TEST(DroopPowerFlow, RandomIslandedNetworksShareByTheirDroops) {
  std::mt19937_64 rng(4242);
  for (int trial = 0; trial < 30; ++trial) {
    const int n = 3 + trial;
    const int extra = trial % 2 == 0 ? 0 : 1 + trial / 5;
    const int k = 1 + trial % 5;
    const Network net(random_with_inverters(n, extra, std::min(k, n), false, rng));
    const PowerFlowResult r = solve_power_flow(net);
    SCOPED_TRACE("trial " + std::to_string(trial));
    expect_solves_droop_network(net, r, 1e-9);
    // Proportional sharing: m_j (P_j - p_set,j) = 1 - omega is the same for every inverter.
    for (std::size_t j = 0; j < r.inverters.size(); ++j) {
      const Inverter& v = net.inverters()[j];
      EXPECT_NEAR(v.droop_p * (r.inverters[j].p_pu - v.p_set), 1.0 - r.frequency_pu, 1e-9);
    }
    EXPECT_DOUBLE_EQ(r.frequency_hz, r.frequency_pu * net.frequency_hz());
    EXPECT_TRUE(r.slack.p == 0.0 && r.slack.q == 0.0);
  }
}

TEST(DroopPowerFlow, GridConnectedInvertersHoldTheirPowerSetPoints) {
  std::mt19937_64 rng(8);
  for (int trial = 0; trial < 10; ++trial) {
    const Network net(random_with_inverters(4 + trial, trial % 3, 1 + trial % 3, true, rng));
    const PowerFlowResult r = solve_power_flow(net);
    SCOPED_TRACE("trial " + std::to_string(trial));
    expect_solves_droop_network(net, r, 1e-9);
    for (std::size_t j = 0; j < r.inverters.size(); ++j) {
      EXPECT_NEAR(r.inverters[j].p_pu, net.inverters()[j].p_set, 1e-9);  // omega = 1
    }
  }
}

TEST(DroopPowerFlow, ValidationNamesTheInverter) {
  std::mt19937_64 rng(6);
  const NetworkSpec good = random_with_inverters(6, 0, 2, false, rng);
  const auto message = [](NetworkSpec s) {
    return std::string(expect_input_error([&] { Network n(std::move(s)); }).what());
  };
  NetworkSpec s = good;
  s.inverters.clear();
  EXPECT_NE(message(s).find("needs at least one inverter"), std::string::npos);
  s = good;
  s.inverters[1].droop_p = 0.0;
  EXPECT_NE(message(s).find("inverter B2: P-f droop must be positive"), std::string::npos);
  s = good;
  s.inverters[0].bus = 99;
  EXPECT_NE(message(s).find("inverter B1 is on an unknown bus"), std::string::npos);
  s = good;
  s.inverters[1].agent = "B1";
  EXPECT_NE(message(s).find("appears twice"), std::string::npos);
  s = good;
  s.inverters[0].r = s.inverters[0].x = 0.0;
  EXPECT_NE(message(s).find("coupling impedance"), std::string::npos);
  // Two islands: one without an inverter is refused, naming a bus of it.
  s = good;
  s.buses.push_back({"x1", 0.4, {"net.toml", 40}});
  s.buses.push_back({"x2", 0.4, {"net.toml", 41}});
  s.lines.push_back({6, 7, 0.01, 0.01, 0.0, {"net.toml", 50}});
  const InputError e = expect_input_error([&] { Network n(s); });
  EXPECT_EQ(e.located(), "net.toml:40: bus x1 is in an island without an inverter");
  // ... and an inverter in a second island too (one frequency, one angle reference per run).
  s.inverters.push_back(s.inverters[0]);
  s.inverters.back().agent = "B9";
  s.inverters.back().bus = 7;
  s.inverters.back().where = {"net.toml", 60};
  const InputError e2 = expect_input_error([&] { Network n(s); });
  EXPECT_EQ(e2.line(), 60);
  EXPECT_NE(std::string(e2.what()).find("inverter B9 at bus x2 is not connected"),
            std::string::npos);
}

}  // namespace
}  // namespace perron::network
