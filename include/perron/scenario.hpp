#pragma once
// Scenario files (TOML) map one to one onto these structs; see README "Scenario format" for
// every field. Parsing validates everything and throws InputError with FILE:LINE.
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/control_law.hpp"
#include "perron/graph.hpp"
#include "perron/network/network.hpp"
#include "perron/scenario_communication.hpp"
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

// [plant] model: the paper's abstract plant (default) or the AC network plant ([network],
// [[bus]], [[line]], [[load]], [[inverter]]; issue 7).
enum class PlantModel { kAbstract, kNetwork };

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
  PlantModel plant = PlantModel::kAbstract;
  std::optional<network::NetworkSpec> network;  // set when plant == kNetwork
  bool secondary = true;                        // [control] secondary: false = primary droop only
  // [communication] and its fault events: run on the agent-level simulator (issue 8).
  std::optional<CommunicationSpec> communication;
};

Scenario parse_scenario(std::string_view toml_text, const std::string& file_name);
Scenario load_scenario(const std::filesystem::path& path);

// Text of a scenario that parse_scenario reads back to the same values, field by field:
// [scenario], [grid], [control], [solver], [output] and every [[event]], with the agents in
// `agents_file` and the links in `edges_file` ([graph], paths relative to the scenario file;
// write them with agents_csv and write_edge_csv). Numbers are written in the shortest form
// that reads back to the same double. `comment`, if given, becomes the first line ("# ...").
// Throws InputError for an id the readers would refuse.
std::string scenario_toml(const Scenario& scenario, std::string_view agents_file,
                          std::string_view edges_file, std::string_view comment = {});

// The [graph] agents file (header id,kappa,droop_q,inv_capacity,soc0,p0,q0,v0,leader) for
// `agents`, read back unchanged by the scenario reader. The format has no pinning-gain or
// reference column: a leader is pinned with gain 1 to `reference_voltage`. Throws InputError
// for an agent it cannot express (another gain or reference, an id the reader would refuse).
std::string agents_csv(const std::vector<AgentSpec>& agents, double reference_voltage);

// The gains of the paper's case study (examples/paper_case.toml; a test checks that the file
// carries the same): kV = kQ = 2, kP = 4, kE = 10, T = 10 s, E0 = 1. Generated fleets
// (`perron generate --scenario`) and the pipeline benchmark use them, so that their runs are
// the paper's controller on a larger graph.
ControlGains fleet_gains();

// The fleet `perron generate --scenario` writes for `graph` and its generated `capacity`
// (generate_capacities(n, seed)): agent i has KQ = KP = 1/capacity_i, kappa_i in
// [0.95, 1.05] and soc0 in [0.5, 0.9] drawn from seed + 1 and seed + 2, p0 = 0.02,
// q0 = 0.05, v0 = 1; every 50th agent is a leader (pinning one agent of a large fleet gives a
// voltage decay rate that falls with n). Gains fleet_gains(), horizon `duration` sampled 100
// times, rtol 1e-6, atol 1e-9, the traces of the first agent recorded.
Scenario generated_fleet(const Graph& graph, const std::vector<double>& capacity,
                         std::uint64_t seed, double duration, std::string name);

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
