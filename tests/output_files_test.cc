// Output files and inputs at the command line: the timeseries.csv/summary.json pair always
// matches; unwritable outputs are run-time failures (exit 1) and bad input paths input errors
// (exit 2); hostile inputs (/dev/zero, a size line asking for 10^8 agents, control characters
// in ids) give one line naming the file; an installed perron finds its installed plotting module.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "cli_support.hpp"
#include "perron/atomic_file.hpp"
#include "test_paths.hpp"

namespace {

namespace fs = std::filesystem;

using perron::testing::CliRun;

class OutputFiles : public perron::testing::CliFixture {
 protected:
  std::vector<std::string> listing(const fs::path& dir) const {
    std::vector<std::string> names;
    for (const auto& entry : fs::directory_iterator(dir)) names.push_back(entry.path().filename());
    std::sort(names.begin(), names.end());
    return names;
  }
};

TEST_F(OutputFiles, PairStaysTogetherWhenSummaryCannotBeReplaced) {
  // Before: the new timeseries.csv was renamed into place, then summary.json failed, leaving a
  // timeseries of one run beside the summary of another.
  const fs::path out = dir_ / "out";
  ASSERT_EQ(perron("simulate --no-plots --quiet --out " + out.string()).code, 0);
  const std::string old_timeseries = perron::read_file(out / "timeseries.csv");
  fs::remove(out / "summary.json");
  fs::create_directories(out / "summary.json" / "blocker");  // cannot be replaced by a file
  const CliRun r = perron("simulate --no-plots --quiet --record B1 --out " + out.string());
  expect_one_line(r, 1, (out / "summary.json").string() + ": ", "cannot rename");
  EXPECT_EQ(perron::read_file(out / "timeseries.csv"), old_timeseries);
  EXPECT_EQ(listing(out), (std::vector<std::string>{"summary.json", "timeseries.csv"}));
  // Once the obstacle is gone, the run writes the new pair.
  fs::remove_all(out / "summary.json");
  ASSERT_EQ(perron("simulate --no-plots --quiet --record B1 --out " + out.string()).code, 0);
  EXPECT_EQ(perron::read_file(out / "timeseries.csv").rfind("time,V[B1],Q[B1]", 0), 0u);
}

TEST_F(OutputFiles, UnwritableOutputIsARunFailure) {
  // Before: exit 2, as if the input were bad. The environment refused: exit 1.
  const std::string blocker = file("a-file", "x");
  const CliRun r = perron("simulate --no-plots --quiet --out " + blocker + "/sub");
  expect_one_line(r, 1, blocker + "/sub: ", "cannot create output directory");
  // A file of the output set that cannot be replaced (here: a directory is in its place).
  fs::create_directories(dir_ / "gen" / "edges.csv" / "blocker");
  const fs::path edges = dir_ / "gen" / "edges.csv";
  expect_one_line(
      perron("generate --family ring --nodes 5 --seed 1 --out " + (dir_ / "gen").string()), 1,
      edges.string() + ": ", "cannot rename");
}

TEST_F(OutputFiles, BadInputPathIsAnInputError) {
  const std::string missing = (dir_ / "missing.csv").string();
  expect_one_line(perron("centrality --graph " + missing), 2, missing + ": ", "cannot open");
  expect_one_line(perron("centrality --graph " + dir_.string()), 2, dir_.string() + ": ",
                  "directory");
}

TEST_F(OutputFiles, HostileGraphInputsGiveOneLineNamingTheFile) {
  // Before: /dev/zero was read until memory ran out, the .mtx allocated 6 GB for 55 s; both
  // ended in a bare "perron: error: std::bad_alloc".
  const auto start = std::chrono::steady_clock::now();
  expect_one_line(perron("centrality --graph /dev/zero"), 2, "/dev/zero: ", "device");
  const std::string mtx = file("huge.mtx",
                               "%%MatrixMarket matrix coordinate pattern general\n"
                               "100000000 100000000 2\n1 2\n2 1\n");
  expect_one_line(perron("centrality --graph " + mtx), 2, mtx + ":2: ", "100000000 agents");
  const std::string nan = file("nan.mtx",
                               "%%MatrixMarket matrix coordinate real general\n"
                               "2 2 2\n1 2 1\n2 1 nan\n");
  expect_one_line(perron("centrality --graph " + nan), 2, nan + ":4: ", "'nan'");
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 10);
}

TEST_F(OutputFiles, ControlCharactersInIdsAreRefusedAndNotEchoed) {
  // Before: an id with a CR passed the reader and broke timeseries.csv and the figures later.
  const std::string edges = file("edges.csv", "source,target\nB1,B2\nB2,B\r\x1b[2J3\nB3,B1\n");
  const CliRun r = perron("centrality --graph " + edges);
  expect_one_line(r, 2, edges + ":3: ", "control character");
  EXPECT_NE(r.err.find("B\\x0d\\x1b[2J3"), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find('\x1b'), std::string::npos);
  EXPECT_EQ(r.err.find('\r'), std::string::npos);
}

// The paper's case with agent B2 renamed to a CJK id: DejaVu Sans has no such glyph, so
// matplotlib warns while drawing the legend.
std::string cjk_scenario() {
  std::string toml =
      perron::read_file(std::string(PERRON_SOURCE_DIR) + "/examples/paper_case.toml");
  for (std::size_t at; (at = toml.find("\"B2\"")) != std::string::npos;)
    toml.replace(at, 4, "\"\xe4\xb8\xad\"");
  return toml;
}

TEST_F(OutputFiles, QuietSuppressesMatplotlibWarnings) {
  // Before: matplotlib's warnings (two lines each, with a source line) showed despite --quiet.
  // This also checks that the build tree's CLI finds its plotting module (build/python).
  const std::string scenario = file("cjk.toml", cjk_scenario());
  const CliRun r = perron("simulate " + scenario + " --quiet --out " + (dir_ / "out").string());
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(r.err, "");
  EXPECT_EQ(listing(dir_ / "out" / "figures").size(), 4u);
}

TEST_F(OutputFiles, PlotWarningsAreOneLineEach) {
  const std::string scenario = file("cjk.toml", cjk_scenario());
  const CliRun r = perron("simulate " + scenario + " --out " + (dir_ / "out").string());
  ASSERT_EQ(r.code, 0) << r.err;
  std::istringstream lines(r.err);
  int glyph_warnings = 0;
  for (std::string line; std::getline(lines, line);) {
    EXPECT_EQ(line.rfind("perron: ", 0), 0u) << line;  // no indented source lines, no traceback
    if (line.rfind("perron: warning: ", 0) == 0 && line.find("Glyph") != std::string::npos)
      ++glyph_warnings;
  }
  EXPECT_GT(glyph_warnings, 0) << r.err;
}

TEST_F(OutputFiles, AFailingPlotIsOneLine) {
  // Before: a failing plot printed its Python traceback. PERRON_PYTHON points at a stand-in that
  // fails the way a Python program does; the CLI reports one line, exit 1, no traceback.
  const std::string fake = file("fake-python",
                                "#!/bin/sh\n"
                                "echo 'Traceback (most recent call last):' >&2\n"
                                "echo '  File \"x.py\", line 1, in <module>' >&2\n"
                                "echo 'ValueError: bad figure size' >&2\n"
                                "exit 1\n");
  fs::permissions(fake, fs::perms::owner_all);
  const CliRun r = run("PERRON_PYTHON=" + fake + " " + std::string(PERRON_CLI) +
                       " simulate --quiet --out " + (dir_ / "out").string());
  expect_one_line(r, 1, "plotting failed (exit 1): ValueError: bad figure size");
  EXPECT_EQ(r.err.find("Traceback"), std::string::npos);
}

TEST_F(OutputFiles, InstalledCliFindsItsInstalledPlottingModule) {
  // Install this build tree to a fresh prefix and run the installed perron from an unrelated
  // directory: the figures must come from PREFIX/share/perron/python, since nothing of the
  // source or build tree is known to the installed program.
  const fs::path build = fs::path(PERRON_CLI).parent_path();
  ASSERT_TRUE(fs::exists(build / "cmake_install.cmake")) << build;
#ifdef PERRON_CMAKE_COMMAND
  const std::string cmake = PERRON_CMAKE_COMMAND;
#else
  const std::string cmake = "cmake";
#endif
  const fs::path prefix = dir_ / "prefix";
  const CliRun install =
      run(cmake + " --install " + build.string() + " --prefix " + prefix.string());
  ASSERT_EQ(install.code, 0) << install.err;
  ASSERT_TRUE(fs::exists(prefix / "share" / "perron" / "python" / "perron_plot.py"));
  const fs::path out = dir_ / "out";
  const CliRun r = run("cd / && " + (prefix / "bin" / "perron").string() +
                       " simulate --quiet --out " + out.string());
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(r.err, "");
  EXPECT_EQ(listing(out / "figures").size(), 4u);
  // Without the installed module it must say so (one line, exit 1), not find another copy.
  fs::remove_all(prefix / "share" / "perron" / "python");
  const CliRun missing = run("cd / && " + (prefix / "bin" / "perron").string() +
                             " simulate --quiet --out " + out.string());
  expect_one_line(missing, 1, "plotting module perron_plot.py not found beside ");
}

}  // namespace
