#include "perron/closed_loop.hpp"

#include <Eigen/IterativeLinearSolvers>
#include <Eigen/SparseCore>
#include <cassert>
#include <cmath>
#include <string>

#include "perron/error.hpp"
#include "perron/perron_root.hpp"

namespace perron {

namespace {

std::string num(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", x);
  return buf;
}

void require_positive(double value, const std::string& what) {
  if (!std::isfinite(value) || value <= 0.0) {
    throw InputError(what + " must be finite and > 0, got " + num(value));
  }
}

std::vector<double> scaled(const WeightDesign& d) {
  std::vector<double> out(d.weights.size());
  for (std::size_t k = 0; k < out.size(); ++k) out[k] = d.weights[k] / d.eigenvalue;
  return out;
}

}  // namespace

void validate_gains(const ControlGains& g) {
  require_positive(g.k_voltage, "control.k_voltage");
  require_positive(g.k_reactive, "control.k_reactive");
  require_positive(g.k_power, "control.k_power");
  require_positive(g.k_energy, "control.k_energy");
  require_positive(g.time_scale, "control.time_scale");
  if (!std::isfinite(g.soc_reference)) {
    throw InputError("control.soc_reference must be finite, got " + num(g.soc_reference));
  }
}

ClosedLoopModel build_closed_loop(Graph graph, std::vector<AgentParameters> agents,
                                  const ControlGains& gains, std::optional<double> eigenvalue) {
  validate_gains(gains);
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (agents.size() != n) {
    throw InputError("got parameters for " + std::to_string(agents.size()) + " agents, graph has " +
                     std::to_string(n));
  }
  bool any_leader = false;
  for (std::size_t i = 0; i < n; ++i) {
    const auto& a = agents[i];
    const std::string who = "agent '" + graph.id(static_cast<NodeIndex>(i)) + "': ";
    require_positive(a.kappa, who + "kappa");
    require_positive(a.droop_q, who + "droop_q");
    require_positive(a.inv_capacity, who + "inv_capacity");
    if (!std::isfinite(a.pinning_gain) || a.pinning_gain < 0.0) {
      throw InputError(who + "pinning_gain must be finite and >= 0, got " + num(a.pinning_gain));
    }
    if (!std::isfinite(a.reference)) throw InputError(who + "reference must be finite");
    any_leader = any_leader || a.pinning_gain > 0.0;
  }
  if (!any_leader) {
    throw InputError(
        "no leader: at least one agent must be pinned to the voltage reference (leader = true)");
  }
  ClosedLoopModel m;
  const PerronResult rho = perron_root(graph);  // also checks strong connectivity
  m.spectral_radius = rho.root;
  const double lambda = eigenvalue.value_or(rho.root);
  std::vector<double> kappa(n), inv_kq(n), inv_kp(n);
  for (std::size_t i = 0; i < n; ++i) {
    kappa[i] = agents[i].kappa;
    inv_kq[i] = 1.0 / agents[i].droop_q;
    inv_kp[i] = 1.0 / agents[i].inv_capacity;
  }
  m.voltage_design = design_weights(graph, kappa, lambda);
  m.reactive_design = design_weights(graph, inv_kq, lambda);
  m.power_design = design_weights(graph, inv_kp, lambda);
  m.scaled_voltage = scaled(m.voltage_design);
  m.scaled_reactive = scaled(m.reactive_design);
  m.scaled_power = scaled(m.power_design);
  m.graph = std::move(graph);
  m.agents = std::move(agents);
  m.gains = gains;
  return m;
}

std::vector<double> model_references(const ClosedLoopModel& model) {
  std::vector<double> r(model.agents.size());
  for (std::size_t i = 0; i < r.size(); ++i) r[i] = model.agents[i].reference;
  return r;
}

std::vector<double> pack_state(std::span<const AgentState> states) {
  const std::size_t n = states.size();
  std::vector<double> x(kStateBlocks * n);
  for (std::size_t i = 0; i < n; ++i) {
    x[i] = states[i].vn;
    x[n + i] = states[i].q;
    x[2 * n + i] = states[i].e;
    x[3 * n + i] = states[i].p;
  }
  return x;
}

AgentState agent_state(std::span<const double> x, NodeIndex n, NodeIndex i) {
  const auto nu = static_cast<std::size_t>(n), iu = static_cast<std::size_t>(i);
  return {x[iu], x[nu + iu], x[2 * nu + iu], x[3 * nu + iu]};
}

void closed_loop_rhs(const ClosedLoopModel& model, std::span<const double> references,
                     std::span<const double> x, std::span<double> dx, std::span<double> workspace) {
  const auto n = static_cast<std::size_t>(model.num_agents());
  assert(x.size() == kStateBlocks * n && dx.size() == x.size() && workspace.size() >= 2 * n);
  assert(references.size() == n);
  const double* q = x.data() + n;
  const double* p = x.data() + 3 * n;
  double* v = workspace.data();
  double* ed = workspace.data() + n;
  // What every agent transmits (make_message), stored by field.
  for (std::size_t j = 0; j < n; ++j) {
    const AgentState s{x[j], q[j], x[2 * n + j], p[j]};
    const AgentMessage msg = make_message(model.agents[j], model.gains, s);
    v[j] = msg.v;
    ed[j] = msg.ed;
  }
  const auto offsets = model.graph.row_offsets();
  const auto nbrs = model.graph.in_neighbours();
  const double* wv = model.scaled_voltage.data();
  const double* wq = model.scaled_reactive.data();
  const double* wp = model.scaled_power.data();
  for (std::size_t i = 0; i < n; ++i) {
    NeighbourAverages avg;
    for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) {
      const auto j = static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)]);
      const auto ku = static_cast<std::size_t>(k);
      avg.v += wv[ku] * v[j];
      avg.q += wq[ku] * q[j];
      avg.p += wp[ku] * p[j];
      avg.ed += wp[ku] * ed[j];
    }
    AgentParameters a = model.agents[i];
    a.reference = references[i];
    const AgentDerivative d = agent_derivative(a, model.gains, {x[i], q[i], x[2 * n + i], p[i]}, avg);
    dx[i] = d.vn;
    dx[n + i] = d.q;
    dx[2 * n + i] = d.e;
    dx[3 * n + i] = d.p;
  }
}

void closed_loop_rhs_agentwise(const ClosedLoopModel& model, std::span<const double> references,
                               std::span<const double> x, std::span<double> dx) {
  const NodeIndex n = model.num_agents();
  std::vector<AgentMessage> sent(static_cast<std::size_t>(n));
  for (NodeIndex j = 0; j < n; ++j) {
    sent[static_cast<std::size_t>(j)] =
        make_message(model.agents[static_cast<std::size_t>(j)], model.gains, agent_state(x, n, j));
  }
  const auto offsets = model.graph.row_offsets();
  std::vector<AgentMessage> inbox;
  for (NodeIndex i = 0; i < n; ++i) {
    const auto iu = static_cast<std::size_t>(i);
    inbox.clear();
    for (NodeIndex j : model.graph.in_neighbours(i)) inbox.push_back(sent[static_cast<std::size_t>(j)]);
    const auto b = static_cast<std::size_t>(offsets[iu]);
    const auto len = inbox.size();
    const NeighbourAverages avg = accumulate_messages(
        inbox, std::span<const double>(model.scaled_voltage).subspan(b, len),
        std::span<const double>(model.scaled_reactive).subspan(b, len),
        std::span<const double>(model.scaled_power).subspan(b, len));
    AgentParameters a = model.agents[iu];
    a.reference = references[iu];
    const AgentDerivative d = agent_derivative(a, model.gains, agent_state(x, n, i), avg);
    const auto nu = static_cast<std::size_t>(n);
    dx[iu] = d.vn;
    dx[nu + iu] = d.q;
    dx[2 * nu + iu] = d.e;
    dx[3 * nu + iu] = d.p;
  }
}

std::vector<double> voltage_equilibrium(const ClosedLoopModel& model,
                                        std::span<const double> references) {
  // (I + B - Wv/l) V = B (kappa o Vr). The matrix is a non-singular M-matrix (irreducible,
  // weakly row diagonally dominant with at least one strict row), so BiCGSTAB with a diagonal
  // preconditioner converges; it is sparse, O(m) per iteration.
  const auto n = static_cast<std::size_t>(model.num_agents());
  using SpMat = Eigen::SparseMatrix<double, Eigen::RowMajor, std::int64_t>;
  std::vector<Eigen::Triplet<double, std::int64_t>> triplets;
  triplets.reserve(n + model.scaled_voltage.size());
  Eigen::VectorXd rhs(static_cast<Eigen::Index>(n));
  const auto offsets = model.graph.row_offsets();
  const auto nbrs = model.graph.in_neighbours();
  for (std::size_t i = 0; i < n; ++i) {
    const auto& a = model.agents[i];
    triplets.emplace_back(i, i, 1.0 + a.pinning_gain);
    rhs[static_cast<Eigen::Index>(i)] = a.pinning_gain * a.kappa * references[i];
    for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) {
      triplets.emplace_back(i, nbrs[static_cast<std::size_t>(k)],
                            -model.scaled_voltage[static_cast<std::size_t>(k)]);
    }
  }
  SpMat a(static_cast<std::int64_t>(n), static_cast<std::int64_t>(n));
  a.setFromTriplets(triplets.begin(), triplets.end());
  Eigen::BiCGSTAB<SpMat> solver;
  solver.setTolerance(1e-13);
  solver.setMaxIterations(20000);
  solver.compute(a);
  // Start from kappa o Vr_mean: exact when every leader shares one reference.
  Eigen::VectorXd guess(static_cast<Eigen::Index>(n));
  double ref_sum = 0.0, b_sum = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    ref_sum += model.agents[i].pinning_gain * references[i];
    b_sum += model.agents[i].pinning_gain;
  }
  for (std::size_t i = 0; i < n; ++i) {
    guess[static_cast<Eigen::Index>(i)] = model.agents[i].kappa * ref_sum / b_sum;
  }
  Eigen::VectorXd sol = solver.solveWithGuess(rhs, guess);
  return std::vector<double>(sol.data(), sol.data() + sol.size());
}

}  // namespace perron
