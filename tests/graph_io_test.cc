// Reading and writing graphs: round trips, tolerated formatting, and one test per error case
// checking that InputError names the right file and line.
#include "perron/graph_io.hpp"

#include <gtest/gtest.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

namespace fs = std::filesystem;

// A fresh directory per test, removed afterwards.
class GraphIo : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::temp_directory_path() /
           ("perron_graph_io_" + std::to_string(::getpid()) + "_" + info->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  fs::path write(const std::string& name, const std::string& contents) {
    const fs::path p = dir_ / name;
    write_file_atomic(p, contents);
    return p;
  }

  fs::path dir_;
};

using testing::expect_input_error;

bool contains(const std::string& haystack, const std::string& needle) {
  return haystack.find(needle) != std::string::npos;
}

// Links as pairs of ids: equal for graphs that differ only in node order.
std::set<std::pair<std::string, std::string>> id_links(const Graph& g) {
  std::set<std::pair<std::string, std::string>> out;
  for (const Link& l : g.links()) out.emplace(g.id(l.source), g.id(l.target));
  return out;
}

std::set<std::string> id_set(const Graph& g) { return {g.ids().begin(), g.ids().end()}; }

Graph random_graph(int n, int attempts, std::mt19937_64& rng) {
  std::uniform_int_distribution<NodeIndex> pick(0, n - 1);
  std::set<std::pair<NodeIndex, NodeIndex>> seen;
  std::vector<Link> links;
  // A ring first, so that no agent is without links (an edge list cannot express one).
  for (NodeIndex i = 0; i < n; ++i) {
    const auto j = static_cast<NodeIndex>((i + 1) % n);
    seen.emplace(i, j);
    links.push_back({i, j});
  }
  for (int k = 0; k < attempts; ++k) {
    const NodeIndex s = pick(rng), t = pick(rng);
    if (s != t && seen.emplace(s, t).second) links.push_back({s, t});
  }
  std::shuffle(links.begin(), links.end(), rng);
  std::vector<std::string> ids;
  for (int i = 0; i < n; ++i)
    ids.push_back("agent-" + std::to_string(rng() % 1000000) + "_" + std::to_string(i));
  return Graph::from_links(ids, links);
}

// ---------------------------------------------------------------------------- edge CSV

TEST_F(GraphIo, ParsesLinksAndNodeOrderIsFirstAppearance) {
  const Graph g = parse_edge_csv("source,target\nb,a\na,c\nc,b\n", "g.csv");
  ASSERT_EQ(g.num_nodes(), 3);
  EXPECT_EQ(g.ids(), (std::vector<std::string>{"b", "a", "c"}));
  EXPECT_EQ(id_links(g),
            (std::set<std::pair<std::string, std::string>>{{"b", "a"}, {"a", "c"}, {"c", "b"}}));
}

TEST_F(GraphIo, ToleratesCrlfBomBlankLinesWhitespaceAndNoFinalNewline) {
  const std::string plain = "source,target\na,b\nb,c\nc,a\n";
  const Graph expected = parse_edge_csv(plain, "plain.csv");
  const std::vector<std::string> variants = {
      "source,target\r\na,b\r\nb,c\r\nc,a\r\n",
      "\xEF\xBB\xBFsource,target\na,b\nb,c\nc,a\n",
      "\n\nsource,target\n\na,b\n   \nb,c\n\r\nc,a\n\n\n",
      "source,target  \na,b \t\nb,c\r\nc,a",
      "source , target\na , b\n b,c\nc,a\n",
      "\xEF\xBB\xBFsource,target\r\n\r\na,b\r\nb,c\r\nc,a",
  };
  for (const std::string& text : variants) {
    const Graph g = parse_edge_csv(text, "v.csv");
    EXPECT_EQ(g.ids(), expected.ids()) << text;
    EXPECT_EQ(id_links(g), id_links(expected)) << text;
  }
}

TEST_F(GraphIo, LineNumbersArePhysicalLinesAfterBlankLinesAndCrlf) {
  // Line 1 BOM+header, 2 blank, 3 a,b, 4 blank (CRLF), 5 b,a, 6 duplicate a,b.
  const InputError e = expect_input_error([] {
    parse_edge_csv("\xEF\xBB\xBFsource,target\r\n\r\na,b\r\n\r\nb,a\r\na,b\r\n", "g.csv");
  });
  EXPECT_EQ(e.file(), "g.csv");
  EXPECT_EQ(e.line(), 6);
  EXPECT_TRUE(contains(e.what(), "duplicate link a -> b")) << e.what();
  EXPECT_TRUE(contains(e.what(), "first given on line 3")) << e.what();
}

TEST_F(GraphIo, SelfLoopHasFileAndLine) {
  const fs::path p = write("loop.csv", "source,target\na,b\nb,b\nb,a\n");
  const InputError e = expect_input_error([&] { read_edge_csv(p); });
  EXPECT_EQ(e.file(), p.string());
  EXPECT_EQ(e.line(), 3);
  EXPECT_TRUE(contains(e.what(), "self-loop on agent 'b'")) << e.what();
}

TEST_F(GraphIo, MissingFile) {
  const fs::path p = dir_ / "nope.csv";
  const InputError e = expect_input_error([&] { read_edge_csv(p); });
  EXPECT_EQ(e.file(), p.string());
  EXPECT_EQ(e.line(), 0);
  EXPECT_TRUE(contains(e.located(), p.string())) << e.located();
}

TEST_F(GraphIo, EmptyFileAndHeaderOnly) {
  for (const std::string text :
       {"", "\n\n", "\xEF\xBB\xBF", "source,target\n", "source,target\n\n  \n"}) {
    const fs::path p = write("e.csv", text);
    const InputError e = expect_input_error([&] { read_edge_csv(p); });
    EXPECT_EQ(e.file(), p.string());
    EXPECT_EQ(e.line(), 0);
    EXPECT_TRUE(contains(e.what(), "no links") || contains(e.what(), "empty file")) << e.what();
  }
  const InputError e = expect_input_error([] { parse_edge_csv("source,target\n", "h.csv"); });
  EXPECT_TRUE(contains(e.what(), "no links")) << e.what();
}

TEST_F(GraphIo, WrongHeader) {
  for (const std::string text : {"from,to\na,b\n", "source\na,b\n", "source,target,weight\na,b,1\n",
                                 "Source,Target\na,b\n", "a,b\nb,a\n"}) {
    const InputError e = expect_input_error([&] { parse_edge_csv(text, "h.csv"); });
    EXPECT_EQ(e.file(), "h.csv");
    EXPECT_EQ(e.line(), 1) << text;
    EXPECT_TRUE(contains(e.what(), "source,target")) << e.what();
  }
  // The header is the first non-blank line.
  const InputError e = expect_input_error([] { parse_edge_csv("\n\nnode,value\n", "h.csv"); });
  EXPECT_EQ(e.line(), 3);
}

TEST_F(GraphIo, WrongFieldCount) {
  {
    const InputError e =
        expect_input_error([] { parse_edge_csv("source,target\na,b\nb,c,d\n", "f.csv"); });
    EXPECT_EQ(e.file(), "f.csv");
    EXPECT_EQ(e.line(), 3);
    EXPECT_TRUE(contains(e.what(), "got 3")) << e.what();
  }
  {
    const InputError e =
        expect_input_error([] { parse_edge_csv("source,target\na,b\n\nlonely\n", "f.csv"); });
    EXPECT_EQ(e.line(), 4);
    EXPECT_TRUE(contains(e.what(), "got 1")) << e.what();
  }
}

TEST_F(GraphIo, EmptyId) {
  for (const std::string row : {",b", "a,", " , b", ","}) {
    const InputError e =
        expect_input_error([&] { parse_edge_csv("source,target\nx,y\n" + row + "\n", "f.csv"); });
    EXPECT_EQ(e.file(), "f.csv");
    EXPECT_EQ(e.line(), 3) << row;
    EXPECT_TRUE(contains(e.what(), "empty")) << e.what();
  }
}

TEST_F(GraphIo, FirstProblemInFileOrderIsReported) {
  // The duplicate on line 3 comes before the syntax error on line 4.
  const InputError e =
      expect_input_error([] { parse_edge_csv("source,target\na,b\na,b\nbroken\n", "f.csv"); });
  EXPECT_EQ(e.line(), 3) << e.what();
  // And a syntax error before a duplicate is the one reported.
  const InputError e2 =
      expect_input_error([] { parse_edge_csv("source,target\na,b\nbroken\na,b\n", "f.csv"); });
  EXPECT_EQ(e2.line(), 3) << e2.what();
  EXPECT_TRUE(contains(e2.what(), "fields")) << e2.what();
}

TEST_F(GraphIo, IdsAreCaseSensitiveAndMayContainSpaces) {
  const Graph g = parse_edge_csv("source,target\nA,a\nbattery 1,A\na,battery 1\n", "f.csv");
  EXPECT_EQ(g.ids(), (std::vector<std::string>{"A", "a", "battery 1"}));
}

TEST_F(GraphIo, EdgeCsvRoundTrip) {
  std::mt19937_64 rng(1234);
  for (int trial = 0; trial < 20; ++trial) {
    const int n = 2 + static_cast<int>(rng() % 50);
    const Graph g = random_graph(n, static_cast<int>(rng() % (n * n)), rng);
    const fs::path p = dir_ / "g.csv";
    write_edge_csv(p, g);
    const Graph back = read_edge_csv(p);
    EXPECT_EQ(id_set(back), id_set(g));
    EXPECT_EQ(id_links(back), id_links(g));
    // Writing the same graph twice gives the same bytes.
    const std::string first = read_file(p);
    write_edge_csv(p, g);
    EXPECT_EQ(read_file(p), first);
  }
}

TEST_F(GraphIo, EdgeCsvRoundTripLarge) {
  std::mt19937_64 rng(99);
  const Graph g = random_graph(20000, 90000, rng);
  ASSERT_GT(g.num_links(), 100000);
  const fs::path p = dir_ / "big.csv";
  write_edge_csv(p, g);
  const Graph back = read_graph(p);
  ASSERT_EQ(back.num_nodes(), g.num_nodes());
  ASSERT_EQ(back.num_links(), g.num_links());
  EXPECT_EQ(id_links(back), id_links(g));
}

TEST_F(GraphIo, WriterRejectsIdsItCannotRepresent) {
  const fs::path p = dir_ / "w.csv";
  for (const std::string bad : {std::string("a,b"), std::string("a\nb"), std::string(" a"),
                                std::string("a "), std::string("a\rb"), std::string("a\x1b[31m"),
                                std::string("a\tb"), std::string("a\0b", 3)}) {
    const Graph g = Graph::from_links({bad, "x"}, std::vector<Link>{{0, 1}, {1, 0}});
    EXPECT_THROW(write_edge_csv(p, g), InputError) << bad;
    EXPECT_FALSE(fs::exists(p));
  }
  // An agent without links would silently disappear from an edge list.
  const Graph isolated = Graph::from_links({"a", "b", "c"}, std::vector<Link>{{0, 1}, {1, 0}});
  const InputError e = expect_input_error([&] { write_edge_csv(p, isolated); });
  EXPECT_TRUE(contains(e.what(), "'c'")) << e.what();
  EXPECT_FALSE(fs::exists(p));
}

// ---------------------------------------------------------------------------- node values

Graph abc() {
  return Graph::from_links({"a", "b", "c"}, std::vector<Link>{{0, 1}, {1, 2}, {2, 0}});
}

TEST_F(GraphIo, NodeValuesInGraphOrder) {
  const std::vector<double> v =
      parse_node_values("\xEF\xBB\xBFnode,value\r\nc,3\r\n\r\na,0.5\r\nb,+2e-3", "v.csv", abc());
  EXPECT_EQ(v, (std::vector<double>{0.5, 2e-3, 3.0}));
}

TEST_F(GraphIo, NodeValuesRoundTripExactly) {
  std::mt19937_64 rng(4242);
  const Graph g = random_graph(500, 1000, rng);
  std::vector<double> values;
  std::uniform_real_distribution<double> exponent(-300, 300);
  for (NodeIndex i = 0; i < g.num_nodes(); ++i) {
    // Awkward doubles: random mantissas over a huge exponent range, plus the extremes.
    values.push_back(std::pow(10.0, exponent(rng)) *
                     std::uniform_real_distribution<double>(1, 10)(rng));
  }
  values[0] = std::numeric_limits<double>::min();
  values[1] = std::numeric_limits<double>::max();
  values[2] = std::numeric_limits<double>::denorm_min();
  values[3] = 0.1;
  values[4] = 1.0 / 3.0;
  const fs::path p = dir_ / "values.csv";
  write_node_values(p, g, values);
  const std::vector<double> back = read_node_values(p, g);
  ASSERT_EQ(back.size(), values.size());
  for (std::size_t i = 0; i < values.size(); ++i) EXPECT_EQ(back[i], values[i]) << i;
  // Deterministic bytes.
  const std::string first = read_file(p);
  write_node_values(p, g, values);
  EXPECT_EQ(read_file(p), first);
  EXPECT_TRUE(contains(first, "\n" + g.id(3) + ",0.1\n")) << "shortest form expected";
}

TEST_F(GraphIo, NodeValuesRejectBadValues) {
  struct Case {
    std::string value;
    std::string message;
  };
  for (const Case& c : std::vector<Case>{{"0", "must be finite and > 0"},
                                         {"-1.5", "must be finite and > 0"},
                                         {"inf", "must be finite and > 0"},
                                         {"nan", "must be finite and > 0"},
                                         {"1e999", "out of the range"},
                                         {"abc", "bad number"},
                                         {"1.5x", "bad number"},
                                         {"", "bad number"},
                                         {"+-1", "bad number"},
                                         {"0x10", "bad number"}}) {
    const std::string text = "node,value\na,1\nb," + c.value + "\nc,1\n";
    const InputError e = expect_input_error([&] { parse_node_values(text, "v.csv", abc()); });
    EXPECT_EQ(e.file(), "v.csv");
    EXPECT_EQ(e.line(), 3) << c.value;
    EXPECT_TRUE(contains(e.what(), c.message)) << c.value << ": " << e.what();
    EXPECT_TRUE(contains(e.what(), "'b'")) << e.what();
    if (!c.value.empty()) EXPECT_TRUE(contains(e.what(), "'" + c.value + "'")) << e.what();
  }
}

TEST_F(GraphIo, NodeValuesRejectUnknownDuplicateAndMissing) {
  {
    const InputError e =
        expect_input_error([] { parse_node_values("node,value\na,1\nx,2\n", "v.csv", abc()); });
    EXPECT_EQ(e.line(), 3);
    EXPECT_TRUE(contains(e.what(), "unknown agent 'x'")) << e.what();
  }
  {
    const InputError e = expect_input_error(
        [] { parse_node_values("node,value\na,1\nb,1\n\na,2\nc,1\n", "v.csv", abc()); });
    EXPECT_EQ(e.line(), 5);
    EXPECT_TRUE(contains(e.what(), "duplicate")) << e.what();
    EXPECT_TRUE(contains(e.what(), "line 2")) << e.what();
  }
  {
    const InputError e =
        expect_input_error([] { parse_node_values("node,value\nb,1\n", "v.csv", abc()); });
    EXPECT_EQ(e.file(), "v.csv");
    EXPECT_EQ(e.line(), 0);
    EXPECT_TRUE(contains(e.what(), "'a'") && contains(e.what(), "'c'")) << e.what();
    EXPECT_TRUE(contains(e.what(), "2 of 3")) << e.what();
  }
  {
    // Many missing: a few are named, then "...".
    std::mt19937_64 rng(3);
    const Graph big = random_graph(100, 0, rng);
    const InputError e = expect_input_error(
        [&] { parse_node_values("node,value\n" + big.id(7) + ",1\n", "v.csv", big); });
    EXPECT_TRUE(contains(e.what(), "99 of 100")) << e.what();
    EXPECT_TRUE(contains(e.what(), "'" + big.id(0) + "'")) << e.what();
    EXPECT_TRUE(contains(e.what(), "...")) << e.what();
  }
  {
    const InputError e =
        expect_input_error([] { parse_node_values("agent,value\na,1\n", "v.csv", abc()); });
    EXPECT_EQ(e.line(), 1);
    EXPECT_TRUE(contains(e.what(), "node,value")) << e.what();
  }
  {
    const InputError e = expect_input_error(
        [] { parse_node_values("node,value\na,1,2\nb,1\nc,1\n", "v.csv", abc()); });
    EXPECT_EQ(e.line(), 2);
  }
  EXPECT_THROW(parse_node_values("", "v.csv", abc()), InputError);
  EXPECT_THROW(read_node_values(dir_ / "missing.csv", abc()), InputError);
}

// ---------------------------------------------------------------------------- Matrix Market

TEST_F(GraphIo, MatrixMarketGeneralPattern) {
  const fs::path p = write("g.mtx",
                           "%%MatrixMarket matrix coordinate pattern general\n"
                           "% a comment\n"
                           "%another\n"
                           "\n"
                           "4 4 4\n"
                           "1 2\n"
                           "2 3\n"
                           "3 1\n"
                           "   1 3  \n");
  const Graph g = read_graph(p);
  EXPECT_EQ(g.ids(), (std::vector<std::string>{"1", "2", "3", "4"}));
  // Row = sender, column = receiver; agent 4 exists without links.
  EXPECT_EQ(id_links(g), (std::set<std::pair<std::string, std::string>>{
                             {"1", "2"}, {"2", "3"}, {"3", "1"}, {"1", "3"}}));
}

TEST_F(GraphIo, MatrixMarketSymmetricGivesBothDirections) {
  const fs::path p = write("s.mtx",
                           "%%MatrixMarket matrix coordinate real symmetric\n"
                           "3 3 3\n"
                           "2 1 0.5\n"
                           "3 2 -1e3\n"
                           "3 3 7\n");
  const Graph g = read_matrix_market(p);
  EXPECT_EQ(id_links(g), (std::set<std::pair<std::string, std::string>>{
                             {"2", "1"}, {"1", "2"}, {"3", "2"}, {"2", "3"}}));
  const fs::path skew = write("k.mtx",
                              "%%MatrixMarket matrix coordinate integer skew-symmetric\n"
                              "2 2 1\n"
                              "2 1 -4\n");
  EXPECT_EQ(read_graph(skew).num_links(), 2);
}

TEST_F(GraphIo, MatrixMarketPatternAndRealGiveTheSameGraph) {
  const Graph pattern = read_graph(write("p.mtx",
                                         "%%MatrixMarket matrix coordinate pattern general\n"
                                         "3 3 3\n1 2\n2 3\n3 1\n"));
  const Graph real = read_graph(write("r.MTX",
                                      "%%MatrixMarket matrix coordinate real general\r\n"
                                      "3 3 3\r\n1 2 1.5\r\n2 3 0\r\n3 1 -2\r\n"));
  EXPECT_EQ(id_links(pattern), id_links(real));
  EXPECT_EQ(pattern.ids(), real.ids());
}

TEST_F(GraphIo, MatrixMarketDropsDiagonal) {
  const Graph g = read_graph(write("d.mtx",
                                   "%%MatrixMarket matrix coordinate integer general\n"
                                   "2 2 4\n1 1 5\n1 2 1\n2 2 5\n2 1 1\n"));
  EXPECT_EQ(g.num_nodes(), 2);
  EXPECT_EQ(g.num_links(), 2);
}

TEST_F(GraphIo, MatrixMarketErrors) {
  struct Case {
    std::string text;
    int line;
    std::string message;
  };
  const std::string banner = "%%MatrixMarket matrix coordinate pattern general\n";
  for (const Case& c : std::vector<Case>{
           {banner + "3 3 2\n1 2\n4 1\n", 4, "out of range [1, 3]"},
           {banner + "3 3 2\n0 2\n2 1\n", 3, "out of range"},
           {banner + "3 3 2\n1 2\n2 -1\n", 4, "out of range"},
           {banner + "3 3 2\n1 2\n1 2\n", 4, "duplicate link 1 -> 2"},
           {banner + "% c\n2 2 1\n1 2 3\n", 4, "expected 2 fields"},
           {banner + "3 3 3\n1 2\n2 1\n", 0, "announces 3 entries, found 2"},
           {banner + "2 2 1\n1 2\n2 1\n", 4, "more entries"},
           {banner + "3 4 1\n1 2\n", 2, "square"},
           {banner + "3 3\n1 2\n", 2, "size line"},
           {banner, 0, "size line"},
           {"%%MatrixMarket matrix coordinate real general\n2 2 1\n1 2 x\n", 3, "bad value"},
           {"%%MatrixMarket matrix coordinate real general\n2 2 1\n1 2\n", 3, "expected 3 fields"},
           {"%%MatrixMarket matrix array real general\n2 2\n1\n2\n3\n4\n", 1, "coordinate"},
           {"%%MatrixMarket matrix coordinate complex general\n2 2 1\n1 2 1 1\n", 1, "complex"},
           {"%%MatrixMarket matrix coordinate real hermitian\n2 2 1\n1 2 1\n", 1, "hermitian"},
           {"source,target\na,b\n", 1, "banner"},
           {"", 0, "empty"},
           // Symmetric storage with both triangles: the mirror of (2,1) is (1,2), a duplicate.
           {"%%MatrixMarket matrix coordinate pattern symmetric\n2 2 2\n2 1\n1 2\n", 4,
            "duplicate"},
       }) {
    const fs::path p = write("e.mtx", c.text);
    const InputError e = expect_input_error([&] { read_graph(p); });
    EXPECT_EQ(e.file(), p.string()) << c.text;
    EXPECT_EQ(e.line(), c.line) << c.text << "\n" << e.what();
    EXPECT_TRUE(contains(e.what(), c.message)) << c.text << "\n" << e.what();
  }
  EXPECT_THROW(read_matrix_market(dir_ / "missing.mtx"), InputError);
}

TEST_F(GraphIo, ReadGraphDispatchesOnExtension) {
  // The same text is a valid edge list but not a Matrix Market file.
  const std::string csv = "source,target\n1,2\n2,1\n";
  EXPECT_EQ(read_graph(write("g.csv", csv)).num_links(), 2);
  EXPECT_EQ(read_graph(write("g.txt", csv)).num_links(), 2);
  EXPECT_THROW(read_graph(write("g.mtx", csv)), InputError);
}

// ---------------------------------------------------------------------------- hostile inputs

// A message quotes input text only through printable(): no control byte reaches stderr raw.
bool has_raw_control(const std::string& text) {
  return std::any_of(text.begin(), text.end(), [](char c) {
    const auto u = static_cast<unsigned char>(c);
    return u < 0x20 || u == 0x7f;
  });
}

TEST_F(GraphIo, ControlCharactersInEdgeListIdsAreRefusedWithTheirLine) {
  // A newline cannot be inside a field (it ends the line), but CR, NUL, ESC and tab can; each
  // would break timeseries.csv's header or a figure legend later.
  for (const std::string id : {std::string("a\rb"), std::string("a\0b", 3), std::string("\x1b[2Jx"),
                               std::string("a\tb"), std::string("a\x7f")}) {
    for (const bool as_source : {true, false}) {
      const std::string row = as_source ? id + ",z" : "z," + id;
      const fs::path p = write("e.csv", "source,target\nx,y\ny,x\n" + row + "\n");
      const InputError e = expect_input_error([&] { read_edge_csv(p); });
      EXPECT_EQ(e.file(), p.string());
      EXPECT_EQ(e.line(), 4) << printable(id);
      EXPECT_TRUE(contains(e.what(), "control character")) << e.what();
      EXPECT_TRUE(contains(e.what(), as_source ? "source id" : "target id")) << e.what();
      EXPECT_FALSE(has_raw_control(e.what())) << printable(e.what());
    }
  }
  // The earliest problem is still the one reported: a duplicate link on line 3 comes first.
  const fs::path p = write("d.csv", "source,target\nx,y\nx,y\na\rb,x\n");
  EXPECT_EQ(expect_input_error([&] { read_edge_csv(p); }).line(), 3);
}

TEST_F(GraphIo, ControlCharactersInNodeValueIdsAreRefused) {
  const Graph g = abc();
  const fs::path p = write("v.csv", std::string("node,value\na,1\nb,1\nc\0,1\n",
                                                sizeof "node,value\na,1\nb,1\nc\0,1\n" - 1));
  const InputError e = expect_input_error([&] { read_node_values(p, g); });
  EXPECT_EQ(e.line(), 4);
  EXPECT_TRUE(contains(e.what(), "'c\\x00'")) << printable(e.what());
  EXPECT_FALSE(has_raw_control(e.what()));
}

TEST_F(GraphIo, MessagesNeverEchoRawControlBytes) {
  // Headers, unknown ids and bad numbers are quoted in messages; escape sequences and NULs in
  // them are written as \xNN.
  const Graph g = abc();
  const std::string esc = "\x1b]0;owned\x07";
  const fs::path header = write("h.csv", "sou" + esc + "rce,target\na,b\n");
  const fs::path number = write("n.csv", "node,value\na,1" + esc + "\n");
  const fs::path mtx = write("m.mtx",
                             "%%MatrixMarket matrix coordinate real general\n"
                             "2 2 1\n1 2 4" +
                                 esc + "\n");
  for (const std::string& what :
       {std::string(expect_input_error([&] { read_edge_csv(header); }).what()),
        std::string(expect_input_error([&] { read_node_values(number, g); }).what()),
        std::string(expect_input_error([&] { read_graph(mtx); }).what())}) {
    EXPECT_FALSE(has_raw_control(what)) << printable(what);
    EXPECT_TRUE(contains(what, "\\x1b]0;owned\\x07")) << printable(what);
  }
}

TEST_F(GraphIo, LongLinesAreQuotedCut) {
  const fs::path p = write("h.csv", std::string(1 << 20, 'x') + "\n");
  const InputError e = expect_input_error([&] { read_edge_csv(p); });
  EXPECT_LT(std::string(e.what()).size(), 400u);
  EXPECT_TRUE(contains(e.what(), "...'"));
}

TEST_F(GraphIo, MatrixMarketSizeLineIsCheckedBeforeAllocating) {
  // Before: a 4-line file declaring 10^8 agents allocated 6 GB for 55 s and ended in a bare
  // std::bad_alloc. The declared size must be consistent with what the file holds.
  const std::string banner = "%%MatrixMarket matrix coordinate pattern general\n";
  const auto start = std::chrono::steady_clock::now();
  const fs::path rows = write("rows.mtx", banner + "100000000 100000000 2\n1 2\n2 1\n");
  InputError e = expect_input_error([&] { read_graph(rows); });
  EXPECT_EQ(e.file(), rows.string());
  EXPECT_EQ(e.line(), 2);
  EXPECT_TRUE(contains(e.what(), "100000000 agents")) << e.what();
  const fs::path entries = write("nnz.mtx", banner + "2 2 1000000000000\n1 2\n2 1\n");
  e = expect_input_error([&] { read_graph(entries); });
  EXPECT_EQ(e.line(), 2);
  EXPECT_TRUE(contains(e.what(), "1000000000000 entries")) << e.what();
  const fs::path symmetric = write("sym.mtx",
                                   "%%MatrixMarket matrix coordinate pattern symmetric\n"
                                   "2000000000 2000000000 1\n2 1\n");
  EXPECT_EQ(expect_input_error([&] { read_graph(symmetric); }).line(), 2);
  // Refused from the size line alone: no time to speak of.
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 1.0);
  // At the bound (n = 2 * entries: every agent can have a link) the file is read.
  EXPECT_EQ(read_graph(write("ok.mtx", banner + "4 4 2\n1 2\n3 4\n")).num_nodes(), 4);
}

TEST_F(GraphIo, MatrixMarketRefusesNonFiniteValues) {
  for (const std::string value : {"nan", "NaN", "-nan", "inf", "-Infinity", "1e400", "+inf"}) {
    const fs::path p = write("v.mtx",
                             "%%MatrixMarket matrix coordinate real general\n"
                             "2 2 2\n1 2 1\n2 1 " +
                                 value + "\n");
    const InputError e = expect_input_error([&] { read_graph(p); });
    EXPECT_EQ(e.line(), 4) << value;
    EXPECT_TRUE(contains(e.what(), "'" + value + "'")) << e.what();
  }
}

TEST_F(GraphIo, DevZeroIsRefusedAsAnInput) {
  // Before: read until memory ran out.
  for (const char* path : {"/dev/zero", "/dev/zero.mtx"}) {
    if (!fs::exists(path)) continue;  // /dev/zero.mtx does not exist: only the first runs
    const InputError e = expect_input_error([&] { read_graph(path); });
    EXPECT_EQ(e.file(), path);
  }
  EXPECT_THROW(read_matrix_market("/dev/zero"), InputError);
  EXPECT_THROW(read_node_values("/dev/zero", abc()), InputError);
}

#if defined(__SANITIZE_ADDRESS__)
#define PERRON_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define PERRON_ASAN 1
#endif
#endif

TEST_F(GraphIo, OutOfMemoryIsAnInputErrorNamingTheFile) {
#ifdef PERRON_ASAN
  GTEST_SKIP() << "RLIMIT_AS cannot be used with AddressSanitizer's shadow memory";
#else
  // A child process with an address-space limit just above what it uses parses a 2.5-million-
  // link edge list: the reservations cannot be met and std::bad_alloc must come out as an
  // InputError naming the file.
  std::string text = "source,target\n";
  for (int i = 0; i < 2500000; ++i) text += std::to_string(i) + "," + std::to_string(i + 1) + "\n";
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    long pages = 0;
    if (FILE* f = std::fopen("/proc/self/statm", "r")) {
      if (std::fscanf(f, "%ld", &pages) != 1) pages = 0;
      std::fclose(f);
    }
    if (pages <= 0) ::_exit(4);
    const rlim_t now = static_cast<rlim_t>(pages) * static_cast<rlim_t>(::sysconf(_SC_PAGESIZE));
    const struct rlimit limit = {now + (8u << 20), now + (8u << 20)};
    if (::setrlimit(RLIMIT_AS, &limit) != 0) ::_exit(4);
    try {
      parse_edge_csv(text, "huge.csv");
    } catch (const InputError& e) {
      const bool ok = e.file() == "huge.csv" &&
                      std::string(e.what()).find("not enough memory") != std::string::npos;
      ::_exit(ok ? 0 : 1);
    } catch (...) {
      ::_exit(2);  // bad_alloc escaped
    }
    ::_exit(3);  // memory sufficed: the limit did not bite
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFEXITED(status)) << status;
  EXPECT_EQ(WEXITSTATUS(status), 0) << "1: wrong error, 2: exception escaped, 3: limit not hit";
#endif
}

}  // namespace
}  // namespace perron
