// Properties of the CSR graph: rows sorted, every link stored exactly once, the transpose maps
// back to the same links, and bad link lists are rejected with the right FILE:LINE.
#include "perron/graph.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

std::vector<std::string> numbered_ids(int n) { return testing::numbered_ids(n, "v"); }

// Distinct random links without self-loops, in random order.
std::vector<Link> random_links(int n, int attempts, std::mt19937_64& rng) {
  std::uniform_int_distribution<NodeIndex> pick(0, n - 1);
  std::set<std::pair<NodeIndex, NodeIndex>> seen;
  std::vector<Link> links;
  for (int k = 0; k < attempts; ++k) {
    const NodeIndex s = pick(rng), t = pick(rng);
    if (s != t && seen.emplace(s, t).second) links.push_back({s, t});
  }
  return links;
}

std::multiset<std::pair<NodeIndex, NodeIndex>> as_multiset(const std::vector<Link>& links) {
  std::multiset<std::pair<NodeIndex, NodeIndex>> out;
  for (const Link& l : links) out.emplace(l.source, l.target);
  return out;
}

using testing::expect_input_error;

TEST(Graph, CsrRowsSortedAndEveryLinkExactlyOnce) {
  std::mt19937_64 rng(20240601);
  for (int trial = 0; trial < 200; ++trial) {
    const int n = 1 + static_cast<int>(rng() % 40);
    const std::vector<Link> links = random_links(n, static_cast<int>(rng() % (3 * n * n + 1)), rng);
    const Graph g = Graph::from_links(numbered_ids(n), links);
    ASSERT_EQ(g.num_nodes(), n);
    ASSERT_EQ(g.num_links(), static_cast<LinkIndex>(links.size()));
    const auto offsets = g.row_offsets();
    ASSERT_EQ(offsets.size(), static_cast<std::size_t>(n) + 1);
    EXPECT_EQ(offsets.front(), 0);
    EXPECT_EQ(offsets.back(), g.num_links());
    for (NodeIndex i = 0; i < n; ++i) {
      const auto row = g.in_neighbours(i);
      // Strictly ascending: sorted and no repeats.
      EXPECT_TRUE(std::adjacent_find(row.begin(), row.end(),
                                     [](NodeIndex a, NodeIndex b) { return a >= b; }) == row.end());
    }
    EXPECT_EQ(as_multiset(g.links()), as_multiset(links));
  }
}

TEST(Graph, LinksAreInCsrOrder) {
  const Graph g = Graph::from_links({"a", "b", "c"}, std::vector<Link>{{2, 0}, {1, 0}, {0, 2}});
  const std::vector<Link> links = g.links();
  ASSERT_EQ(links.size(), 3u);
  // By target, then source.
  EXPECT_EQ(links[0].source, 1);
  EXPECT_EQ(links[0].target, 0);
  EXPECT_EQ(links[1].source, 2);
  EXPECT_EQ(links[1].target, 0);
  EXPECT_EQ(links[2].source, 0);
  EXPECT_EQ(links[2].target, 2);
}

TEST(Graph, TransposeMapsBackToTheSameLinks) {
  std::mt19937_64 rng(77);
  for (int trial = 0; trial < 200; ++trial) {
    const int n = 1 + static_cast<int>(rng() % 30);
    const Graph g = Graph::from_links(numbered_ids(n), random_links(n, 2 * n * n, rng));
    const TransposedPattern t = transpose(g);
    ASSERT_EQ(t.row_offsets.size(), static_cast<std::size_t>(n) + 1);
    ASSERT_EQ(t.out_neighbours.size(), static_cast<std::size_t>(g.num_links()));
    ASSERT_EQ(t.link_position.size(), static_cast<std::size_t>(g.num_links()));
    const auto offsets = g.row_offsets();
    const auto nbrs = g.in_neighbours();
    std::vector<int> hits(static_cast<std::size_t>(g.num_links()), 0);
    for (NodeIndex j = 0; j < n; ++j) {
      const auto b = t.row_offsets[static_cast<std::size_t>(j)];
      const auto e = t.row_offsets[static_cast<std::size_t>(j) + 1];
      for (auto p = b; p < e; ++p) {
        const NodeIndex i = t.out_neighbours[static_cast<std::size_t>(p)];
        const LinkIndex k = t.link_position[static_cast<std::size_t>(p)];
        if (p > b) EXPECT_LT(t.out_neighbours[static_cast<std::size_t>(p) - 1], i);
        // Position k must be the link j -> i in the graph's own arrays.
        ASSERT_GE(k, offsets[static_cast<std::size_t>(i)]);
        ASSERT_LT(k, offsets[static_cast<std::size_t>(i) + 1]);
        EXPECT_EQ(nbrs[static_cast<std::size_t>(k)], j);
        ++hits[static_cast<std::size_t>(k)];
      }
    }
    EXPECT_TRUE(std::all_of(hits.begin(), hits.end(), [](int h) { return h == 1; }));
  }
}

TEST(Graph, FindMapsIdsToIndices) {
  const Graph g = Graph::from_links({"x", "y", "z"}, std::vector<Link>{{0, 1}});
  EXPECT_EQ(g.find("x"), 0);
  EXPECT_EQ(g.find("z"), 2);
  EXPECT_FALSE(g.find("w").has_value());
  EXPECT_EQ(g.id(1), "y");
}

TEST(Graph, AgentsWithoutLinksExist) {
  const Graph g = Graph::from_links({"a", "b"}, std::vector<Link>{});
  EXPECT_EQ(g.num_nodes(), 2);
  EXPECT_EQ(g.num_links(), 0);
  EXPECT_TRUE(g.in_neighbours(1).empty());
}

TEST(Graph, SelfLoopReportsItsLine) {
  const std::vector<Link> links{{0, 1}, {1, 1}, {1, 0}};
  const InputError e = expect_input_error([&] {
    Graph::from_links({"a", "b"}, links, LinkOrigin{"g.csv", {2, 3, 5}});
  });
  EXPECT_EQ(e.file(), "g.csv");
  EXPECT_EQ(e.line(), 3);
  EXPECT_NE(std::string(e.what()).find("self-loop on agent 'b'"), std::string::npos) << e.what();
}

TEST(Graph, DuplicateReportsTheRepeatAndTheFirstLine) {
  const std::vector<Link> links{{0, 1}, {1, 0}, {0, 1}};
  const InputError e = expect_input_error([&] {
    Graph::from_links({"a", "b"}, links, LinkOrigin{"g.csv", {2, 3, 7}});
  });
  EXPECT_EQ(e.file(), "g.csv");
  EXPECT_EQ(e.line(), 7);
  EXPECT_NE(std::string(e.what()).find("duplicate link a -> b"), std::string::npos) << e.what();
  EXPECT_NE(std::string(e.what()).find("line 2"), std::string::npos) << e.what();
}

TEST(Graph, ReportsTheEarliestProblem) {
  // Duplicate (line 4) before a self-loop (line 9): the duplicate is reported, even though
  // self-loops are found in an earlier pass.
  {
    const std::vector<Link> links{{0, 1}, {0, 1}, {2, 2}};
    const InputError e = expect_input_error([&] {
      Graph::from_links({"a", "b", "c"}, links, LinkOrigin{"f", {2, 4, 9}});
    });
    EXPECT_EQ(e.line(), 4) << e.what();
  }
  // Two duplicates in different rows: the one on the earlier line, whatever the row order.
  {
    const std::vector<Link> links{{2, 1}, {0, 2}, {0, 2}, {2, 1}};
    const InputError e = expect_input_error([&] {
      Graph::from_links({"a", "b", "c"}, links, LinkOrigin{"f", {1, 2, 3, 4}});
    });
    EXPECT_EQ(e.line(), 3) << e.what();
  }
  // Random: the reported line is the first line whose link repeats or is a self-loop.
  std::mt19937_64 rng(5);
  for (int trial = 0; trial < 300; ++trial) {
    const int n = 2 + static_cast<int>(rng() % 6);
    std::uniform_int_distribution<NodeIndex> pick(0, n - 1);
    std::vector<Link> links;
    std::vector<int> lines;
    for (int k = 0; k < 10; ++k) {
      links.push_back({pick(rng), pick(rng)});
      lines.push_back(10 + 2 * k);
    }
    int expected = 0;
    std::set<std::pair<NodeIndex, NodeIndex>> seen;
    for (std::size_t k = 0; k < links.size() && expected == 0; ++k) {
      if (links[k].source == links[k].target ||
          !seen.emplace(links[k].source, links[k].target).second) {
        expected = lines[k];
      }
    }
    if (expected == 0) continue;
    const InputError e = expect_input_error([&] {
      Graph::from_links(numbered_ids(n), links, LinkOrigin{"f", lines});
    });
    EXPECT_EQ(e.line(), expected) << e.what();
  }
}

TEST(Graph, ErrorsWithoutOriginLinesHaveNoLine) {
  const InputError e = expect_input_error([] {
    Graph::from_links({"a", "b"}, std::vector<Link>{{0, 0}}, LinkOrigin{"f", {}});
  });
  EXPECT_EQ(e.file(), "f");
  EXPECT_EQ(e.line(), 0);
}

TEST(Graph, RejectsBadIdLists) {
  EXPECT_THROW(Graph::from_links({}, std::vector<Link>{}), InputError);
  const InputError dup = expect_input_error([] {
    Graph::from_links({"a", "b", "a"}, std::vector<Link>{});
  });
  EXPECT_NE(std::string(dup.what()).find("duplicate agent id 'a'"), std::string::npos);
  EXPECT_THROW(Graph::from_links({"a", ""}, std::vector<Link>{}), InputError);
}

TEST(Graph, RejectsIndicesOutOfRange) {
  EXPECT_THROW(Graph::from_links({"a", "b"}, std::vector<Link>{{0, 2}}), InputError);
  EXPECT_THROW(Graph::from_links({"a", "b"}, std::vector<Link>{{-1, 0}}), InputError);
}

}  // namespace
}  // namespace perron
