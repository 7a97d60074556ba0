// Sender-keyed weight rows: built from CSR-aligned arrays they hold exactly the CSR's weights
// under each sender; lookups, removal and insertion keep the order; validate names violations.
#include "perron/comm/weight_row.hpp"

#include <gtest/gtest.h>

#include <random>
#include <vector>

#include "test_support.hpp"

namespace perron::comm {
namespace {

TEST(WeightRow, RowsFromCsrHoldEachLinksWeightsUnderItsSender) {
  std::mt19937_64 rng(61);
  for (int trial = 0; trial < 20; ++trial) {
    const Graph g = testing::random_strong_graph(2 + trial, 3 * trial, rng);
    const auto m = static_cast<std::size_t>(g.num_links());
    std::vector<double> wv(m), wq(m), wp(m);
    std::uniform_real_distribution<double> u(0.1, 2.0);
    for (std::size_t k = 0; k < m; ++k) wv[k] = u(rng), wq[k] = u(rng), wp[k] = u(rng);
    const std::vector<WeightRow> rows = weight_rows(g, wv, wq, wp);
    ASSERT_EQ(rows.size(), static_cast<std::size_t>(g.num_nodes()));
    std::size_t total = 0;
    for (const Link& l : g.links()) {
      // The k-th link of the CSR is found by (target, source), not by position.
      const auto offsets = g.row_offsets();
      const auto nbrs = g.in_neighbours(l.target);
      const auto k =
          static_cast<std::size_t>(offsets[static_cast<std::size_t>(l.target)]) +
          static_cast<std::size_t>(std::find(nbrs.begin(), nbrs.end(), l.source) - nbrs.begin());
      const SenderWeight* w = rows[static_cast<std::size_t>(l.target)].find(l.source);
      ASSERT_NE(w, nullptr);
      EXPECT_EQ(w->voltage, wv[k]);
      EXPECT_EQ(w->reactive, wq[k]);
      EXPECT_EQ(w->power, wp[k]);
    }
    for (const WeightRow& r : rows) {
      EXPECT_NO_THROW(r.validate());
      total += r.entries.size();
      for (NodeIndex j = 0; j < g.num_nodes(); ++j) {
        const auto in = g.in_neighbours(r.receiver);
        EXPECT_EQ(r.find(j) != nullptr, std::find(in.begin(), in.end(), j) != in.end());
      }
    }
    EXPECT_EQ(total, m);
  }
}

TEST(WeightRow, EraseAndSetKeepTheRowSortedAndValid) {
  WeightRow row{5, {{1, 1, 1, 1}, {3, 3, 3, 3}, {7, 7, 7, 7}}};
  EXPECT_TRUE(row.erase(3));
  EXPECT_FALSE(row.erase(3));
  EXPECT_EQ(row.find(3), nullptr);
  row.set({4, 4, 4, 4});
  row.set({0, 0.5, 0.5, 0.5});
  row.set({7, 9, 9, 9});  // replaces
  ASSERT_EQ(row.entries.size(), 4u);
  const NodeIndex expect[] = {0, 1, 4, 7};
  for (std::size_t k = 0; k < 4; ++k) EXPECT_EQ(row.entries[k].sender, expect[k]);
  EXPECT_EQ(row.find(7)->voltage, 9.0);
  EXPECT_NO_THROW(row.validate());
}

TEST(WeightRow, ValidateNamesTheViolatedConstraint) {
  struct Case {
    WeightRow row;
    const char* says;
  };
  const Case cases[] = {
      {{-1, {}}, "receiver must be >= 0"},
      {{2, {{-3, 1, 1, 1}}}, "sender must be >= 0"},
      {{2, {{2, 1, 1, 1}}}, "not its own neighbour"},
      {{2, {{4, 1, 1, 1}, {3, 1, 1, 1}}}, "strictly ascending (previous 4)"},
      {{2, {{3, 1, 1, 1}, {3, 1, 1, 1}}}, "strictly ascending"},
      {{2, {{3, 1, -0.5, 1}}}, "reactive weight -0.5"},
      {{2, {{3, 1, 1, std::numeric_limits<double>::infinity()}}}, "power weight inf"},
  };
  for (const Case& c : cases) {
    const InputError e = testing::expect_input_error([&] { c.row.validate(); });
    EXPECT_NE(std::string(e.what()).find(c.says), std::string::npos) << e.what();
  }
}

TEST(WeightRow, RowsRefuseArraysOfTheWrongSize) {
  const Graph g = testing::example_graph();
  const std::vector<double> ok(static_cast<std::size_t>(g.num_links()), 1.0), short_(2, 1.0);
  const InputError e = testing::expect_input_error([&] { weight_rows(g, ok, short_, ok); });
  EXPECT_NE(std::string(e.what()).find("sizes 5, 2, 5"), std::string::npos) << e.what();
}

}  // namespace
}  // namespace perron::comm
