// The stability verdict of a model, the refusal of unstable gains and the analysis of one graph
// and target (see include/perron/model_stability.hpp).
#include "perron/model_stability.hpp"

#include <fmt/core.h>

#include <cmath>
#include <limits>
#include <vector>

#include "perron/error.hpp"

namespace perron {

namespace {}  // namespace

void ModelStabilityOptions::validate() const {
  if (dense_max_nodes < 0) {
    throw InputError(fmt::format("dense_max_nodes = {} must be >= 0", dense_max_nodes));
  }
}

std::optional<bool> ModelStability::verdict() const {
  // A loop known not to be stable decides; only then does "unverified" matter.
  if (!voltage.stable || !reactive.stable) return false;
  if (!spectra_computed) return std::nullopt;  // second-order condition not verified
  if (soc.condition_holds && !*soc.condition_holds) return false;
  if (!soc.closed_loop.converged) return std::nullopt;  // Arnoldi: stable is "unknown" then
  if (!soc.closed_loop.stable) return false;
  if (!soc.condition_holds) return std::nullopt;  // sparse path: bound unknown
  return true;
}

ModelStability analyze_model(const ClosedLoopModel& m, const ModelStabilityOptions& options) {
  options.validate();
  ModelStability s;
  if (m.num_agents() > options.dense_max_nodes) {
    s.spectra_computed = false;
    for (LoopSpectrum* l : {&s.voltage, &s.reactive, &s.soc.closed_loop}) {
      l->spectral_abscissa = l->decay_rate = std::numeric_limits<double>::quiet_NaN();
      l->complete = false;
    }
    s.voltage.stable = s.reactive.stable = true;  // by the M-matrix / Perron-Frobenius theorems
    s.reactive.structural_zero_modes = 1;
    s.soc.closed_loop.structural_zero_modes = 2;
    s.soc.closed_loop.stable = false;  // unverified: verdict() reads it as empty, never true
    s.soc.gain_ratio = m.gains.k_power * m.gains.k_power * m.gains.time_scale / m.gains.k_energy;
    return s;
  }
  std::vector<double> pinning(m.agents.size());
  for (std::size_t i = 0; i < pinning.size(); ++i) pinning[i] = m.agents[i].pinning_gain;
  FirstOrderLoop voltage{&m.graph, m.voltage_design.weights, m.voltage_design.eigenvalue, pinning,
                         m.gains.k_voltage};
  FirstOrderLoop reactive{
      &m.graph, m.reactive_design.weights, m.reactive_design.eigenvalue, {}, m.gains.k_reactive};
  voltage.dense_max_nodes = reactive.dense_max_nodes = options.dense_max_nodes;
  s.voltage = analyze_first_order(voltage);
  s.reactive = analyze_first_order(reactive);
  SecondOrderLoop soc;
  soc.graph = &m.graph;
  soc.weights = m.power_design.weights;
  soc.eigenvalue = m.power_design.eigenvalue;
  soc.power_gain = m.gains.k_power;
  soc.energy_gain = m.gains.k_energy;
  soc.time_scale = m.gains.time_scale;
  soc.dense_max_nodes = options.dense_max_nodes;
  s.soc = analyze_second_order(soc);
  return s;
}

std::optional<std::string> instability_reason(const ModelStability& st, const ControlGains& g) {
  if (!st.voltage.stable) {
    return fmt::format("voltage loop is not stable (spectral abscissa {})",
                       st.voltage.spectral_abscissa);
  }
  if (!st.reactive.stable) {
    return fmt::format("reactive-power loop is not stable (spectral abscissa {})",
                       st.reactive.spectral_abscissa);
  }
  if (st.soc.condition_holds && !*st.soc.condition_holds) {
    return fmt::format(
        "SoC/active-power loop is unstable: k_power^2 * time_scale / k_energy = {:.6g} does not "
        "exceed the gain bound {:.6g}; use k_power > {:.6g} (for k_energy = {:g}, time_scale = "
        "{:g})",
        st.soc.gain_ratio, st.soc.gain_bound.value_or(std::nan("")),
        st.soc.min_power_gain.value_or(std::nan("")), g.k_energy, g.time_scale);
  }
  // Unverified (no spectra, or Arnoldi did not converge): not a reason to refuse.
  if (!st.spectra_computed || !st.soc.closed_loop.converged) return std::nullopt;
  if (!st.soc.closed_loop.stable) {
    return fmt::format("SoC/active-power loop is not stable (spectral abscissa {})",
                       st.soc.closed_loop.spectral_abscissa);
  }
  return std::nullopt;
}

void GraphAnalysisOptions::validate() const {
  require_positive(gain, "gain (first-order loops)");
  require_positive(k_power, "k_power (kP)");
  require_positive(k_energy, "k_energy (kE)");
  require_positive(time_scale, "time_scale (T)");
  if (dense_max_nodes < 0) {
    throw InputError(fmt::format("dense_max_nodes = {} must be >= 0", dense_max_nodes));
  }
  if (rightmost_count < 1) {
    throw InputError(fmt::format("rightmost_count = {} must be >= 1", rightmost_count));
  }
  if (leader && leader->empty()) throw InputError("leader must be an agent id, not empty");
}

GraphAnalysis analyze_graph(const Graph& graph, const WeightDesign& design,
                            const GraphAnalysisOptions& options, const std::string& graph_file) {
  try {
    options.validate();
  } catch (const InputError& e) {
    throw InputError(e.what(), graph_file);
  }
  GraphAnalysis out;
  if (options.leader) {
    const auto found = graph.find(*options.leader);
    if (!found) {
      throw InputError(fmt::format("leader '{}' is not an agent of the graph ({} agents)",
                                   printable(*options.leader), graph.num_nodes()),
                       graph_file);
    }
    out.leader = *found;
  }
  FirstOrderLoop loop{&graph, design.weights, design.eigenvalue, {}, options.gain};
  loop.dense_max_nodes = options.dense_max_nodes;
  loop.rightmost_count = options.rightmost_count;
  out.leaderless = analyze_first_order(loop);
  // The pinned loop with one leader, b = 1, as in the paper's case.
  std::vector<double> pinning(static_cast<std::size_t>(graph.num_nodes()), 0.0);
  pinning[static_cast<std::size_t>(out.leader)] = 1.0;
  loop.pinning = pinning;
  out.pinned = analyze_first_order(loop);
  SecondOrderLoop so{
      &graph,           design.weights,     design.eigenvalue,       options.k_power,
      options.k_energy, options.time_scale, options.dense_max_nodes, options.rightmost_count};
  out.second_order = analyze_second_order(so);
  return out;
}

}  // namespace perron
