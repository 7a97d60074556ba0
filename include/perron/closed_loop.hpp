#pragma once
// The closed-loop model of a BESS fleet: a const description (graph, per-agent parameters,
// gains, designed weights) separate from the state vector and from the integrator.
//
// State layout, n agents, x of size 4n:  x = [Vn_0..Vn_{n-1}, Q_0.., E_0.., P_0..].
// The right-hand side is the per-agent law of control_law.hpp applied to every agent; the
// neighbour averages (1/l) sum_j w_ij m_j are one pass over the CSR links.
#include <optional>
#include <span>
#include <vector>

#include "perron/control_law.hpp"
#include "perron/graph.hpp"
#include "perron/weights.hpp"

namespace perron {

inline constexpr int kStateBlocks = 4;  // Vn, Q, E, P

struct ClosedLoopModel {
  Graph graph;
  std::vector<AgentParameters> agents;
  ControlGains gains;
  double spectral_radius = 0.0;  // rho(Z) of the unweighted graph
  // Weight designs: voltage for v = kappa, reactive for v = 1/KQ, SoC/active power for v = 1/KP.
  WeightDesign voltage_design, reactive_design, power_design;
  // Per-link weights divided by their design eigenvalue (w / l), aligned with
  // graph.in_neighbours(): what the law multiplies received states by.
  std::vector<double> scaled_voltage, scaled_reactive, scaled_power;

  NodeIndex num_agents() const { return graph.num_nodes(); }
  std::size_t state_size() const { return kStateBlocks * static_cast<std::size_t>(num_agents()); }
};

// Validates agents (kappa, KQ, KP > 0 finite, pinning >= 0, at least one agent pinned) and
// gains (positive, finite) with InputError naming the agent and value; designs the three weight
// sets with eigenvalue `eigenvalue` (default rho(Z)). The graph must be strongly connected.
ClosedLoopModel build_closed_loop(Graph graph, std::vector<AgentParameters> agents,
                                  const ControlGains& gains,
                                  std::optional<double> eigenvalue = std::nullopt);

// Gains and parameters are checked here so that the same messages appear for scenario files
// and library callers.
void validate_gains(const ControlGains& gains);

std::vector<double> pack_state(std::span<const AgentState> states);
AgentState agent_state(std::span<const double> x, NodeIndex n, NodeIndex i);

// The leaders' references Vr_i are exogenous inputs (they change at reference events), so the
// right-hand side takes them separately from the const model: `references` has size n
// (followers' entries are unused).
std::vector<double> model_references(const ClosedLoopModel& model);

// Vectorised right-hand side dx = f(x). `workspace` must have size >= 2n (it holds V and Ed).
void closed_loop_rhs(const ClosedLoopModel& model, std::span<const double> references,
                     std::span<const double> x, std::span<double> dx, std::span<double> workspace);

// The same law evaluated the way a networked agent would: each agent builds its message, each
// receiver gathers its neighbours' messages and calls accumulate_messages + agent_derivative.
// Slower; it exists to be tested equal to closed_loop_rhs and as the template for runtimes.
void closed_loop_rhs_agentwise(const ClosedLoopModel& model, std::span<const double> references,
                               std::span<const double> x, std::span<double> dx);

// The voltage equilibrium V* solving (I + B - Wv/l) V = B (kappa o Vr): kappa_i Vr_i when every
// leader has the same reference, inside the scaled convex hull of the leaders' targets
// otherwise (containment). Sparse iterative solve.
std::vector<double> voltage_equilibrium(const ClosedLoopModel& model,
                                        std::span<const double> references);

}  // namespace perron
