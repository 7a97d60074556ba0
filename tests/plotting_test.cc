// The plotting bridge: which interpreter and module it runs comes only from PlotOptions; the
// plotter's stderr is captured, so a failure is one line (never a traceback) and warnings are
// returned, or suppressed with quiet. Fake plotter scripts make each case exact and fast.
#include "perron/plotting.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

#include "perron/atomic_file.hpp"

namespace perron {
namespace {

namespace fs = std::filesystem;

const char* kPython = "/usr/bin/python3";

class Plotting : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("perron_plotting_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_ / "out");
    if (!fs::exists(kPython)) GTEST_SKIP() << kPython << " is needed to run fake plotters";
  }
  void TearDown() override { fs::remove_all(dir_); }

  // A plotter that runs `body` (Python).
  PlotOptions fake(const std::string& body, bool quiet = false) {
    const fs::path script = dir_ / "fake_plot.py";
    std::ofstream(script) << "import os, sys, warnings\n" << body << "\n";
    PlotOptions o;
    o.python = kPython;
    o.script = script;
    o.quiet = quiet;
    return o;
  }

  fs::path dir_;
};

TEST_F(Plotting, ATracebackBecomesItsLastLine) {
  const PlotOutcome r =
      plot_results(dir_ / "out", fake("def f():\n    raise RuntimeError('boom at step 3')\nf()"));
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.message, "plotting failed (exit 1): RuntimeError: boom at step 3");
  EXPECT_TRUE(r.warnings.empty());
}

TEST_F(Plotting, ThePlottersOwnErrorLineIsKeptWithoutItsPrefix) {
  const PlotOutcome r = plot_results(
      dir_ / "out", fake("sys.stderr.write('perron: error: x.csv: line 3: not a number\\n\\n')\n"
                         "sys.exit(2)"));
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.message, "plotting failed (exit 2): x.csv: line 3: not a number");
}

TEST_F(Plotting, ControlBytesInTheMessageAreEscaped) {
  const PlotOutcome r =
      plot_results(dir_ / "out", fake("sys.stderr.write('bad \\x1b[31mred\\r\\n'); sys.exit(2)"));
  EXPECT_EQ(r.message, "plotting failed (exit 2): bad \\x1b[31mred");
}

TEST_F(Plotting, AKilledPlotterIsReported) {
  const PlotOutcome r = plot_results(dir_ / "out", fake("os.kill(os.getpid(), 9)"));
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.message, "plotting was killed by signal 9");
}

TEST_F(Plotting, WarningsAreReturnedOneLineEachAndNoneWhenQuiet) {
  // Python prints a warning as "file:line: Category: text" and the source line indented below.
  const std::string body =
      "for _ in range(3):\n"
      "    warnings.warn('Glyph 20013 missing from font')\n"
      "sys.stderr.write('perron: warning: legend truncated\\n')";
  const PlotOutcome loud = plot_results(dir_ / "out", fake(body));
  ASSERT_TRUE(loud.ok) << loud.message;
  ASSERT_EQ(loud.warnings.size(), 2u);
  EXPECT_NE(loud.warnings[0].find("UserWarning: Glyph 20013 missing from font"), std::string::npos)
      << loud.warnings[0];
  EXPECT_EQ(loud.warnings[1], "legend truncated");
  // Quiet: -W ignore silences the warnings module; anything else on stderr is dropped.
  const PlotOutcome quiet = plot_results(
      dir_ / "out",
      fake("assert sys.warnoptions == ['ignore']\nwarnings.warn('Glyph missing')", true));
  EXPECT_TRUE(quiet.ok) << quiet.message;
  EXPECT_TRUE(quiet.warnings.empty());
}

TEST_F(Plotting, TheModuleGetsTheRunsPathsAndQuiet) {
  const fs::path argv_file = dir_ / "argv.txt";
  const std::string body =
      "open(" + std::string("'") + argv_file.string() + "', 'w').write('\\n'.join(sys.argv[1:]))";
  ASSERT_TRUE(plot_results(dir_ / "out", fake(body, true)).ok);
  const fs::path out = dir_ / "out";
  EXPECT_EQ(read_file(argv_file), "--timeseries\n" + (out / "timeseries.csv").string() +
                                      "\n--summary\n" + (out / "summary.json").string() +
                                      "\n--out-dir\n" + (out / "figures").string() + "\n--quiet");
}

TEST_F(Plotting, MissingInterpreterOrModuleIsOneLine) {
  PlotOptions o = fake("pass");
  o.python = dir_ / "no-such-python";
  PlotOutcome r = plot_results(dir_ / "out", o);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message.find("cannot run " + o.python.string() + ": No such file or directory"),
            std::string::npos)
      << r.message;
  o = fake("pass");
  o.script = dir_ / "missing.py";
  r = plot_results(dir_ / "out", o);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.message.find("plotting module not found at " + o.script.string()), std::string::npos)
      << r.message;
}

TEST_F(Plotting, OptionsAreValidated) {
  PlotOptions o;
  EXPECT_THROW(o.validate(), std::invalid_argument);  // no script
  o.script = "x.py";
  EXPECT_NO_THROW(o.validate());
  o.python.clear();
  EXPECT_THROW(o.validate(), std::invalid_argument);
  EXPECT_THROW(plot_results(dir_, o), std::invalid_argument);
}

TEST_F(Plotting, ModuleIsFoundBesideTheExecutable) {
  // Installed layout: PREFIX/bin/perron and PREFIX/share/perron/python/perron_plot.py.
  const fs::path prefix = dir_ / "prefix";
  fs::create_directories(prefix / "bin");
  fs::create_directories(prefix / "share" / "perron" / "python");
  std::ofstream(prefix / "share" / "perron" / "python" / "perron_plot.py") << "";
  EXPECT_EQ(plot_script_beside(prefix / "bin" / "perron"),
            prefix / "share" / "perron" / "python" / "perron_plot.py");
  // Build tree: BUILD/perron and BUILD/python/perron_plot.py.
  const fs::path build = dir_ / "build";
  fs::create_directories(build / "python");
  std::ofstream(build / "python" / "perron_plot.py") << "";
  EXPECT_EQ(plot_script_beside(build / "perron"), build / "python" / "perron_plot.py");
  // Neither: nothing is found (and in particular no source tree path baked in).
  EXPECT_EQ(plot_script_beside(dir_ / "elsewhere" / "perron"), std::nullopt);
  EXPECT_EQ(plot_script_beside(""), std::nullopt);
}

}  // namespace
}  // namespace perron
