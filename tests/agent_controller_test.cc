// AgentController is the per-agent law of control_law.hpp with a mailbox and a zero-order hold:
//   - its rates equal agent_derivative's set-point rates, bitwise, for every agent of random
//     fleets, when every neighbour's message is fresh (the averages come from the same
//     mailbox_averages / accumulate_messages in the same ascending-sender order);
//   - one step advances the set points by exactly h r_k, and they ramp linearly in between;
//   - the published message is make_message of the measurement, stamped (id, k, t_k);
//   - a stale sender is skipped exactly as the mailbox's averages skip it;
//   - a re-designed row is used from the next step; a row for another agent is refused.
#include "perron/comm/agent_controller.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "model_support.hpp"
#include "perron/closed_loop.hpp"
#include "perron/comm/model_rows.hpp"
#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron::comm {
namespace {

ClosedLoopModel random_model(int n, int leaders, std::mt19937_64& rng) {
  return testing::random_model_on(testing::random_strong_graph(n, 2 * n, rng), leaders, rng);
}

SetPoints set_points_of(const AgentState& s) { return {s.vn, s.q, s.p}; }

TEST(AgentController, RatesEqualTheLawAndTheHoldAdvancesByPeriodTimesRate) {
  std::mt19937_64 rng(8101);
  for (int trial = 0; trial < 20; ++trial) {
    const ClosedLoopModel m = random_model(2 + trial, 1 + trial % 3, rng);
    const NodeIndex n = m.num_agents();
    const auto x = testing::random_state(m, rng);
    const auto refs = model_references(m);
    const std::vector<WeightRow> rows = weight_rows(m);
    std::vector<double> dx(x.size());
    closed_loop_rhs_agentwise(m, refs, x, dx);
    const double h = 0.01 * (1 + trial % 5), t = 3.0;
    for (NodeIndex i = 0; i < n; ++i) {
      const auto iu = static_cast<std::size_t>(i);
      const AgentState si = agent_state(x, n, i);
      AgentController c(i, m.agents[iu], m.gains, rows[iu], set_points_of(si),
                        AgentControllerOptions{h, MailboxOptions{0.5}});
      for (const SenderWeight& w : rows[iu].entries) {
        AgentMessage msg = make_message(m.agents[static_cast<std::size_t>(w.sender)], m.gains,
                                        agent_state(x, n, w.sender));
        msg.stamp = {w.sender, 1, t - 0.25};
        ASSERT_EQ(c.deliver(msg, t - 0.125), Acceptance::kAccepted);
      }
      const Measurement y = AbstractPlant::measure(m.agents[iu].droop_q, si);
      const ControllerStep s = c.step(y, t);
      EXPECT_EQ(s.rates.vn, dx[iu]) << trial << " " << i;
      EXPECT_EQ(s.rates.q, dx[static_cast<std::size_t>(n) + iu]);
      EXPECT_EQ(s.rates.p, dx[3 * static_cast<std::size_t>(n) + iu]);
      EXPECT_EQ(s.averages.missing, 0u);
      EXPECT_EQ(s.averages.used, rows[iu].entries.size());
      EXPECT_EQ(c.counters().max_age_used, 0.125);
      EXPECT_EQ(c.counters().max_age_since_send_used, 0.25);
      // ZOH: sp_{k+1} = sp_k + h r_k, linear in between, held at the end.
      EXPECT_EQ(c.set_points().vn, si.vn + h * s.rates.vn);
      EXPECT_EQ(c.set_points().q, si.q + h * s.rates.q);
      EXPECT_EQ(c.set_points().p, si.p + h * s.rates.p);
      const SetPoints mid = c.set_points_at(t + h / 2);
      // (t + h/2) - t is h/2 up to one rounding of t's magnitude.
      EXPECT_NEAR(mid.q, si.q + h / 2 * s.rates.q, 8e-16 * t * std::abs(s.rates.q) + 1e-16);
      EXPECT_EQ(c.set_points_at(t + 5 * h).p, c.set_points().p);
      EXPECT_EQ(c.set_points_at(t).vn, si.vn);
      // The message is the law's, stamped.
      const AgentMessage expect = make_message(m.agents[iu], m.gains, y);
      EXPECT_EQ(s.message.v, expect.v);
      EXPECT_EQ(s.message.ed, expect.ed);
      EXPECT_EQ(s.message.stamp.sender, i);
      EXPECT_EQ(s.message.stamp.sequence, 1u);
      EXPECT_EQ(s.message.stamp.send_time, t);
      EXPECT_EQ(c.step(y, t + h).message.stamp.sequence, 2u);
      EXPECT_EQ(c.counters().steps, 2u);
    }
  }
}

TEST(AgentController, StaleSenderIsSkippedAndARedesignedRowIsUsedNextStep) {
  std::mt19937_64 rng(8102);
  const ClosedLoopModel m = random_model(6, 2, rng);
  const NodeIndex n = m.num_agents();
  const auto x = testing::random_state(m, rng);
  const std::vector<WeightRow> rows = weight_rows(m);
  // An agent with at least two in-neighbours.
  NodeIndex i = 0;
  while (rows[static_cast<std::size_t>(i)].entries.size() < 2) ++i;
  const auto iu = static_cast<std::size_t>(i);
  const double timeout = 0.1;
  AgentController c(i, m.agents[iu], m.gains, rows[iu], set_points_of(agent_state(x, n, i)),
                    AgentControllerOptions{0.01, MailboxOptions{timeout}});
  const NodeIndex gone = rows[iu].entries.front().sender;
  for (const SenderWeight& w : rows[iu].entries) {
    AgentMessage msg = make_message(m.agents[static_cast<std::size_t>(w.sender)], m.gains,
                                    agent_state(x, n, w.sender));
    msg.stamp = {w.sender, 1, 0.0};
    c.deliver(msg, w.sender == gone ? 0.0 : 0.95);
  }
  const Measurement y = AbstractPlant::measure(m.agents[iu].droop_q, agent_state(x, n, i));
  const double t = 1.0;  // gone's message is 1.0 s old > timeout
  const ControllerStep s = c.step(y, t);
  EXPECT_EQ(s.averages.missing, 1u);
  // Oracle: the mailbox's averages with the gone sender's entry erased from the row.
  WeightRow without = rows[iu];
  ASSERT_TRUE(without.erase(gone));
  const RowAverages oracle = mailbox_averages(c.mailbox(), without, t);
  const SetPointRates r = secondary_rates(m.agents[iu], m.gains, y, oracle.averages);
  EXPECT_EQ(s.rates.vn, r.vn);
  EXPECT_EQ(s.rates.p, r.p);

  // A re-designed row doubling every weight changes the next step's averages accordingly.
  WeightRow doubled = without;
  for (SenderWeight& w : doubled.entries) {
    w.voltage *= 2;
    w.reactive *= 2;
    w.power *= 2;
  }
  c.set_row(doubled);
  EXPECT_EQ(c.counters().rows_installed, 1u);
  const ControllerStep s2 = c.step(y, t + 0.01);
  EXPECT_DOUBLE_EQ(s2.averages.averages.q, 2 * oracle.averages.q);
  EXPECT_DOUBLE_EQ(s2.averages.averages.ed, 2 * oracle.averages.ed);

  WeightRow other = rows[(iu + 1) % rows.size()];
  EXPECT_THROW(c.set_row(other), InputError);
  EXPECT_THROW(
      AgentController(i, m.agents[iu], m.gains, rows[iu], {}, AgentControllerOptions{0.0, {}}),
      InputError);
}

TEST(AgentController, IsolatedAgentKeepsItsValuesAndALeaderTracks) {
  // Empty row: the self-loop design makes every consensus term vanish, so a follower's rates
  // are zero and a leader's voltage rate is kV b (kappa Vr - V) (control_law.hpp with avg = own).
  AgentParameters follower{1.1, 0.4, 0.7, 0.0, 1.0};
  AgentParameters leader{1.05, 0.3, 0.9, 0.8, 1.02};
  const ControlGains g{2, 3, 4, 5, 10, 1};
  const Measurement y{0.97, 0.2, -0.1, 0.6};
  AgentController f(2, follower, g, WeightRow{2, {}}, {}, {});
  const ControllerStep sf = f.step(y, 0.0);
  EXPECT_EQ(sf.rates.vn, 0.0);
  EXPECT_EQ(sf.rates.q, 0.0);
  EXPECT_EQ(sf.rates.p, 0.0);
  AgentController l(3, leader, g, WeightRow{3, {}}, {}, AgentControllerOptions{0.01, {}, 41});
  const ControllerStep sl = l.step(y, 0.0);
  EXPECT_DOUBLE_EQ(sl.rates.vn,
                   g.k_voltage * leader.pinning_gain * (leader.kappa * leader.reference - y.v));
  EXPECT_EQ(sl.message.stamp.sequence, 42u);  // continues above sequence_start
  // A load picked up mid-interval shifts the ramp, keeping its rate.
  const SetPoints before = l.set_points_at(0.005);
  l.shift_set_points({0.0, 0.1, -0.2});
  const SetPoints after = l.set_points_at(0.005);
  EXPECT_DOUBLE_EQ(after.q, before.q + 0.1);
  EXPECT_DOUBLE_EQ(after.p, before.p - 0.2);
  EXPECT_EQ(after.vn, before.vn);
}

}  // namespace
}  // namespace perron::comm
