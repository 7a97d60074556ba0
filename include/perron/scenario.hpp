#pragma once
// Scenario files (TOML) map one to one onto these structs; see README "Scenario format" for
// every field. Parsing validates everything and throws InputError with FILE:LINE.
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "perron/control_law.hpp"
#include "perron/graph.hpp"

namespace perron {

struct AgentSpec {
  std::string id;
  AgentParameters parameters;  // pinning_gain already set from `leader`/`pinning_gain`
  bool leader = false;
  double soc0 = 0.5, p0 = 0.0, q0 = 0.0, v0 = 1.0;
  int line = 0;
};

enum class EventKind { kLoad, kReference };

struct EventSpec {
  double time = 0.0;
  EventKind kind = EventKind::kLoad;
  std::optional<std::string> agent;  // load: required; reference: empty means every leader
  double dP = 0.0, dQ = 0.0;         // load step picked up by the agent's primary droop
  double value = 0.0;                // reference: the new Vr
  int line = 0;
};

struct SolverOptions {
  double rtol = 1e-8;
  double atol = 1e-10;
  std::string method = "dormand-prince-7-4-5";  // any ARKODE explicit table, see simulator.hpp
  long max_steps = 1000000;                     // per output interval
  // Step-size controller (ARKODE's adaptivity methods) "pid", "pi" or "i" (the elementary
  // controller of most other codes, e.g. scipy's RK45), and ARKODE's error bias (the estimated
  // error is multiplied by it before the step is chosen). Empty: ARKODE's defaults.
  std::optional<std::string> controller;
  std::optional<double> error_bias;
  void validate() const;  // throws InputError naming the violated constraint
};

struct Scenario {
  std::string file;  // for messages
  std::string name = "scenario";
  double duration = 10.0;
  double output_interval = 0.01;
  double settling_tolerance = 1e-3;
  double reference_voltage = 1.0;
  std::vector<AgentSpec> agents;
  std::vector<Link> links;
  std::vector<int> link_lines;  // lines of [[link]] entries (empty for an edges file)
  std::string links_file;       // the [graph] edges file, when links come from one
  ControlGains gains;
  std::optional<double> eigenvalue;  // default rho(Z)
  SolverOptions solver;
  std::vector<EventSpec> events;    // sorted by time (stable)
  std::vector<std::string> record;  // agents whose traces are written; empty: all
};

Scenario parse_scenario(std::string_view toml_text, const std::string& file_name);
Scenario load_scenario(const std::filesystem::path& path);

// The paper's 4-BESS case study (the same text as examples/paper_case.toml), built into the
// binary so that `perron simulate` runs it with no arguments.
std::string_view paper_case_toml();

// The graph the scenario describes (links with their file lines for error messages).
Graph scenario_graph(const Scenario& scenario);

}  // namespace perron
