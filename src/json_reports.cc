#include "perron/json_reports.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>
#include <optional>
#include <vector>

#include "perron/analysis/sampled_delay.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/stability.hpp"

namespace perron {

namespace {

using nlohmann::json;

json finite_or_null(double v) { return std::isfinite(v) ? json(v) : json(); }

std::string document(const json& j) { return j.dump(2) + "\n"; }

json certificate_object(const WeightCertificate& c) {
  // Only converged values are printed; null otherwise, with the reason in independent_check.
  const json independent_root = c.independent_converged ? json(c.perron_root) : json(nullptr);
  const char* check = !c.independent_computed
                          ? "skipped (more agents than the independent check's limit)"
                          : (c.independent_converged ? "converged" : "did not converge");
  return {{"max_residual", c.max_residual},
          {"min_weight", c.min_weight},
          {"perron_root", independent_root},
          {"independent_check", check},
          {"perron_bounds", {c.perron_lower, c.perron_upper}},
          {"left_vector", c.left_vector}};
}

// A verdict that may be unknown (Arnoldi did not converge): null then, never a guess.
json verdict_json(const LoopSpectrum& s) { return s.converged ? json(s.stable) : json(); }

// The rightmost eigenvalues as [re, im] pairs (structural zero modes included), at most
// `count` + the structural ones: what the sparse path computes, and the same head of the
// dense spectrum.
json rightmost_json(const LoopSpectrum& s, int count) {
  json a = json::array();
  const std::size_t k =
      std::min(s.eigenvalues.size(), static_cast<std::size_t>(count + s.structural_zero_modes));
  for (std::size_t i = 0; i < k; ++i) {
    a.push_back({finite_or_null(s.eigenvalues[i].real()), finite_or_null(s.eigenvalues[i].imag())});
  }
  return a;
}

json first_order_json(const LoopSpectrum& s, int rightmost_count) {
  return {{"decay_rate", finite_or_null(s.decay_rate)},
          {"spectral_abscissa", finite_or_null(s.spectral_abscissa)},
          {"stable", verdict_json(s)},
          {"converged", s.converged},
          {"spectrum_complete", s.complete},
          {"structural_zero_modes", s.structural_zero_modes},
          {"rightmost_eigenvalues", rightmost_json(s, rightmost_count)}};
}

json second_order_json(const SecondOrderAnalysis& a, int rightmost_count) {
  json j = first_order_json(a.closed_loop, rightmost_count);
  j["gain_bound"] = a.gain_bound ? json(*a.gain_bound) : json();
  j["gain_ratio"] = finite_or_null(a.gain_ratio);
  j["condition_holds"] = a.condition_holds ? json(*a.condition_holds) : json();
  j["min_power_gain"] = a.min_power_gain ? json(*a.min_power_gain) : json();
  return j;
}

// Sampled-data and delay certificates of a loop (analysis/sampled_delay.hpp): null when the
// spectrum was not complete ("certificate_status": "unverified").
void add_certificate(json& j, const LoopCertificate& c) {
  const auto opt = [](const std::optional<double>& v) { return v ? finite_or_null(*v) : json(); };
  j["max_sampling_period_s"] = opt(c.max_sampling_period_s);
  j["delay_margin_s"] = opt(c.delay_margin_s);
  j["delay_independent"] = c.delay_independent ? json(*c.delay_independent) : json();
  j["delay_independent_reason"] = c.delay_independent_reason;
  j["delay_independent_max_period_s"] = opt(c.delay_independent_max_period_s);
  j["certificate_status"] = to_string(c.status);
}

// The recommendation is a value: infeasible (kP above its cap, or none at all) is reported with
// its reason, not as an error.
json recommendation_json(const GainRecommendation& r) {
  return {{"feasible", r.feasible},
          {"k_power", r.power_gain ? finite_or_null(*r.power_gain) : json()},
          {"k_energy", finite_or_null(r.energy_gain)},
          {"decay_rate", r.decay_rate ? finite_or_null(*r.decay_rate) : json()},
          {"min_power_gain", finite_or_null(r.min_power_gain)},
          {"max_power_gain", finite_or_null(r.max_power_gain)},
          {"reason", r.feasible ? json() : json(r.reason)}};
}

}  // namespace

void refuse_single_agent(const Graph& graph, const std::string& file) {
  if (graph.num_nodes() < 2) {
    throw InputError(fmt::format("graph has a single agent '{}' and no links; weights and the "
                                 "Perron root need at least 2 agents",
                                 printable(graph.id(0))),
                     file);
  }
}

std::string weights_json(const Graph& graph, const PerronResult& rho, double eigenvalue,
                         std::string_view method, const WeightDesign& design) {
  const auto links = graph.links();
  json w = json::array();
  for (std::size_t k = 0; k < links.size(); ++k) {
    w.push_back({{"source", graph.id(links[k].source)},
                 {"target", graph.id(links[k].target)},
                 {"weight", design.weights[k]}});
  }
  const json j = {{"nodes", graph.ids()},
                  {"spectral_radius", rho.converged ? json(rho.root) : json(nullptr)},
                  {"eigenvalue", eigenvalue},
                  {"method", std::string(method)},
                  {"weights", w},
                  {"certificate", certificate_object(design.certificate)}};
  return document(j);
}

std::string certificate_json(const WeightCertificate& certificate) {
  return certificate_object(certificate).dump();
}

std::string centrality_json(const Graph& graph, const PerronResult& r) {
  const json j = {{"nodes", graph.ids()},
                  {"spectral_radius", r.root},
                  {"bounds", {r.lower_bound, r.upper_bound}},
                  {"vector", r.vector},
                  {"primitive", r.primitive},
                  {"period", graph_period(graph)},
                  {"iterations", r.iterations}};
  return document(j);
}

std::string analyze_scenario_report(const Scenario& scenario) {
  const ClosedLoopModel model = scenario_model(scenario);
  const ModelStability st = analyze_model(model);
  constexpr int kShown = 6;
  json j;
  j["scenario"] = scenario.name;
  j["nodes"] = model.graph.ids();
  j["spectral_radius"] = model.spectral_radius;
  j["voltage"] = first_order_json(st.voltage, kShown);
  j["reactive_power"] = first_order_json(st.reactive, kShown);
  j["soc"] = second_order_json(st.soc, kShown);
  const ModelCertificates certs = certify_model(model, st);
  add_certificate(j["voltage"], certs.voltage);
  add_certificate(j["reactive_power"], certs.reactive);
  add_certificate(j["soc"], certs.soc);
  const std::optional<bool> stable = st.verdict();
  j["stable"] = stable ? json(*stable) : json();
  if (st.soc.gain_bound) {
    SecondOrderLoop loop{
        &model.graph,           model.power_design.weights, model.power_design.eigenvalue,
        scenario.gains.k_power, scenario.gains.k_energy,    scenario.gains.time_scale};
    j["soc"]["recommended"] = recommendation_json(recommend_power_gain(loop));
  }
  return document(j);
}

void require_analyzable(const Graph& graph, const std::string& graph_file) {
  require_strongly_connected(graph, graph_file);
  if (graph.num_nodes() > kAnalyzeMaxNodes) {
    throw InputError(fmt::format("analyze computes spectra for at most {} agents (dense up to "
                                 "{}, Arnoldi above); this graph has {}",
                                 kAnalyzeMaxNodes, kDenseSpectrumMaxNodes, graph.num_nodes()),
                     graph_file);
  }
}

std::string analyze_graph_report(const Graph& graph, std::span<const double> target,
                                 const GraphAnalysisOptions& options,
                                 const std::string& graph_file) {
  require_analyzable(graph, graph_file);
  const double rho = converged_root(perron_root(graph), "Perron root of " + graph_file);
  const WeightDesign d = design_weights(graph, target, rho);
  const GraphAnalysis a = analyze_graph(graph, d, options, graph_file);
  json j;
  j["nodes"] = graph.ids();
  j["spectral_radius"] = rho;
  j["leaderless"] = first_order_json(a.leaderless, options.rightmost_count);
  // Pinned first-order loop with one leader (b = 1), as in the paper's case.
  j["pinned"] = first_order_json(a.pinned, options.rightmost_count);
  j["pinned"]["leader"] = graph.id(a.leader);
  j["second_order"] = second_order_json(a.second_order, options.rightmost_count);
  j["second_order"]["k_power"] = options.k_power;
  j["second_order"]["k_energy"] = options.k_energy;
  j["second_order"]["time_scale"] = options.time_scale;
  const GraphCertificates certs = certify_graph(a, options);
  add_certificate(j["leaderless"], certs.leaderless);
  add_certificate(j["pinned"], certs.pinned);
  add_certificate(j["second_order"], certs.second_order);
  return document(j);
}

}  // namespace perron
