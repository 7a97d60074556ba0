#pragma once
// Figures are drawn by matplotlib from the Python module shipped with perron
// (python/perron_plot.py, installed as share/perron/python/perron_plot.py). The library reads no
// environment variable and has no path baked in: the caller says which interpreter runs which
// script (PlotOptions); plot_script_beside() finds the module relative to an executable, which
// is how the CLI locates the copy installed with it (or the one in its build tree).
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace perron {

struct PlotOptions {
  // Interpreter with matplotlib; run directly (execv: no PATH search), so give a path.
  std::filesystem::path python = "/usr/bin/python3";
  // The plotting module (perron_plot.py).
  std::filesystem::path script;
  // Suppress the module's warnings (matplotlib's, e.g. a glyph missing from the font): none are
  // produced or returned.
  bool quiet = false;
  // Throws std::invalid_argument naming the violated constraint: both paths non-empty.
  void validate() const;
};

struct PlotOutcome {
  bool ok = false;
  // Why not, one line: the last meaningful line the plotter wrote to stderr (the message of
  // a Python traceback, not the traceback), control bytes escaped.
  std::string message;
  // One line per warning the plotter printed (empty when quiet), for the caller to show.
  std::vector<std::string> warnings;
};

// Runs the plotter on DIR/timeseries.csv and DIR/summary.json, writing DIR/figures/. The
// plotter's stderr is captured, never passed through: a failure is reported as one line in
// `message`, warnings in `warnings`. Throws std::invalid_argument when options are invalid.
PlotOutcome plot_results(const std::filesystem::path& out_dir, const PlotOptions& options);

// The plotting module that belongs to `executable` (e.g. the resolved /proc/self/exe of the
// CLI), if it exists: first the installed layout, EXE_DIR/<bin-to-data>/perron/python/
// perron_plot.py (../share/perron/python/perron_plot.py for the default GNU install dirs),
// then the build tree's copy, EXE_DIR/python/perron_plot.py (the build places one there).
std::optional<std::filesystem::path> plot_script_beside(const std::filesystem::path& executable);

}  // namespace perron
