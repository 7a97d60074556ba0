// Tests of the network plant (docs/theory.md section 10) and its IDA simulator. Oracles: the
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

// Power balance in every sample holds to the solver's tolerance: the algebraic unknowns are
// solved (and interpolated between steps) to about rtol, and KCL scales that by the
// admittances (|y| ~ 1e2 p.u. for the couplings here). Bound: this many times rtol, p.u.
constexpr double kBalanceTolerancePerRtol = 100.0;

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
  EXPECT_LE(r.power_balance_max_error_w / (net.base_mva() * 1e6), kBalanceTolerancePerRtol * 1e-10);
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
    NetworkSpec spec = random_network(6, 3, 3, grid, rng);
    spec.frequency_dependent_reactance = trial == 2 || trial == 4;  // islanded trials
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

// X = omega L: the primary-droop steady state is the droop power flow of the network whose
// reactances and charging are scaled by the frequency the simulation settles at (the power
// flow itself keeps X at its given values).
TEST(NetworkPlant, FrequencyDependentReactanceSettlesOnTheScaledPowerFlow) {
  std::mt19937_64 rng(5150);
  for (int trial = 0; trial < 3; ++trial) {
    SCOPED_TRACE(trial);
    NetworkSpec spec = trial == 0 ? bidram_4der() : random_network(7, 3, 3, false, rng);
    spec.frequency_dependent_reactance = true;
    const Network net(spec);
    const ClosedLoopModel model = ring_fleet(spec);
    NetworkPlantOptions po;
    po.secondary = false;
    const NetworkPlantEquations eqs(net, model, po);
    const auto n = spec.inverters.size();
    const NetworkSimulationResult r =
        simulate_network(eqs, eqs.flat_state(std::vector<double>(n, 0.5)), run_options(10.0, 1.0));
    ASSERT_TRUE(r.base.completed) << r.base.failure;
    const NetworkSample s = eqs.sample(r.final_state.data());
    const double w = s.agents[0].omega;
    NetworkSpec scaled = spec;
    scaled.frequency_dependent_reactance = false;
    for (Line& l : scaled.lines) l.x *= w, l.b *= w;
    for (Inverter& v : scaled.inverters) v.x *= w;
    const PowerFlowResult pf = solve_power_flow(Network(scaled));
    ASSERT_TRUE(pf.converged) << pf.reason;
    EXPECT_NEAR(pf.frequency_pu, w, 1e-8);
    for (int i = 0; i < eqs.num_agents(); ++i) {
      const InverterOutput& o = pf.inverters[eqs.inverter_of(i)];
      EXPECT_NEAR(s.agents[i].p, o.p_pu, 1e-8);
      EXPECT_NEAR(s.agents[i].q, o.q_pu, 1e-8);
      EXPECT_NEAR(s.agents[i].omega, w, 1e-10);
    }
    EXPECT_NEAR(s.losses_p, pf.losses_pu.p, 1e-8);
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

namespace perron::network {
namespace {

// The controllers' equilibrium residuals at y, written out from their definitions
// (docs/theory.md 10.4-10.5) with the model's weights: per agent the E knob's rate
// u_V + (KQ + n) u_Q, the P/SoC loop's rate, the DAPI rate, and omega - 1.
struct EquilibriumResiduals {
  double knob = 0.0, power = 0.0, restoration = 0.0, frequency = 0.0, filters = 0.0;
};
EquilibriumResiduals equilibrium_residuals(const NetworkPlantEquations& eqs, const double* y) {
  const ClosedLoopModel& model = eqs.model();
  const Network& net = eqs.network();
  const NetworkSample s = eqs.sample(y);
  const int n = eqs.num_agents();
  const auto at = [&](int i, InverterSlot slot) { return y[eqs.state_index(i, slot)]; };
  const ControlGains& g = model.gains;
  EquilibriumResiduals r;
  for (int i = 0; i < n; ++i) {
    const AgentParameters& a = model.agents[i];
    const Inverter& inv = net.inverters()[eqs.inverter_of(i)];
    const auto ed = [&](int j) {
      return (g.soc_reference - at(j, kSoc)) / model.agents[j].inv_capacity;
    };
    double av = 0.0, aq = 0.0, ap = 0.0, ae = 0.0, rho = 0.0;
    const auto nb = model.graph.in_neighbours(i);
    for (std::size_t k = 0; k < nb.size(); ++k) {
      const auto link = static_cast<std::size_t>(model.graph.row_offsets()[i]) + k;
      const int j = static_cast<int>(nb[k]);
      av += model.scaled_voltage[link] * s.agents[j].v;
      aq += model.scaled_reactive[link] * at(j, kQf);
      ap += model.scaled_power[link] * at(j, kPf);
      ae += model.scaled_power[link] * ed(j);
      rho += at(i, kRho) - at(j, kRho);
    }
    const double v = s.agents[i].v;
    const double u_q = g.k_reactive * (aq - at(i, kQf));
    const double u_v =
        g.k_voltage * (av - v + a.pinning_gain * (a.kappa * eqs.references()[i] - v));
    // u' = 2 [w (u_v + KQ u_q) + (1 - w) n u_q] = 0 (theory 10.4; w = priority_voltage).
    const double w = eqs.options().priority_voltage;
    r.knob =
        std::max(r.knob, std::abs(2.0 * (w * u_v + (1.0 - w) * (a.droop_q + inv.droop_q) * u_q)));
    r.power =
        std::max(r.power, std::abs(g.k_power * (ap - at(i, kPf)) + g.k_energy * (ae - ed(i))));
    r.restoration = std::max(r.restoration, std::abs(eqs.options().k_frequency *
                                                         (1.0 - s.agents[i].omega) / inv.droop_p -
                                                     eqs.options().k_frequency_consensus * rho));
    r.frequency = std::max(r.frequency, std::abs(s.agents[i].omega - 1.0));
    r.filters = std::max(
        {r.filters, std::abs(s.agents[i].p - at(i, kPf)), std::abs(s.agents[i].q - at(i, kQf))});
  }
  return r;
}

// With secondary control on, on random small islanded networks: the simulated equilibrium
// satisfies the
// controllers' equilibrium equations and, at once, the network equations: the droop power
// flow with the set points the controllers reached (v_set = Vn, q_set, p_set + rho) returns
// the same powers, voltages and the nominal frequency.
TEST(NetworkPlant, SecondaryEquilibriumSatisfiesControllersAndNetwork) {
  std::mt19937_64 rng(4242);
  for (int trial = 0; trial < 4; ++trial) {
    SCOPED_TRACE(trial);
    NetworkSpec spec = random_network(5, 2, 3, false, rng);
    for (Inverter& v : spec.inverters) v.capacity_kwh = 1e9;  // SoC frozen: a true equilibrium
    const Network net(spec);
    const ClosedLoopModel model = ring_fleet(spec);
    // Two priority weights: the equilibrium is the weighted one (theory 10.4).
    NetworkPlantOptions options;
    options.priority_voltage = trial < 2 ? 0.5 : 0.85;
    const NetworkPlantEquations eqs(net, model, options);
    bool from_pf = false;
    const std::vector<double> y0 = eqs.initial_state(std::vector<double>(3, 0.7), &from_pf);
    ASSERT_TRUE(from_pf);
    const NetworkSimulationResult r = simulate_network(eqs, y0, run_options(120.0, 1.0));
    ASSERT_TRUE(r.base.completed) << r.base.failure;
    // An equilibrium of the states: every set-point rate at 0, u bounded.
    EXPECT_LT(r.final_setpoint_rate, 1e-7);
    for (int i = 0; i < eqs.num_agents(); ++i) {
      EXPECT_GT(r.final_state[eqs.state_index(i, kU)], options.v_min);
      EXPECT_LT(r.final_state[eqs.state_index(i, kU)], options.v_max);
    }
    const double* y = r.final_state.data();
    const EquilibriumResiduals e = equilibrium_residuals(eqs, y);
    EXPECT_LT(e.knob, 1e-7);
    EXPECT_LT(e.power, 1e-7);
    EXPECT_LT(e.restoration, 1e-7);
    EXPECT_LT(e.frequency, 1e-8);
    EXPECT_LT(e.filters, 1e-8);
    // The network equations with the reached set points.
    NetworkSpec at = spec;
    for (int i = 0; i < eqs.num_agents(); ++i) {
      Inverter& v = at.inverters[eqs.inverter_of(i)];
      v.v_set = y[eqs.state_index(i, kU)];
      v.q_set = y[eqs.state_index(i, kQset)];
      v.p_set = y[eqs.state_index(i, kPset)] + y[eqs.state_index(i, kRho)];
    }
    const PowerFlowResult pf = solve_power_flow(Network(at));
    ASSERT_TRUE(pf.converged) << pf.reason;
    const NetworkSample s = eqs.sample(y);
    EXPECT_NEAR(pf.frequency_pu, 1.0, 1e-8);
    for (int i = 0; i < eqs.num_agents(); ++i) {
      const InverterOutput& o = pf.inverters[eqs.inverter_of(i)];
      EXPECT_NEAR(s.agents[i].p, o.p_pu, 1e-8);
      EXPECT_NEAR(s.agents[i].q, o.q_pu, 1e-8);
      EXPECT_NEAR(s.agents[i].v, pf.buses[net.inverters()[eqs.inverter_of(i)].bus].vm_pu, 1e-8);
    }
    EXPECT_LE(r.power_balance_max_error_w / (net.base_mva() * 1e6),
              kBalanceTolerancePerRtol * 1e-10);
  }
}

}  // namespace
}  // namespace perron::network

namespace perron::network {
namespace {

// SoC balancing on kWh batteries: Bidram's system with its loads halved, 20, 30, 40, 50 kWh
// batteries at SoC 0.9 .. 0.6 and KP_i = mean(C) / C_i, two hours. With secondary control the
// SoC spread shrinks; with primary droop only (sharing by m_i, blind to SoC) it does not.
// Energy is conserved (sum_i C_i dSoC_i = -sum_i P_i dt at efficiency 1) and power balance
// and the restored frequency hold throughout.
NetworkSimulationResult soc_run(bool secondary, const std::vector<double>& soc0) {
  NetworkSpec spec = bidram_4der();
  const double caps[4] = {20.0, 30.0, 40.0, 50.0};
  for (int j = 0; j < 4; ++j) spec.inverters[j].capacity_kwh = caps[j];
  for (Load& d : spec.loads) d.p *= 0.5, d.q *= 0.5;
  const Network net(spec);
  const ClosedLoopModel model = ring_fleet(spec);
  NetworkPlantOptions po;
  po.secondary = secondary;
  const NetworkPlantEquations eqs(net, model, po);
  bool from_pf = false;
  const std::vector<double> y0 = eqs.initial_state(soc0, &from_pf);
  EXPECT_TRUE(from_pf);
  NetworkSimulationOptions o = run_options(7200.0, 10.0);
  o.simulation.solver.rtol = 1e-8;
  o.simulation.solver.atol = 1e-10;
  return simulate_network(eqs, y0, o);
}

double spread(const std::vector<double>& v) {
  return *std::max_element(v.begin(), v.end()) - *std::min_element(v.begin(), v.end());
}

TEST(NetworkPlant, SocBalancingConvergesOnKwhBatteries) {
  const std::vector<double> soc0 = {0.9, 0.8, 0.7, 0.6};
  const double caps[4] = {20.0, 30.0, 40.0, 50.0};
  const NetworkSimulationResult on = soc_run(true, soc0), off = soc_run(false, soc0);
  ASSERT_TRUE(on.base.completed) << on.base.failure;
  ASSERT_TRUE(off.base.completed) << off.base.failure;
  const double s_on = spread(on.base.soc.final_values), s_off = spread(off.base.soc.final_values);
  RecordProperty("soc_spread_secondary", std::to_string(s_on));
  RecordProperty("soc_spread_primary_only", std::to_string(s_off));
  EXPECT_LT(s_on, 0.25 * spread(soc0));
  EXPECT_GT(s_off, 0.8 * spread(soc0));
  // Energy drawn from the cells against the delivered power (trapezoid rule on the samples of
  // the filtered power, which equals the delivered power in steady state): within 1 %.
  for (const NetworkSimulationResult* r : {&on, &off}) {
    double drawn_kwh = 0.0;
    for (int j = 0; j < 4; ++j) drawn_kwh += caps[j] * (soc0[j] - r->base.soc.final_values[j]);
    const std::size_t n = r->base.recorded.size();
    double delivered_kwh = 0.0;
    for (std::size_t k = 1; k < r->base.times.size(); ++k) {
      double p0 = 0.0, p1 = 0.0;
      for (std::size_t j = 0; j < n; ++j) {
        p0 += r->base.rows[k - 1][4 * n + j];  // P columns
        p1 += r->base.rows[k][4 * n + j];
      }
      delivered_kwh += 0.5 * (p0 + p1) * (r->base.times[k] - r->base.times[k - 1]) * 10.0 / 3600.0;
    }
    EXPECT_NEAR(drawn_kwh, delivered_kwh, 0.01 * delivered_kwh);
    EXPECT_LE(r->power_balance_max_error_w / 1e4, kBalanceTolerancePerRtol * 1e-8);
  }
  EXPECT_LT(on.frequency.final_max_deviation_hz, 1e-4);
  EXPECT_GT(off.frequency.final_max_deviation_hz, 0.1);  // primary droop sits off nominal
}

}  // namespace
}  // namespace perron::network

namespace perron::network {
namespace {

// The FleetPlant seam drives the same plant: at states of a simulated trajectory (secondary on,
// load steps), measure() with the trajectory's set points re-solves the network (KINSOL) to the
// trajectory's bus voltages, and derivative() plus the law's set-point rates give the DAE's
// own rates.
TEST(NetworkPlant, FleetPlantSeamReproducesTheDae) {
  std::mt19937_64 rng(99);
  const NetworkSpec spec = random_network(6, 2, 3, false, rng);
  const Network net(spec);
  const ClosedLoopModel model = ring_fleet(spec);
  const NetworkPlantEquations eqs(net, model, {});
  bool from_pf = false;
  const std::vector<double> y0 = eqs.initial_state(std::vector<double>(3, 0.6), &from_pf);
  NetworkSimulationOptions o = run_options(2.0, 0.5);
  o.simulation.events.push_back({0.5, EventKind::kLoad, 1, 0.01, 0.005, 0.0});
  const NetworkSimulationResult r = simulate_network(eqs, y0, o);
  ASSERT_TRUE(r.base.completed) << r.base.failure;
  const std::vector<double>& y = r.final_state;
  // The copy inside simulate_network had the load step; apply it here too.
  NetworkPlantEquations stepped = eqs;
  stepped.add_load(1, 0.01, 0.005);
  const NetworkFleetPlant plant(stepped);
  const std::vector<double> x = plant.plant_state(y);
  const std::vector<SetPoints> sp = plant.set_points(y);
  ASSERT_EQ(x.size(), plant.state_size());
  std::vector<Measurement> m(3);
  plant.measure(x, sp, m);
  const NetworkSample s = stepped.sample(y.data());
  std::vector<double> dx(plant.state_size());
  plant.derivative(x, sp, dx);
  std::vector<double> f(y.size());
  stepped.rates(y.data(), f.data());
  const InverterSlot slots[kFleetPlantStates] = {kDelta, kPf, kQf, kSoc, kRho};
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(m[i].v, s.agents[i].v, 1e-8);
    EXPECT_EQ(m[i].q, y[eqs.state_index(i, kQf)]);
    for (int k = 0; k < kFleetPlantStates; ++k)
      EXPECT_NEAR(dx[kFleetPlantStates * i + k], f[eqs.state_index(i, slots[k])],
                  1e-6 * (1.0 + std::abs(f[eqs.state_index(i, slots[k])])));
  }
}

}  // namespace
}  // namespace perron::network
