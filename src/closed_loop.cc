#include "perron/closed_loop.hpp"

#include <fmt/format.h>

#include <Eigen/IterativeLinearSolvers>
#include <Eigen/SparseCore>
#include <Eigen/SparseLU>
#include <cassert>
#include <cmath>
#include <cstdio>
#include <memory>
#include <string>
#ifdef _OPENMP
#include <omp.h>
#endif

#include "omp_region.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/perron_root.hpp"

namespace perron {

namespace {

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
    throw InputError("control.soc_reference must be finite, got " + format_number(g.soc_reference));
  }
}

namespace {

void validate_agents(const Graph& graph, const std::vector<AgentParameters>& agents) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (agents.size() != n) {
    throw InputError("got parameters for " + std::to_string(agents.size()) + " agents, graph has " +
                     std::to_string(n));
  }
  bool any_leader = false;
  for (std::size_t i = 0; i < n; ++i) {
    const auto& a = agents[i];
    // The message prefix is built only on failure (10^6 agents are validated in a few ms).
    auto who = [&] { return "agent '" + graph.id(static_cast<NodeIndex>(i)) + "': "; };
    auto positive = [](double x) { return std::isfinite(x) && x > 0.0; };
    if (!positive(a.kappa)) require_positive(a.kappa, who() + "kappa");
    if (!positive(a.droop_q)) require_positive(a.droop_q, who() + "droop_q");
    if (!positive(a.inv_capacity)) require_positive(a.inv_capacity, who() + "inv_capacity");
    if (!std::isfinite(a.pinning_gain) || a.pinning_gain < 0.0) {
      throw InputError(who() + "pinning_gain must be finite and >= 0, got " +
                       format_number(a.pinning_gain));
    }
    if (!std::isfinite(a.reference)) throw InputError(who() + "reference must be finite");
    any_leader = any_leader || a.pinning_gain > 0.0;
  }
  if (!any_leader) {
    throw InputError(
        "no leader: at least one agent must be pinned to the voltage reference (leader = true)");
  }
}

void check_design(const Graph& graph, const WeightDesign& d, const char* what) {
  const std::string name(what);
  if (d.target.size() != static_cast<std::size_t>(graph.num_nodes())) {
    throw InputError(name + " design: target has " + std::to_string(d.target.size()) +
                     " values, graph has " + std::to_string(graph.num_nodes()) + " agents");
  }
  if (d.weights.size() != static_cast<std::size_t>(graph.num_links())) {
    throw InputError(name + " design: " + std::to_string(d.weights.size()) +
                     " weights, graph has " + std::to_string(graph.num_links()) + " links");
  }
  require_positive(d.eigenvalue, name + " design eigenvalue");
  for (double w : d.weights) {
    if (!std::isfinite(w) || w <= 0.0) require_positive(w, name + " design weight");
  }
}

// Row scales v_i / s_i of the closed form of `d`, or empty when some scaled weight differs
// from (v_i / s_i) v_j by more than 1e-12 relative.
std::vector<double> closed_form_row_scales(const Graph& graph, const WeightDesign& d,
                                           std::span<const double> scaled_weights) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  const double* v = d.target.data();
  std::vector<double> row(n), senders;
  for (std::size_t i = 0; i < n; ++i) {
    const auto b = static_cast<std::size_t>(offsets[i]);
    const auto e = static_cast<std::size_t>(offsets[i + 1]);
    senders.resize(e - b);
    for (std::size_t k = b; k < e; ++k) senders[k - b] = v[static_cast<std::size_t>(nbrs[k])];
    // The closed form's row (weights.hpp) for lambda = 1: the scaled weights w / l.
    row[i] = design_row_scale(1.0, v[i], senders);
    if (!std::isfinite(row[i]) || !(row[i] > 0.0)) return {};
    for (std::size_t k = b; k < e; ++k) {
      const double expected = row[i] * v[static_cast<std::size_t>(nbrs[k])];
      if (!(std::abs(scaled_weights[k] - expected) <= 1e-12 * std::abs(expected))) return {};
    }
  }
  return row;
}

}  // namespace

ClosedLoopModel assemble_closed_loop(Graph graph, std::vector<AgentParameters> agents,
                                     const ControlGains& gains, double spectral_radius,
                                     WeightDesign voltage, WeightDesign reactive,
                                     WeightDesign power) {
  validate_gains(gains);
  validate_agents(graph, agents);
  check_design(graph, voltage, "voltage");
  check_design(graph, reactive, "reactive");
  check_design(graph, power, "power");
  ClosedLoopModel m;
  m.spectral_radius = spectral_radius;
  m.voltage_design = std::move(voltage);
  m.reactive_design = std::move(reactive);
  m.power_design = std::move(power);
  m.scaled_voltage = scaled(m.voltage_design);
  m.scaled_reactive = scaled(m.reactive_design);
  m.scaled_power = scaled(m.power_design);
  m.graph = std::move(graph);
  m.agents = std::move(agents);
  m.gains = gains;
  return m;
}

bool enable_structured_path(ClosedLoopModel& m) {
  const auto n = static_cast<std::size_t>(m.num_agents());
  const auto rv = closed_form_row_scales(m.graph, m.voltage_design, m.scaled_voltage);
  if (rv.empty()) return false;
  const auto rq = closed_form_row_scales(m.graph, m.reactive_design, m.scaled_reactive);
  if (rq.empty()) return false;
  const auto rp = closed_form_row_scales(m.graph, m.power_design, m.scaled_power);
  if (rp.empty()) return false;
  m.row_scales.resize(n);
  m.message_scales.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    m.row_scales[i] = {rv[i], rq[i], rp[i]};
    m.message_scales[i] = {m.voltage_design.target[i], m.reactive_design.target[i],
                           m.power_design.target[i]};
  }
  m.structured = true;
  return true;
}

ClosedLoopModel build_closed_loop(Graph graph, std::vector<AgentParameters> agents,
                                  const ControlGains& gains, std::optional<double> eigenvalue) {
  validate_gains(gains);
  validate_agents(graph, agents);
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  // One connectivity pass and one Perron solve serve the three designs (each design would
  // otherwise check the graph again and certify itself with two more Perron solves; the
  // designs' residual and Collatz-Wielandt bracket are still computed, in one O(m) pass each).
  require_strongly_connected(graph);
  PerronOptions root_options;
  root_options.check_strong_connectivity = false;
  const double rho = converged_root(perron_root(graph, {}, root_options),
                                    "Perron root of the communication graph");
  const double lambda = eigenvalue.value_or(rho);
  std::vector<double> kappa(n), inv_kq(n), inv_kp(n);
  for (std::size_t i = 0; i < n; ++i) {
    kappa[i] = agents[i].kappa;
    inv_kq[i] = 1.0 / agents[i].droop_q;
    inv_kp[i] = 1.0 / agents[i].inv_capacity;
  }
  DesignOptions design;
  design.check_strong_connectivity = false;
  design.independent_check = false;
  WeightDesign dv = design_weights(graph, kappa, lambda, design);
  WeightDesign dq = design_weights(graph, inv_kq, lambda, design);
  WeightDesign dp = design_weights(graph, inv_kp, lambda, design);
  ClosedLoopModel m = assemble_closed_loop(std::move(graph), std::move(agents), gains, rho,
                                           std::move(dv), std::move(dq), std::move(dp));
  [[maybe_unused]] const bool structured = enable_structured_path(m);
  assert(structured);
  return m;
}

std::size_t rhs_workspace_size(const ClosedLoopModel& model) {
  return 4 * static_cast<std::size_t>(model.num_agents()) + 4;
}

std::vector<double> model_references(const ClosedLoopModel& model) {
  std::vector<double> r(model.agents.size());
  for (std::size_t i = 0; i < r.size(); ++i) r[i] = model.agents[i].reference;
  return r;
}

std::vector<double> pack_state(std::span<const AgentState> states) {
  const std::size_t n = states.size();
  std::vector<double> x(kStateBlocks * n);
  const StateView view(x, n);
  for (std::size_t i = 0; i < n; ++i) view.set_agent(i, states[i]);
  return x;
}

AgentState agent_state(std::span<const double> x, NodeIndex n, NodeIndex i) {
  return ConstStateView(x, static_cast<std::size_t>(n)).agent(static_cast<std::size_t>(i));
}

void AbstractFleetPlant::measure(std::span<const double> soc, std::span<const SetPoints> set_points,
                                 std::span<Measurement> out) const {
  for (std::size_t i = 0; i < out.size(); ++i) {
    const SetPoints& sp = set_points[i];
    out[i] = AbstractPlant::measure(model_.agents[i].droop_q, {sp.vn, sp.q, soc[i], sp.p});
  }
}

void AbstractFleetPlant::derivative(std::span<const double> soc,
                                    std::span<const SetPoints> set_points,
                                    std::span<double> out) const {
  for (std::size_t i = 0; i < out.size(); ++i) {
    const SetPoints& sp = set_points[i];
    out[i] = AbstractPlant::derivative(model_.agents[i].inv_capacity, model_.gains.time_scale,
                                       {sp.vn, sp.q, soc[i], sp.p}, {})
                 .e;
  }
}

// OpenMP over agents, schedule(static): each row is summed by one thread in CSR order, so the
// result does not depend on the number of threads. Small models stay serial, without a team
// (detail::omp_region).
#ifdef _OPENMP
#define PERRON_OMP_FOR _Pragma("omp for schedule(static)")
#else
#define PERRON_OMP_FOR
#endif

namespace {

constexpr std::size_t kParallelMinAgents = 20000;

int rhs_threads(const ClosedLoopModel& model) {
#ifdef _OPENMP
  return model.threads > 0 ? model.threads : omp_get_max_threads();
#else
  (void)model;
  return 1;
#endif
}

// The structured path. `msg` (4n doubles, 32-byte aligned) receives, per agent j, the
// interleaved scaled message (kappa_j V_j, Q_j/KQ_j, P_j/KP_j, Ed_j/KP_j) (message scales of the
// designs); the second pass gathers one 32-byte record per link.
void rhs_structured(const ClosedLoopModel& model, std::span<const double> references,
                    std::span<const double> x, std::span<double> dx, double* msg) {
  const auto n = static_cast<std::size_t>(model.num_agents());
  const ConstStateView state(x, n);
  const StateView rate(dx, n);
  const double* xvn = state.vn().data();
  const double* xq = state.q().data();
  const double* xe = state.e().data();
  const double* xp = state.p().data();
  double* dvn = rate.vn().data();
  double* dq = rate.q().data();
  double* de = rate.e().data();
  double* dp = rate.p().data();
  const AgentParameters* agents = model.agents.data();
  const LoopScales* ms = model.message_scales.data();
  const LoopScales* rs = model.row_scales.data();
  const LinkIndex* offsets = model.graph.row_offsets().data();
  const NodeIndex* nbrs = model.graph.in_neighbours().data();
  const double* refs = references.data();
  const ControlGains gains = model.gains;
  const auto nn = static_cast<std::ptrdiff_t>(n);
  [[maybe_unused]] const int threads = rhs_threads(model);
  [[maybe_unused]] const bool parallel = n >= kParallelMinAgents && threads > 1;
  detail::omp_region(parallel, threads, [&] {
    PERRON_OMP_FOR
    for (std::ptrdiff_t jj = 0; jj < nn; ++jj) {
      const auto j = static_cast<std::size_t>(jj);
      const AgentMessage m =
          make_message(agents[j], gains, AgentState{xvn[j], xq[j], xe[j], xp[j]});
      double* out = msg + 4 * j;
      out[0] = ms[j].v * m.v;
      out[1] = ms[j].q * m.q;
      out[2] = ms[j].p * m.p;
      out[3] = ms[j].p * m.ed;
    }
    PERRON_OMP_FOR
    for (std::ptrdiff_t ii = 0; ii < nn; ++ii) {
      const auto i = static_cast<std::size_t>(ii);
      double sv = 0.0, sq = 0.0, sp = 0.0, se = 0.0;
      const LinkIndex end = offsets[i + 1];
      for (LinkIndex k = offsets[i]; k < end; ++k) {
        const double* in = msg + 4 * static_cast<std::size_t>(nbrs[k]);
        sv += in[0];
        sq += in[1];
        sp += in[2];
        se += in[3];
      }
      const NeighbourAverages avg{rs[i].v * sv, rs[i].q * sq, rs[i].p * sp, rs[i].p * se};
      AgentParameters a = agents[i];
      a.reference = refs[i];
      const AgentDerivative d =
          agent_derivative(a, gains, AgentState{xvn[i], xq[i], xe[i], xp[i]}, avg);
      dvn[i] = d.vn;
      dq[i] = d.q;
      de[i] = d.e;
      dp[i] = d.p;
    }
  });
}

}  // namespace

void closed_loop_rhs_weighted(const ClosedLoopModel& model, std::span<const double> references,
                              std::span<const double> x, std::span<double> dx,
                              std::span<double> workspace) {
  const auto n = static_cast<std::size_t>(model.num_agents());
  assert(x.size() == kStateBlocks * n && dx.size() == x.size() && workspace.size() >= 2 * n);
  assert(references.size() == n);
  const ConstStateView state(x, n);
  const StateView rate(dx, n);
  double* v = workspace.data();
  double* ed = workspace.data() + n;
  const auto offsets = model.graph.row_offsets();
  const auto nbrs = model.graph.in_neighbours();
  const double* wv = model.scaled_voltage.data();
  const double* wq = model.scaled_reactive.data();
  const double* wp = model.scaled_power.data();
  const auto nn = static_cast<std::ptrdiff_t>(n);
  [[maybe_unused]] const int threads = rhs_threads(model);
  [[maybe_unused]] const bool parallel = n >= kParallelMinAgents && threads > 1;
  detail::omp_region(parallel, threads, [&] {
    // What every agent transmits (make_message), stored by field.
    PERRON_OMP_FOR
    for (std::ptrdiff_t jj = 0; jj < nn; ++jj) {
      const auto j = static_cast<std::size_t>(jj);
      const AgentMessage msg = make_message(model.agents[j], model.gains, state.agent(j));
      v[j] = msg.v;
      ed[j] = msg.ed;
    }
    PERRON_OMP_FOR
    for (std::ptrdiff_t ii = 0; ii < nn; ++ii) {
      const auto i = static_cast<std::size_t>(ii);
      NeighbourAverages avg;
      for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) {
        const auto j = static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)]);
        const auto ku = static_cast<std::size_t>(k);
        avg.v += wv[ku] * v[j];
        avg.q += wq[ku] * state.q()[j];
        avg.p += wp[ku] * state.p()[j];
        avg.ed += wp[ku] * ed[j];
      }
      AgentParameters a = model.agents[i];
      a.reference = references[i];
      rate.set_derivative(i, agent_derivative(a, model.gains, state.agent(i), avg));
    }
  });
}

void closed_loop_rhs(const ClosedLoopModel& model, std::span<const double> references,
                     std::span<const double> x, std::span<double> dx, std::span<double> workspace) {
  if (!model.structured) {
    closed_loop_rhs_weighted(model, references, x, dx, workspace);
    return;
  }
  const auto n = static_cast<std::size_t>(model.num_agents());
  assert(x.size() == kStateBlocks * n && dx.size() == x.size());
  assert(references.size() == n);
  assert(model.row_scales.size() == n && model.message_scales.size() == n);
  void* base = workspace.data();
  std::size_t space = workspace.size() * sizeof(double);
  if (workspace.size() >= rhs_workspace_size(model) &&
      std::align(32, 4 * n * sizeof(double), base, space) != nullptr) {
    rhs_structured(model, references, x, dx, static_cast<double*>(base));
  } else {
    std::vector<double> scratch(rhs_workspace_size(model));
    base = scratch.data();
    space = scratch.size() * sizeof(double);
    rhs_structured(model, references, x, dx,
                   static_cast<double*>(std::align(32, 4 * n * sizeof(double), base, space)));
  }
}

void closed_loop_rhs_agentwise(const ClosedLoopModel& model, std::span<const double> references,
                               std::span<const double> x, std::span<double> dx) {
  // The way separate agents would evaluate it: the plant is driven through its inputs (set
  // points) and outputs (measurements); each agent builds its message from its measurement;
  // each receiver gathers its neighbours' messages, accumulates them and runs the law on its
  // own measurement; the set points move at the law's rates and the plant integrates its own
  // state (the battery).
  const auto n = static_cast<std::size_t>(model.num_agents());
  const ConstStateView state(x, n);
  const StateView rate(dx, n);
  std::vector<SetPoints> set_points(n);
  for (std::size_t i = 0; i < n; ++i) {
    set_points[i] = {state.vn()[i], state.q()[i], state.p()[i]};
  }
  const AbstractFleetPlant plant(model);
  std::vector<Measurement> measured(n);
  plant.measure(state.e(), set_points, measured);
  std::vector<AgentMessage> sent(n);
  for (std::size_t j = 0; j < n; ++j) {
    sent[j] = make_message(model.agents[j], model.gains, measured[j]);
    sent[j].stamp.sender = static_cast<NodeIndex>(j);
  }
  const auto offsets = model.graph.row_offsets();
  std::vector<AgentMessage> inbox;
  for (std::size_t i = 0; i < n; ++i) {
    inbox.clear();
    for (NodeIndex j : model.graph.in_neighbours(static_cast<NodeIndex>(i)))
      inbox.push_back(sent[static_cast<std::size_t>(j)]);
    const auto b = static_cast<std::size_t>(offsets[i]);
    const auto len = inbox.size();
    const NeighbourAverages avg =
        accumulate_messages(inbox, std::span<const double>(model.scaled_voltage).subspan(b, len),
                            std::span<const double>(model.scaled_reactive).subspan(b, len),
                            std::span<const double>(model.scaled_power).subspan(b, len));
    AgentParameters a = model.agents[i];
    a.reference = references[i];
    const SetPointRates r = secondary_rates(a, model.gains, measured[i], avg);
    rate.vn()[i] = r.vn;
    rate.q()[i] = r.q;
    rate.p()[i] = r.p;
  }
  plant.derivative(state.e(), set_points, rate.e());
}

std::vector<double> voltage_equilibrium(const ClosedLoopModel& model,
                                        std::span<const double> references) {
  // (I + B - Wv/l) V = B (kappa o Vr). With Wv v = l v (v = kappa), D = diag(v) makes
  // D^-1 (I + B - Wv/l) D row diagonally dominant in the weighted sense (its off-diagonal row
  // sums are exactly 1), strictly in the leaders' rows; on an irreducible pattern the matrix is
  // therefore a non-singular M-matrix (I + B - Wv/l itself is not row diagonally dominant unless
  // v is constant). BiCGSTAB with a diagonal preconditioner solves it in O(m) per iteration;
  // its answer is accepted only when the residual, recomputed here, is small, else a sparse LU
  // solves it; a failure of both is a RunFailure, never a silently wrong V*.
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
  // Accept a solution whose residual is at the rounding level of the data:
  // ||A v - b|| <= 1e-12 (||A|| ||v|| + ||b||) in the infinity norm (||A||_inf <= 2 + 2 max b).
  double norm_a = 0.0;
  for (std::size_t i = 0; i < n; ++i) norm_a = std::max(norm_a, 2.0 + model.agents[i].pinning_gain);
  auto accurate = [&](const Eigen::VectorXd& v) {
    if (!v.allFinite()) return false;
    const double bound =
        1e-12 * (norm_a * v.cwiseAbs().maxCoeff() + rhs.cwiseAbs().maxCoeff()) + 1e-300;
    return (a * v - rhs).cwiseAbs().maxCoeff() <= bound;
  };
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
  if (solver.info() != Eigen::Success || !accurate(sol)) {
    const Eigen::SparseMatrix<double> col(a);
    Eigen::SparseLU<Eigen::SparseMatrix<double>> lu(col);
    if (lu.info() == Eigen::Success) sol = lu.solve(rhs);
    if (lu.info() != Eigen::Success || !accurate(sol)) {
      throw RunFailure(fmt::format(
          "voltage equilibrium: (I + B - W/l) V = B kappa Vr not solved (BiCGSTAB: {} after {} "
          "iterations, estimated error {}; sparse LU: {})",
          solver.info() == Eigen::Success ? "converged" : "did not converge", solver.iterations(),
          solver.error(), lu.info() == Eigen::Success ? "inaccurate" : lu.lastErrorMessage()));
    }
  }
  return std::vector<double>(sol.data(), sol.data() + sol.size());
}

}  // namespace perron
