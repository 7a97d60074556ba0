#pragma once
// Figures are drawn by matplotlib from the Python module shipped with perron
// (python/perron_plot.py, installed under share/perron/python). The interpreter is, in order:
// $PERRON_PYTHON, /usr/bin/python3 (Debian's, which has python3-matplotlib), python3 on PATH.
#include <filesystem>
#include <string>

namespace perron {

struct PlotOutcome {
  bool ok = false;
  std::string message;  // why not, one line
};

// Runs the plotter on DIR/timeseries.csv and DIR/summary.json, writing DIR/figures/.
PlotOutcome plot_results(const std::filesystem::path& out_dir);

// The plotting script found (env PERRON_PLOT_SCRIPT, the source tree, the install tree).
std::filesystem::path plot_script_path();

}  // namespace perron
