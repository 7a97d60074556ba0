#pragma once
// Scenario files (TOML) map one to one onto these structs; see README "Scenario format" for
// every field. Parsing validates everything and throws InputError with FILE:LINE.
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/control_law.hpp"
#include "perron/graph.hpp"
#include "perron/simulator.hpp"

namespace perron {

struct AgentSpec {
  std::string id;
  AgentParameters parameters;  // pinning_gain already set from `leader`/`pinning_gain`
  bool leader = false;
  double soc0 = 0.5, p0 = 0.0, q0 = 0.0, v0 = 1.0;
  // Line of the [[agent]] table or of the agents-file row (0: built in code). scenario_model
  // attaches it to the errors the model raises for this agent.
  int line = 0;
};

// An [[event]] entry: the simulator's event (agent index resolved) plus where it came from.
struct EventSpec {
  Event event;
  std::optional<std::string> agent;  // load: required; reference: empty means every leader
  int line = 0;                      // of the [[event]] table; scenario_options reports with it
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
  std::string agents_file;      // the [graph] agents file, when agents come from one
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

// Initial state of a scenario: Vn = v0 + KQ q0 (so that V(0) = v0), Q = q0, E = soc0, P = p0.
std::vector<double> initial_state(const Scenario& scenario, const ClosedLoopModel& model);

// The model and the simulation options a scenario describes. Errors the model raises for one
// agent carry that agent's FILE:LINE (AgentSpec::line), errors for one event its [[event]]
// line (EventSpec::line).
ClosedLoopModel scenario_model(const Scenario& scenario);
SimulationOptions scenario_options(const Scenario& scenario, const ClosedLoopModel& model);

}  // namespace perron
