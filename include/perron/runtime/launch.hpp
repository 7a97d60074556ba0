#pragma once
// `perron launch`: the whole fleet on one machine (designer and one agent process per BESS on
// loopback), stopped in bounded time, and its logs merged into the files `perron simulate`
// writes (timeseries.csv, summary.json; report.hpp) plus a "runtime" section per agent.
#include <filesystem>
#include <string>
#include <vector>

#include "perron/runtime/fleet.hpp"

namespace perron::runtime {

// Writes the key pairs that do not exist yet in the fleet's key directory (the designer's and
// every agent's). Returns the names written.
std::vector<std::string> ensure_fleet_keys(const Fleet& fleet);

struct MergedRun {
  std::string timeseries;  // timeseries.csv (report.hpp's format)
  std::string summary;     // summary.json (report.hpp's, plus "runtime")
};

// Merges agent logs `log_dir`/agent-ID.csv (+ .json statistics) onto the scenario's output grid
// (each agent's latest logged row at or before each grid time t = k h). Throws RunFailure when
// an agent's log is missing or empty.
MergedRun merge_agent_logs(const Fleet& fleet, const std::filesystem::path& log_dir);

}  // namespace perron::runtime
