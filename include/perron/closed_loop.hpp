#pragma once
// The closed-loop model of a BESS fleet: a const description (graph, per-agent parameters,
// gains, designed weights) separate from the state vector and from the integrator.
//
// State layout, n agents, x of size 4n:  x = [Vn_0..Vn_{n-1}, Q_0.., E_0.., P_0..].
// The right-hand side is the per-agent law of control_law.hpp applied to every agent; the
// neighbour averages (1/l) sum_j w_ij m_j are one pass over the CSR links.
//
// Structured fast path. The closed-form (minimum-norm) weights of weights.hpp are
// W = diag(l v o s^-1) Z diag(v), s_i = sum_{k in N_i} v_k^2, so
//     (1/l) sum_j w_ij m_j = (v_i / s_i) sum_{j in N_i} v_j m_j.
// All loops share the pattern Z, so one pass over the CSR indices, gathering per link one
// interleaved 32-byte record (kappa_j V_j, Q_j / KQ_j, P_j / KP_j, Ed_j / KP_j), computes the
// four neighbour sums without reading any weight array. The per-agent law (make_message,
// agent_derivative) is the same; only the NeighbourAverages are computed differently. Models
// whose weights are not of that form use the general weighted path (structured == false).
#include <cassert>
#include <cstddef>
#include <optional>
#include <span>
#include <type_traits>
#include <vector>

#include "perron/control_law.hpp"
#include "perron/graph.hpp"
#include "perron/weights.hpp"

namespace perron {

inline constexpr int kStateBlocks = 4;  // Vn, Q, E, P

// The state layout x = [Vn_0..Vn_{n-1}, Q_0.., E_0.., P_0..] in one place: every reader or
// writer of a fleet state goes through this view (T = double or const double).
template <class T>
class StateBlocks {
 public:
  StateBlocks(std::span<T> x, std::size_t n) : x_(x), n_(n) {
    assert(x.size() == kStateBlocks * n);
  }
  std::size_t num_agents() const { return n_; }
  std::span<T> vn() const { return x_.subspan(0, n_); }
  std::span<T> q() const { return x_.subspan(n_, n_); }
  std::span<T> e() const { return x_.subspan(2 * n_, n_); }
  std::span<T> p() const { return x_.subspan(3 * n_, n_); }
  AgentState agent(std::size_t i) const {
    return {x_[i], x_[n_ + i], x_[2 * n_ + i], x_[3 * n_ + i]};
  }
  void set_agent(std::size_t i, const AgentState& s) const requires(!std::is_const_v<T>) {
    x_[i] = s.vn;
    x_[n_ + i] = s.q;
    x_[2 * n_ + i] = s.e;
    x_[3 * n_ + i] = s.p;
  }
  void set_derivative(std::size_t i, const AgentDerivative& d) const requires(!std::is_const_v<T>) {
    x_[i] = d.vn;
    x_[n_ + i] = d.q;
    x_[2 * n_ + i] = d.e;
    x_[3 * n_ + i] = d.p;
  }

 private:
  std::span<T> x_;
  std::size_t n_;
};
using StateView = StateBlocks<double>;
using ConstStateView = StateBlocks<const double>;

// Per-agent scales of the three loops (voltage, reactive, power; the SoC loop uses power's).
struct LoopScales {
  double v = 0.0, q = 0.0, p = 0.0;
};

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
  // Structured fast path (see above): scaled_x[k] == row_scales[i].x * message_scales[j].x for
  // the link k = (j -> i). Set by build_closed_loop / enable_structured_path.
  bool structured = false;
  std::vector<LoopScales> row_scales;      // v_i / s_i per loop
  std::vector<LoopScales> message_scales;  // v_j per loop (kappa_j, 1/KQ_j, 1/KP_j)
  // Number of OpenMP threads the right-hand side may use (0: the OpenMP default). Results are
  // bitwise identical for any value: every row is summed by one thread in a fixed order.
  int threads = 0;

  NodeIndex num_agents() const { return graph.num_nodes(); }
  std::size_t state_size() const { return kStateBlocks * static_cast<std::size_t>(num_agents()); }
};

// Validates agents (kappa, KQ, KP > 0 finite, pinning >= 0, at least one agent pinned) and
// gains (positive, finite) with InputError naming the agent and value; designs the three weight
// sets with eigenvalue `eigenvalue` (default rho(Z)). The graph must be strongly connected.
ClosedLoopModel build_closed_loop(Graph graph, std::vector<AgentParameters> agents,
                                  const ControlGains& gains,
                                  std::optional<double> eigenvalue = std::nullopt);

// Assembles a model from given weight designs (checked for size, finiteness, positivity and a
// positive eigenvalue; the weights are not otherwise required to have any structure). The
// model uses the general weighted path; call enable_structured_path to switch to the fast one.
// Agents and gains are validated as in build_closed_loop. No strong-connectivity check here:
// the caller built the designs, which required it.
ClosedLoopModel assemble_closed_loop(Graph graph, std::vector<AgentParameters> agents,
                                     const ControlGains& gains, double spectral_radius,
                                     WeightDesign voltage, WeightDesign reactive,
                                     WeightDesign power);

// Switches the model to the structured path when all three designs are the closed-form ones
// for targets kappa, 1/KQ, 1/KP, i.e. every scaled weight equals (v_i / s_i) v_j to 1e-12
// relative. Returns whether it did (the model is unchanged otherwise).
bool enable_structured_path(ClosedLoopModel& model);

// Workspace size closed_loop_rhs needs for either path (4n + padding for 32-byte alignment).
std::size_t rhs_workspace_size(const ClosedLoopModel& model);

// Gains and parameters are checked here so that the same messages appear for scenario files
// and library callers.
void validate_gains(const ControlGains& gains);

std::vector<double> pack_state(std::span<const AgentState> states);
AgentState agent_state(std::span<const double> x, NodeIndex n, NodeIndex i);

// The abstract plant of a model as a FleetPlant (plant.hpp): its own state is the SoC block,
// the set points are (Vn, Q, P). Used by the agent-level right-hand side, which drives the plant
// through explicit inputs and outputs as a simulator or runtime of separate agents would.
class AbstractFleetPlant final : public FleetPlant {
 public:
  explicit AbstractFleetPlant(const ClosedLoopModel& model) : model_(model) {}
  NodeIndex num_agents() const override { return model_.num_agents(); }
  std::size_t state_size() const override { return static_cast<std::size_t>(num_agents()); }
  void measure(std::span<const double> soc, std::span<const SetPoints> set_points,
               std::span<Measurement> out) const override;
  void derivative(std::span<const double> soc, std::span<const SetPoints> set_points,
                  std::span<double> out) const override;

 private:
  const ClosedLoopModel& model_;
};

// The leaders' references Vr_i are exogenous inputs (they change at reference events), so the
// right-hand side takes them separately from the const model: `references` has size n
// (followers' entries are unused).
std::vector<double> model_references(const ClosedLoopModel& model);

// Vectorised right-hand side dx = f(x): the structured path when model.structured, the
// general weighted one otherwise. `workspace` must have size >= 2n; the structured path needs
// rhs_workspace_size(model) and allocates its own scratch when given less (slower).
void closed_loop_rhs(const ClosedLoopModel& model, std::span<const double> references,
                     std::span<const double> x, std::span<double> dx, std::span<double> workspace);

// The general weighted path regardless of model.structured (per-link weight arrays read).
void closed_loop_rhs_weighted(const ClosedLoopModel& model, std::span<const double> references,
                              std::span<const double> x, std::span<double> dx,
                              std::span<double> workspace);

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
