// Tests of the network plant (docs/theory.md section 9) and its IDA simulator. Oracles: the
// droop power flow (solve_power_flow, an independent KINSOL solve of the steady state), the
// controllers' equilibrium equations written out here from their definitions, and the power
// balance with the losses computed from the branch currents.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <numbers>
#include <numeric>
#include <random>
#include <set>
#include <string>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/error.hpp"
#include "perron/network/network.hpp"
#include "perron/network/plant.hpp"
#include "perron/network/powerflow.hpp"
#include "perron/network/simulator.hpp"
#include "test_support.hpp"

namespace perron::network {
namespace {

using cd = std::complex<double>;

// Bidram et al.'s islanded 4-DER system (issue 7), in p.u. of 380 V and 10 kVA: lines
// 0.23 + j0.318, 0.35 + j1.847, 0.23 + j0.318 ohm; couplings 0.03 ohm + 0.35 mH; impedance
// loads 2.5 + j1 ohm at bus 1 and 3 + j2 ohm at bus 3; m = 9.4e-5, 12.5e-5 rad/s/W and
// n = 1.3e-3, 1.5e-3 V/var; omega_c = 31.41 rad/s.
NetworkSpec bidram_4der() {
  const double vb = 380.0, sb = 1e4, zb = vb * vb / sb, w0 = 2.0 * std::numbers::pi * 60.0;
  NetworkSpec s;
  s.mode = NetworkMode::kIslanded;
  s.base_mva = sb / 1e6;
  s.frequency_hz = 60.0;
  for (int i = 1; i <= 4; ++i) s.buses.push_back({std::to_string(i), vb / 1e3, {}});
  const double lines[3][2] = {{0.23, 0.318}, {0.35, 1.847}, {0.23, 0.318}};
  for (int k = 0; k < 3; ++k)
    s.lines.push_back({k, k + 1, lines[k][0] / zb, lines[k][1] / zb, 0.0, {}});
  const auto impedance_load = [&](int bus, double r, double x) {
    // S = |V|^2 / conj(Z): p + jq = (r + jx) / |z|^2 with z in p.u.
    const cd z(r / zb, x / zb);
    Load d;
    d.bus = bus;
    d.p = z.real() / std::norm(z);
    d.q = z.imag() / std::norm(z);
    d.model = LoadModel::kImpedance;
    return d;
  };
  s.loads.push_back(impedance_load(0, 2.5, 1.0));
  s.loads.push_back(impedance_load(2, 3.0, 2.0));
  const double mp[4] = {9.4e-5, 9.4e-5, 12.5e-5, 12.5e-5};
  const double nq[4] = {1.3e-3, 1.3e-3, 1.5e-3, 1.5e-3};
  for (int j = 0; j < 4; ++j) {
    Inverter v;
    v.agent = "B" + std::to_string(j + 1);
    v.bus = j;
    v.r = 0.03 / zb;
    v.x = w0 * 0.35e-3 / zb;
    v.droop_p = mp[j] * sb / w0;
    v.droop_q = nq[j] * sb / vb;
    v.v_set = 1.0;
    v.filter_cutoff = 31.41;
    v.capacity_kwh = 50.0;
    s.inverters.push_back(v);
  }
  return s;
}

// The fleet of the inverters' agents on a bidirectional ring, the first agent the leader,
// KQ_i = n_i (p.u.), KP_i = mean(C) / C_i (so equal KP P means equal dSoC/dt).
ClosedLoopModel ring_fleet(const NetworkSpec& s) {
  const int n = static_cast<int>(s.inverters.size());
  std::vector<std::string> ids;
  std::vector<Link> links;
  for (int i = 0; i < n; ++i) {
    ids.push_back(s.inverters[i].agent);
    links.push_back({i, (i + 1) % n});
    links.push_back({(i + 1) % n, i});
  }
  if (n == 2) links.resize(2);
  double mean_c = 0.0;
  for (const Inverter& v : s.inverters) mean_c += v.capacity_kwh / n;
  std::vector<AgentParameters> agents(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    agents[i].kappa = 1.0;
    agents[i].droop_q = std::max(s.inverters[i].droop_q, 1e-3);
    agents[i].inv_capacity = mean_c / s.inverters[i].capacity_kwh;
    agents[i].pinning_gain = i == 0 ? 1.0 : 0.0;
    agents[i].reference = 1.0;
  }
  ControlGains g;
  g.k_voltage = 2.0;
  g.k_reactive = 2.0;
  g.k_power = 4.0;
  g.k_energy = 10.0;
  g.soc_reference = 1.0;
  return build_closed_loop(Graph::from_links(ids, links), agents, g);
}

NetworkSimulationOptions run_options(double duration, double interval) {
  NetworkSimulationOptions o;
  o.simulation.duration = duration;
  o.simulation.output_interval = interval;
  o.simulation.solver.rtol = 1e-10;
  o.simulation.solver.atol = 1e-12;
  return o;
}

// The simulated steady state with secondary control off against the droop power flow: every
// inverter's P, Q, |E|, every bus voltage, the frequency.
void expect_matches_power_flow(const NetworkSpec& spec, double duration, double tol) {
  const Network net(spec);
  const ClosedLoopModel model = ring_fleet(spec);
  NetworkPlantOptions po;
  po.secondary = false;
  const NetworkPlantEquations eqs(net, model, po);
  const std::vector<double> soc(spec.inverters.size(), 0.5);
  const NetworkSimulationResult r =
      simulate_network(eqs, eqs.flat_state(soc), run_options(duration, duration / 10));
  ASSERT_TRUE(r.base.completed) << r.base.failure;
  const PowerFlowResult pf = solve_power_flow(net);
  ASSERT_TRUE(pf.converged) << pf.reason;
  const double* y = r.final_state.data();
  const NetworkSample s = eqs.sample(y);
  for (int i = 0; i < eqs.num_agents(); ++i) {
    const InverterOutput& o = pf.inverters[eqs.inverter_of(i)];
    EXPECT_NEAR(s.agents[i].p, o.p_pu, tol) << "agent " << i;
    EXPECT_NEAR(s.agents[i].q, o.q_pu, tol) << "agent " << i;
    EXPECT_NEAR(s.agents[i].e, o.internal_voltage_pu, tol) << "agent " << i;
    EXPECT_NEAR(s.agents[i].omega, pf.frequency_pu, tol) << "agent " << i;
    // The filters have settled onto the powers.
    EXPECT_NEAR(y[eqs.state_index(i, kPf)], o.p_pu, tol);
    EXPECT_NEAR(y[eqs.state_index(i, kQf)], o.q_pu, tol);
  }
  for (int k = 0; k < net.num_buses(); ++k) {
    const int at = eqs.bus_index(k);
    const cd v = at < 0 ? std::polar(net.slack_vm(), net.slack_va_deg() * std::numbers::pi / 180)
                        : cd(y[at], y[at + 1]);
    EXPECT_NEAR(std::abs(v), pf.buses[k].vm_pu, tol) << "bus " << k;
  }
  EXPECT_NEAR(s.losses_p, pf.losses_pu.p, tol);
  // Power balance in every sample, to the solver's tolerance: the algebraic unknowns are
  // solved (and interpolated between steps) to about rtol, and KCL scales that by |Y| ~ 1e2.
  EXPECT_LE(r.power_balance_max_error_w / (net.base_mva() * 1e6), 1e-7);
  ASSERT_EQ(r.balance_error_w.size(), r.base.times.size());
}

TEST(NetworkPlant, BidramPrimaryDroopSettlesOnThePowerFlow) {
  expect_matches_power_flow(bidram_4der(), 5.0, 1e-8);
}

}  // namespace
}  // namespace perron::network

namespace perron::network {
namespace {

// A random meshed network with k inverters at distinct buses (islanded unless `grid`), loads of
// every model, and the plant's dynamic parameters.
NetworkSpec random_network(int n, int extra, int k, bool grid, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> z(0.005, 0.04), pl(0.0, 0.04 * std::min(1.0, 4.0 / n)),
      ql(0.0, 0.02 * std::min(1.0, 4.0 / n)), frac(0.0, 1.0), zc(0.005, 0.03), mp(0.005, 0.05),
      nq(0.01, 0.1), ps(0.0, 0.02), vs(1.0, 1.05), qs(-0.01, 0.01), wc(10.0, 60.0), cap(20.0, 80.0);
  NetworkSpec s;
  s.base_mva = 0.1;
  s.mode = grid ? NetworkMode::kGridConnected : NetworkMode::kIslanded;
  s.slack = grid ? 0 : -1;
  s.slack_vm = 1.0;
  for (int i = 0; i < n; ++i) s.buses.push_back({"b" + std::to_string(i), 0.4, {}});
  std::set<std::pair<int, int>> seen;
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
  for (int i = 0; i < n; ++i) {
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
    v.filter_cutoff = wc(rng);
    v.capacity_kwh = cap(rng);
    v.efficiency = frac(rng) < 0.5 ? 1.0 : 0.95;
    s.inverters.push_back(v);
  }
  return s;
}

// The analytic Jacobian dF/dy + cj dF/dy' against central differences of the residual, at a
// random state away from equilibrium, with and without secondary control, both modes.
TEST(NetworkPlant, JacobianMatchesFiniteDifferences) {
  std::mt19937_64 rng(71);
  for (int trial = 0; trial < 6; ++trial) {
    const bool grid = trial % 2 == 1;
    const NetworkSpec spec = random_network(6, 3, 3, grid, rng);
    const Network net(spec);
    const ClosedLoopModel model = ring_fleet(spec);
    NetworkPlantOptions po;
    po.secondary = trial < 4;
    const NetworkPlantEquations eqs(net, model, po);
    std::vector<double> y = eqs.flat_state(std::vector<double>(3, 0.6));
    std::uniform_real_distribution<double> jitter(-0.05, 0.05);
    for (double& v : y) v += jitter(rng);
    const int m = eqs.size();
    std::vector<double> yp(static_cast<std::size_t>(m));
    for (double& v : yp) v = jitter(rng);
    const double cj = 7.3;
    std::vector<double> values(eqs.columns().size());
    eqs.jacobian_values(y.data(), cj, values.data());
    std::vector<double> dense(static_cast<std::size_t>(m) * m, 0.0);
    for (int r = 0; r < m; ++r)
      for (long k = eqs.row_offsets()[r]; k < eqs.row_offsets()[r + 1]; ++k)
        dense[static_cast<std::size_t>(r) * m + eqs.columns()[k]] += values[k];
    std::vector<double> fp(static_cast<std::size_t>(m)), fm(fp);
    const double h = 1e-6;
    double worst = 0.0;
    for (int c = 0; c < m; ++c) {
      std::vector<double> y1 = y, y2 = y, p1 = yp, p2 = yp;
      y1[c] += h, y2[c] -= h;
      // The cj dF/dy' part: F depends on y' as y'_d (identity on the differential rows).
      if (c < eqs.num_differential()) p1[c] += cj * h, p2[c] -= cj * h;
      eqs.residual(y1.data(), p1.data(), fp.data());
      eqs.residual(y2.data(), p2.data(), fm.data());
      for (int r = 0; r < m; ++r) {
        const double fd = (fp[r] - fm[r]) / (2 * h);
        const double an = dense[static_cast<std::size_t>(r) * m + c];
        worst = std::max(worst, std::abs(fd - an) / (1.0 + std::abs(an)));
      }
    }
    EXPECT_LT(worst, 1e-5) << "trial " << trial;
  }
}

TEST(NetworkPlant, RandomMeshedPrimaryDroopSettlesOnThePowerFlow) {
  std::mt19937_64 rng(20261215);
  for (int trial = 0; trial < 4; ++trial) {
    SCOPED_TRACE(trial);
    expect_matches_power_flow(random_network(8, 4, 3, trial % 2 == 1, rng), 10.0, 1e-8);
  }
}

}  // namespace
}  // namespace perron::network
