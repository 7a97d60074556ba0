// The agent-level simulator (sim/agent_simulator.hpp):
//   - with ideal links, as h -> 0 it converges to the continuous (ARKODE) simulator at first
//     order (the ZOH is forward Euler on the law): the error halves with h, and the Richardson
//     combination 2 x(h/2) - x(h) agrees with the continuous run to O(h^2) + the integration
//     tolerance, on several seeded random graphs with a load event;
//   - same options and seed give bitwise the same traces and counters; another seed differs;
//   - a link failure that splits the graph is reported with its components and their lost
//     objectives, the run goes on, and after the link returns the fleet re-converges;
//   - a failed leader is replaced by the backup after the staleness timeout and V tracks V^r
//     again; without a backup the fleet reports it cannot track;
//   - an agent leaves and re-joins with its own initial state, rows are re-designed (only the
//     affected ones), the fleet re-converges;
//   - loss and delay are counted consistently (sent = lost + delivered + rejected + in flight
//     or dropped).
#include "perron/sim/agent_simulator.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "model_support.hpp"
#include "perron/closed_loop.hpp"
#include "perron/simulator.hpp"
#include "test_support.hpp"

namespace perron::sim {
namespace {

// A random strongly connected fleet with state near its equilibrium region (V ~ 1, E in
// [0.4, 0.8]) so that trajectories stay moderate.
std::vector<double> moderate_state(const ClosedLoopModel& m, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const auto n = static_cast<std::size_t>(m.num_agents());
  std::vector<double> x(m.state_size());
  StateView s(x, n);
  for (std::size_t i = 0; i < n; ++i)
    s.set_agent(i, {1.0 + 0.05 * u(rng), 0.1 * u(rng), 0.6 + 0.2 * u(rng), 0.1 * u(rng)});
  return x;
}

double max_trace_difference(const SimulationResult& a, const SimulationResult& b) {
  EXPECT_EQ(a.times.size(), b.times.size());
  double d = 0.0;
  for (std::size_t r = 0; r < std::min(a.rows.size(), b.rows.size()); ++r)
    for (std::size_t c = 0; c < a.rows[r].size(); ++c)
      d = std::max(d, std::abs(a.rows[r][c] - b.rows[r][c]));
  return d;
}

AgentSimulationOptions ideal_options(double duration, double h) {
  AgentSimulationOptions o;
  o.base.duration = duration;
  o.base.output_interval = 0.05;
  o.communication.period = h;
  return o;
}

TEST(AgentSimulator, PeriodToZeroWithIdealLinksConvergesToTheContinuousSimulator) {
  std::mt19937_64 rng(8301);
  for (int trial = 0; trial < 3; ++trial) {
    const int n = 5 + trial;
    ClosedLoopModel m =
        testing::random_model_on(testing::random_strong_graph(n, n, rng), 1 + trial % 2, rng);
    const std::vector<double> x0 = moderate_state(m, rng);
    SimulationOptions cont;
    cont.duration = 1.0;
    cont.output_interval = 0.05;
    cont.solver.rtol = 1e-11;
    cont.solver.atol = 1e-13;
    Event load;
    load.time = 0.5;
    load.agent = 1;
    load.dP = 0.05;
    load.dQ = -0.03;
    cont.events = {load};
    const SimulationResult ref = simulate(m, x0, cont);
    ASSERT_TRUE(ref.completed);
    std::vector<double> err;
    std::vector<SimulationResult> runs;
    // h divides the output interval and the event time exactly in binary (powers of two).
    for (const double h : {0x1p-9, 0x1p-10, 0x1p-11}) {
      AgentSimulationOptions o = ideal_options(cont.duration, h);
      o.base.events = cont.events;
      runs.push_back(simulate_agents(m, x0, o).base);
      ASSERT_TRUE(runs.back().completed);
      err.push_back(max_trace_difference(runs.back(), ref));
    }
    // First order: each halving of h halves the error (ratio 2 up to O(h)).
    EXPECT_GT(err[0] / err[1], 1.7) << "trial " << trial << " errors " << err[0] << " " << err[1];
    EXPECT_LT(err[0] / err[1], 2.3);
    EXPECT_GT(err[1] / err[2], 1.7);
    EXPECT_LT(err[1] / err[2], 2.3);
    // Richardson: the O(h) term cancels; what is left is O(h^2) (and the solver tolerance).
    double rich = 0.0;
    for (std::size_t r = 0; r < ref.rows.size(); ++r)
      for (std::size_t c = 0; c < ref.rows[r].size(); ++c)
        rich =
            std::max(rich, std::abs(2 * runs[2].rows[r][c] - runs[1].rows[r][c] - ref.rows[r][c]));
    EXPECT_LT(rich, 0.1 * err[2]) << "trial " << trial;
  }
}

// Two triangles A = {0, 1, 2} and B = {3, 4, 5} joined by 2 -> 3 and 5 -> 0; agent 0 leads.
ClosedLoopModel fleet_on(const std::vector<Link>& links) {
  const Graph g = Graph::from_links(testing::numbered_ids(6, "b"), links);
  std::vector<AgentParameters> agents(6);
  for (int i = 0; i < 6; ++i) {
    AgentParameters& a = agents[static_cast<std::size_t>(i)];
    a.kappa = 1.0 + 0.01 * i;
    a.droop_q = 0.5 + 0.1 * i;
    a.inv_capacity = 0.6 + 0.1 * i;
    a.pinning_gain = i == 0 ? 1.0 : 0.0;
    a.reference = 1.0;
  }
  return build_closed_loop(g, agents, ControlGains{2, 2, 4, 10, 10, 1});
}
ClosedLoopModel two_triangles() {
  return fleet_on({{0, 1}, {1, 2}, {2, 0}, {3, 4}, {4, 5}, {5, 3}, {2, 3}, {5, 0}});
}
// A bidirectional ring: without any one agent the rest is still strongly connected.
ClosedLoopModel ring_both_ways() {
  std::vector<Link> links;
  for (NodeIndex i = 0; i < 6; ++i) {
    links.push_back({i, (i + 1) % 6});
    links.push_back({(i + 1) % 6, i});
  }
  return fleet_on(links);
}

std::vector<double> spread_state(const ClosedLoopModel& m) {
  const auto n = static_cast<std::size_t>(m.num_agents());
  std::vector<double> x(m.state_size());
  StateView s(x, n);
  for (std::size_t i = 0; i < n; ++i)
    s.set_agent(i, {1.0, 0.05 * static_cast<double>(i), 0.5 + 0.05 * static_cast<double>(i),
                    0.02 * static_cast<double>(i)});
  return x;
}

TEST(AgentSimulator, SameSeedSameBitsAnotherSeedDiffers) {
  const ClosedLoopModel m = two_triangles();
  const auto x0 = spread_state(m);
  AgentSimulationOptions o = ideal_options(3.0, 0.01);
  o.communication.channel.loss = 0.3;
  o.communication.channel.delay = 0.02;
  o.communication.channel.delay_jitter = 0.03;
  o.communication.staleness_timeout = 0.5;
  o.faults.push_back({1.0, FaultKind::kLinkDown, 2, 3, -1, std::nullopt});
  const AgentSimulationResult a = simulate_agents(m, x0, o), b = simulate_agents(m, x0, o);
  EXPECT_EQ(max_trace_difference(a.base, b.base), 0.0);
  for (std::size_t r = 0; r < a.base.rows.size(); ++r) ASSERT_EQ(a.base.rows[r], b.base.rows[r]);
  EXPECT_EQ(a.stats.lost, b.stats.lost);
  EXPECT_EQ(a.stats.delivered, b.stats.delivered);
  o.communication.seed = 2;
  const AgentSimulationResult c = simulate_agents(m, x0, o);
  EXPECT_NE(a.stats.lost, c.stats.lost);
  EXPECT_GT(max_trace_difference(a.base, c.base), 0.0);
  // Bookkeeping: every message sent was lost, taken into a mailbox (accepted or rejected), is
  // still in flight at the end, or was dropped at an absent agent.
  EXPECT_LE(a.stats.lost + a.stats.delivered + a.stats.rejected + a.stats.dropped_at_absent,
            a.stats.sent);
  EXPECT_GE(a.stats.lost + a.stats.delivered + a.stats.rejected + 10 * 8, a.stats.sent);
  EXPECT_NEAR(static_cast<double>(a.stats.lost) / static_cast<double>(a.stats.sent), 0.3, 0.05);
  EXPECT_GT(a.stats.rejected, 0u);  // jitter > period: some messages are overtaken
  EXPECT_GE(a.stats.max_age_used, 0.02);
}

TEST(AgentSimulator, PartitionIsReportedTheRunContinuesAndHeals) {
  const ClosedLoopModel m = two_triangles();
  AgentSimulationOptions o = ideal_options(60.0, 0.01);
  o.base.output_interval = 0.1;
  o.base.settling_tolerance = 1e-3;
  o.communication.redesign_latency = 0.05;
  o.faults.push_back({2.0, FaultKind::kLinkDown, 2, 3, -1, std::nullopt});
  o.faults.push_back({12.0, FaultKind::kLinkUp, 2, 3, -1, std::nullopt});
  const AgentSimulationResult r = simulate_agents(m, spread_state(m), o);
  ASSERT_TRUE(r.base.completed);
  ASSERT_EQ(r.partitions.size(), 1u);
  const TopologyReport& p = r.partitions.front();
  EXPECT_EQ(p.time, 2.0);
  ASSERT_EQ(p.components.size(), 2u);
  const auto& with0 = p.components[0].agents.front() == 0 ? p.components[0] : p.components[1];
  const auto& other = &with0 == &p.components[0] ? p.components[1] : p.components[0];
  EXPECT_EQ(with0.agents, (std::vector<NodeIndex>{0, 1, 2}));
  EXPECT_EQ(other.agents, (std::vector<NodeIndex>{3, 4, 5}));
  EXPECT_TRUE(with0.can_track_reference);
  EXPECT_FALSE(other.can_track_reference);
  EXPECT_TRUE(with0.receives_from_other_components);  // 5 -> 0 still carries B's state to A
  EXPECT_TRUE(r.healed);
  ASSERT_EQ(r.events.size(), 2u);
  EXPECT_EQ(r.events[0].kind, "link_down");
  EXPECT_EQ(r.events[0].rows_redesigned, 1u);  // only agent 3's in-neighbourhood changed
  ASSERT_TRUE(r.events[0].topology);
  EXPECT_FALSE(r.events[0].topology->strongly_connected);
  EXPECT_TRUE(r.events[1].topology->strongly_connected);
  // After healing every objective is met again.
  ASSERT_TRUE(r.events[1].reconverge_time) << r.events[1].after.voltage;
  EXPECT_TRUE(r.events[1].after.met(1e-3));
  EXPECT_LT(r.base.voltage.final_error, 1e-3);
}

TEST(AgentSimulator, LeaderFailsOverToTheBackupAfterTheTimeout) {
  const ClosedLoopModel m = ring_both_ways();
  AgentSimulationOptions o = ideal_options(60.0, 0.01);
  o.base.output_interval = 0.1;
  o.communication.staleness_timeout = 0.3;
  o.communication.backup_leader = 4;
  o.faults.push_back({2.0, FaultKind::kLeaderFail, -1, -1, -1, std::nullopt});
  const AgentSimulationResult r = simulate_agents(m, spread_state(m), o);
  ASSERT_TRUE(r.base.completed);
  ASSERT_EQ(r.events.size(), 2u);
  EXPECT_EQ(r.events[0].kind, "leader_fail");
  EXPECT_EQ(r.events[1].kind, "leader_failover");
  EXPECT_DOUBLE_EQ(r.events[1].time, 2.3);
  // Without 0 the path 1 - 2 - 3 - 4 - 5 is still strongly connected; with 4 pinned the
  // voltages track kappa_i Vr (the fleet's objective) again.
  EXPECT_LT(r.base.voltage.final_error, 1e-3);
  EXPECT_TRUE(r.events[1].reconverge_time);
  ASSERT_TRUE(r.events[1].topology);
  bool leader_4 = false;
  for (const ComponentReport& c : r.events[1].topology->components)
    leader_4 = leader_4 || c.leaders == std::vector<NodeIndex>{4};
  EXPECT_TRUE(leader_4);

  // Without a backup: no leader is left, no component can track V^r, the voltage error stays.
  o.communication.backup_leader.reset();
  const AgentSimulationResult none = simulate_agents(m, spread_state(m), o);
  ASSERT_EQ(none.events.size(), 1u);
  for (const ComponentReport& c : none.events[0].topology->components)
    EXPECT_FALSE(c.can_track_reference);
}

TEST(AgentSimulator, AgentLeavesAndRejoinsWithItsOwnState) {
  std::mt19937_64 rng(8305);
  ClosedLoopModel m = testing::random_model_on(testing::random_strong_graph(8, 12, rng), 1, rng);
  m.gains = ControlGains{2, 2, 4, 10, 10, 1};
  const auto x0 = moderate_state(m, rng);
  AgentSimulationOptions o = ideal_options(80.0, 0.01);
  o.base.output_interval = 0.1;
  o.communication.redesign_latency = 0.1;
  const NodeIndex who = 5;  // a follower (agent 0 leads)
  o.faults.push_back({3.0, FaultKind::kAgentLeave, -1, -1, who, std::nullopt});
  o.faults.push_back({10.0, FaultKind::kAgentJoin, -1, -1, who, AgentState{1.2, 0.3, 0.2, -0.1}});
  const AgentSimulationResult r = simulate_agents(m, x0, o);
  ASSERT_TRUE(r.base.completed);
  ASSERT_EQ(r.events.size(), 2u);
  // Leave: the agent's out-neighbours' rows; join: those and its own.
  std::size_t outs = 0;
  for (NodeIndex i = 0; i < m.num_agents(); ++i) {
    const auto nb = m.graph.in_neighbours(i);
    outs += std::count(nb.begin(), nb.end(), who);
  }
  EXPECT_EQ(r.events[0].rows_redesigned, outs);
  EXPECT_EQ(r.events[1].rows_redesigned, outs + 1);
  EXPECT_EQ(r.stats.row_messages, 2 * outs + 1);
  ASSERT_TRUE(r.events[0].topology);
  EXPECT_EQ(r.events[0].topology->absent, std::vector<NodeIndex>{who});
  // The joined agent starts from its own state: right after t = 10 its SoC is near 0.2.
  const std::size_t col_e = 3 * static_cast<std::size_t>(m.num_agents()) + who;
  for (std::size_t k = 0; k < r.base.times.size(); ++k) {
    if (r.base.times[k] == 10.0) EXPECT_NEAR(r.base.rows[k][col_e], 0.2, 1e-9);
  }
  ASSERT_TRUE(r.events[1].reconverge_time);
  EXPECT_TRUE(r.base.voltage.final_error < 1e-3);
}

TEST(AgentSimulator, InvalidOptionsAreRefused) {
  const ClosedLoopModel m = two_triangles();
  AgentSimulationOptions o = ideal_options(1.0, 0.01);
  o.faults.push_back({0.5, FaultKind::kLinkDown, 0, 3, -1, std::nullopt});  // no such link
  EXPECT_THROW(simulate_agents(m, spread_state(m), o), InputError);
  o = ideal_options(1.0, 0.0);
  EXPECT_THROW(simulate_agents(m, spread_state(m), o), InputError);
  o = ideal_options(1.0, 0.01);
  o.communication.backup_leader = 1;
  o.faults.push_back({0.5, FaultKind::kLeaderFail, -1, -1, -1, std::nullopt});
  EXPECT_THROW(simulate_agents(m, spread_state(m), o), InputError);  // infinite timeout
}

}  // namespace
}  // namespace perron::sim
