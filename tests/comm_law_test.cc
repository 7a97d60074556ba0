// The communication seams tied to the law. Agents that send stamped messages through ideal
// links into mailboxes, and compute agent_derivative from the mailbox averages with
// sender-keyed rows, evaluate exactly the right-hand side of the vectorised simulator:
//   - bitwise equal to closed_loop_rhs_agentwise and closed_loop_rhs_weighted (same products,
//     summed in the same ascending-sender order);
//   - equal to the structured closed_loop_rhs within the floating-point error bound of the two
//     summation orders;
//   - bitwise the same for any delivery order, with older rounds, duplicates and shuffling mixed
//     in (the mailbox keeps the newest sequence per sender);
//   - a sender gone from one receiver (its row entry erased, or its message stale) changes that
//     receiver's derivative and no other, and gives what the law gives with that link's weights
//     set to zero.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <vector>

#include "model_support.hpp"
#include "perron/closed_loop.hpp"
#include "perron/comm/link.hpp"
#include "perron/comm/mailbox.hpp"
#include "perron/comm/model_rows.hpp"
#include "perron/comm/weight_row.hpp"
#include "test_support.hpp"

namespace perron::comm {
namespace {

ClosedLoopModel random_model(int n, int leaders, std::mt19937_64& rng) {
  return testing::random_model_on(testing::random_strong_graph(n, 2 * n, rng), leaders, rng);
}

using testing::random_state;

struct Delivery {
  NodeIndex receiver;
  AgentMessage message;
  double arrival;
};

// Every agent makes its message from state x, stamped (j, sequence, t), and sends it on each of
// its out-links; one IdealLink per directed link decides the arrival.
std::vector<Delivery> send_round(const ClosedLoopModel& m, std::span<const double> x,
                                 std::uint64_t sequence, double t,
                                 std::vector<std::unique_ptr<LinkModel>>& links) {
  const NodeIndex n = m.num_agents();
  std::vector<Delivery> out;
  const auto offsets = m.graph.row_offsets();
  const auto nbrs = m.graph.in_neighbours();
  for (NodeIndex i = 0; i < n; ++i) {
    for (auto k = offsets[static_cast<std::size_t>(i)];
         k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      const NodeIndex j = nbrs[static_cast<std::size_t>(k)];
      AgentMessage msg =
          make_message(m.agents[static_cast<std::size_t>(j)], m.gains, agent_state(x, n, j));
      msg.stamp = {j, sequence, t};
      if (auto arrival = links[static_cast<std::size_t>(k)]->transmit(msg, t)) {
        out.push_back({i, msg, *arrival});
      }
    }
  }
  return out;
}

// The agent-level right-hand side: each agent's derivative from its own mailbox and row.
std::vector<double> mailbox_rhs(const ClosedLoopModel& m, std::span<const double> refs,
                                std::span<const double> x, const std::vector<Mailbox>& boxes,
                                const std::vector<WeightRow>& rows, double now) {
  const NodeIndex n = m.num_agents();
  const auto nu = static_cast<std::size_t>(n);
  std::vector<double> dx(x.size());
  AverageScratch scratch;
  for (NodeIndex i = 0; i < n; ++i) {
    const auto iu = static_cast<std::size_t>(i);
    const RowAverages avg = mailbox_averages(boxes[iu], rows[iu], now, scratch);
    AgentParameters a = m.agents[iu];
    a.reference = refs[iu];
    const AgentDerivative d = agent_derivative(a, m.gains, agent_state(x, n, i), avg.averages);
    dx[iu] = d.vn;
    dx[nu + iu] = d.q;
    dx[2 * nu + iu] = d.e;
    dx[3 * nu + iu] = d.p;
  }
  return dx;
}

std::vector<Mailbox> mailboxes(NodeIndex n, double timeout) {
  std::vector<Mailbox> boxes;
  for (NodeIndex i = 0; i < n; ++i) boxes.emplace_back(i, MailboxOptions{timeout});
  return boxes;
}

std::vector<std::unique_ptr<LinkModel>> ideal_links(const ClosedLoopModel& m) {
  std::vector<std::unique_ptr<LinkModel>> links;
  for (LinkIndex k = 0; k < m.graph.num_links(); ++k)
    links.push_back(std::make_unique<IdealLink>());
  return links;
}

void expect_bitwise(const std::vector<double>& a, const std::vector<double>& b, int trial) {
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t k = 0; k < a.size(); ++k)
    EXPECT_EQ(a[k], b[k]) << "trial " << trial << " k " << k;
}

constexpr double kTimeout = 0.1;

TEST(CommLaw, IdealLinksIntoMailboxesGiveTheSimulatorsRightHandSide) {
  std::mt19937_64 rng(8061);
  for (int trial = 0; trial < 25; ++trial) {
    const ClosedLoopModel m = random_model(2 + trial, 1 + trial % 3, rng);
    const NodeIndex n = m.num_agents();
    const auto refs = model_references(m);
    const auto x = random_state(m, rng);
    const std::vector<WeightRow> rows = weight_rows(m);
    auto links = ideal_links(m);
    std::vector<Mailbox> boxes = mailboxes(n, kTimeout);
    const double t = 1.5;
    for (const Delivery& d : send_round(m, x, 1, t, links)) {
      ASSERT_EQ(d.arrival, t);  // ideal: at once
      ASSERT_EQ(boxes[static_cast<std::size_t>(d.receiver)].deliver(d.message, d.arrival),
                Acceptance::kAccepted);
    }
    const std::vector<double> got = mailbox_rhs(m, refs, x, boxes, rows, t);

    std::vector<double> agentwise(x.size()), weighted(x.size()), fast(x.size());
    std::vector<double> work(rhs_workspace_size(m));
    closed_loop_rhs_agentwise(m, refs, x, agentwise);
    closed_loop_rhs_weighted(m, refs, x, weighted, work);
    expect_bitwise(got, agentwise, trial);
    expect_bitwise(got, weighted, trial);

    // The structured path sums (v_i/s_i) sum_j v_j m_j instead of sum_j (w_ij/l) m_j. Both are
    // within (deg + 4) u sum|terms| of the exact value (u = 2^-53, recursive summation of deg
    // products plus the law's few operations), so they differ by at most twice that, times the
    // gains that multiply the averages; a factor 4 covers the products' own roundings.
    ASSERT_TRUE(m.structured);
    closed_loop_rhs(m, refs, x, fast, work);
    const double u = std::numeric_limits<double>::epsilon() / 2;
    const auto nu = static_cast<std::size_t>(n);
    const ControlGains& g = m.gains;
    const double gain = std::max({g.k_voltage, g.k_reactive, g.k_power, g.k_energy});
    for (NodeIndex i = 0; i < n; ++i) {
      const auto iu = static_cast<std::size_t>(i);
      const AgentParameters& a = m.agents[iu];
      double terms = 0.0;  // sum of |every term| entering agent i's derivative
      for (const SenderWeight& w : rows[iu].entries) {
        const AgentMessage mj = make_message(m.agents[static_cast<std::size_t>(w.sender)], g,
                                             agent_state(x, n, w.sender));
        terms += std::abs(w.voltage * mj.v) + std::abs(w.reactive * mj.q) +
                 std::abs(w.power * mj.p) + std::abs(w.power * mj.ed);
      }
      const AgentMessage mi = make_message(a, g, agent_state(x, n, i));
      terms += std::abs(mi.v) * (1 + a.pinning_gain) + std::abs(mi.q) + std::abs(mi.p) +
               std::abs(mi.ed) + a.pinning_gain * a.kappa * refs[iu];
      const auto deg = static_cast<double>(rows[iu].entries.size());
      const double tol = 4 * 2 * (deg + 4) * u * gain * (1 + a.droop_q) * terms;
      for (std::size_t block = 0; block < 4; ++block) {
        EXPECT_NEAR(got[block * nu + iu], fast[block * nu + iu], tol)
            << "trial " << trial << " agent " << i << " block " << block;
      }
    }
  }
}

TEST(CommLaw, DeliveryOrderDoesNotMatter) {
  std::mt19937_64 rng(8062);
  for (int trial = 0; trial < 20; ++trial) {
    const ClosedLoopModel m = random_model(2 + trial, 1 + trial % 2, rng);
    const NodeIndex n = m.num_agents();
    const auto refs = model_references(m);
    const auto x_old = random_state(m, rng);
    const auto x = random_state(m, rng);
    const std::vector<WeightRow> rows = weight_rows(m);
    auto links = ideal_links(m);
    // Two rounds (the older one must lose whatever its arrival position), every message of the
    // newer round twice (duplicates), all shuffled.
    std::vector<Delivery> all = send_round(m, x_old, 7, 1.0, links);
    const std::vector<Delivery> fresh = send_round(m, x, 8, 1.01, links);
    all.insert(all.end(), fresh.begin(), fresh.end());
    all.insert(all.end(), fresh.begin(), fresh.end());
    std::vector<double> agentwise(x.size());
    closed_loop_rhs_agentwise(m, refs, x, agentwise);
    for (int order = 0; order < 4; ++order) {
      std::shuffle(all.begin(), all.end(), rng);
      std::vector<Mailbox> boxes = mailboxes(n, kTimeout);
      for (const Delivery& d : all) {
        // Delivered at the latest arrival, as a simulator draining its queue at t would.
        boxes[static_cast<std::size_t>(d.receiver)].deliver(d.message, 1.01);
      }
      expect_bitwise(mailbox_rhs(m, refs, x, boxes, rows, 1.01), agentwise, trial);
      std::uint64_t accepted = 0, rejected = 0;
      for (const Mailbox& b : boxes) {
        accepted += b.counters().accepted;
        rejected += b.counters().replayed + b.counters().out_of_order + b.counters().invalid;
        EXPECT_EQ(b.counters().invalid, 0u);
      }
      EXPECT_EQ(accepted + rejected, all.size());
      // Each link accepts its newest message, and its older one too when that came first.
      EXPECT_GE(accepted, fresh.size());
      EXPECT_LE(accepted, 2 * fresh.size());
    }
  }
}

TEST(CommLaw, ASenderGoneChangesExactlyItsReceiversDerivative) {
  std::mt19937_64 rng(8063);
  for (int trial = 0; trial < 25; ++trial) {
    const ClosedLoopModel m = random_model(3 + trial, 1 + trial % 3, rng);
    const NodeIndex n = m.num_agents();
    const auto nu = static_cast<std::size_t>(n);
    const auto refs = model_references(m);
    const auto x = random_state(m, rng);
    const std::vector<WeightRow> rows = weight_rows(m);
    auto links = ideal_links(m);
    const double t = 2.0;
    const std::vector<Delivery> round = send_round(m, x, 1, t, links);

    // The link k = (j -> i) that goes.
    const std::vector<Link> all_links = m.graph.links();
    std::uniform_int_distribution<std::size_t> pick(0, all_links.size() - 1);
    const std::size_t k = pick(rng);
    const NodeIndex i = all_links[k].target, j = all_links[k].source;
    const auto iu = static_cast<std::size_t>(i);

    // Oracle: the law with that link's weights set to zero (same CSR, same summation order;
    // adding +0.0 * m_j leaves a sum unchanged).
    ClosedLoopModel cut = m;
    cut.scaled_voltage[k] = cut.scaled_reactive[k] = cut.scaled_power[k] = 0.0;
    std::vector<double> expect(x.size()), full(x.size());
    closed_loop_rhs_agentwise(cut, refs, x, expect);
    closed_loop_rhs_agentwise(m, refs, x, full);

    // (a) the entry erased from i's row: the designer removed the link.
    std::vector<WeightRow> erased = rows;
    ASSERT_TRUE(erased[iu].erase(j));
    std::vector<Mailbox> boxes = mailboxes(n, kTimeout);
    for (const Delivery& d : round)
      boxes[static_cast<std::size_t>(d.receiver)].deliver(d.message, t);
    const std::vector<double> a = mailbox_rhs(m, refs, x, boxes, erased, t);

    // (b) the row intact but j's message to i stale: it arrived more than the timeout ago.
    std::vector<Mailbox> late = mailboxes(n, kTimeout);
    for (const Delivery& d : round) {
      const bool gone = d.receiver == i && d.message.stamp.sender == j;
      late[static_cast<std::size_t>(d.receiver)].deliver(d.message, gone ? t - 2 * kTimeout : t);
    }
    const std::vector<double> b = mailbox_rhs(m, refs, x, late, rows, t);
    EXPECT_EQ(mailbox_averages(late[iu], rows[iu], t).missing, 1u);

    expect_bitwise(a, expect, trial);
    expect_bitwise(b, expect, trial);
    for (std::size_t r = 0; r < nu; ++r) {
      for (std::size_t block = 0; block < 4; ++block) {
        const std::size_t at = block * nu + r;
        // Only receiver i's Vn, Q and P derivatives read neighbours (dE/dt is local).
        if (r == iu && block != 2) {
          EXPECT_NE(a[at], full[at]) << "trial " << trial << " block " << block;
        } else {
          EXPECT_EQ(a[at], full[at]) << "trial " << trial << " agent " << r << " block " << block;
        }
      }
    }
  }
}

}  // namespace
}  // namespace perron::comm
