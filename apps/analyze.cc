// perron analyze: spectra, decay rates and the second-order gain condition of a scenario's
// loops, or of one graph and target.
#include <fmt/core.h>
#include <fmt/format.h>

#include <algorithm>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/analysis/sampled_delay.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/model_stability.hpp"
#include "perron/perron_root.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "perron/stability.hpp"
#include "perron/weights.hpp"

namespace perron::cli {

namespace {

using nlohmann::json;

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

// analyze --graph computes spectra densely up to kDenseSpectrumMaxNodes agents and with
// Arnoldi (rightmost eigenvalues, converged flags, gain bound unknown) up to this many: above,
// Arnoldi takes ~10 s at 5000 agents on small-world graphs and minutes at 10^4.
constexpr NodeIndex kAnalyzeMaxNodes = 5000;

struct AnalyzeArgs {
  std::string scenario, graph, target, leader;
  std::optional<double> kP, kE, time_scale, k_first_order;
};

int run_analyze(const AnalyzeArgs& args) {
  json j;
  if (!args.scenario.empty()) {
    if (!args.graph.empty() || !args.target.empty() || !args.leader.empty()) {
      throw InputError("give either SCENARIO.toml or --graph/--target/--leader, not both");
    }
    // A scenario's gains are its [control] table, the ones `simulate` runs: analysing others
    // under the scenario's name would report a verdict for a run that does not exist.
    std::vector<std::string> given;
    if (args.kP) given.push_back(fmt::format("--kP {}", *args.kP));
    if (args.kE) given.push_back(fmt::format("--kE {}", *args.kE));
    if (args.time_scale) given.push_back(fmt::format("--time-scale {}", *args.time_scale));
    if (args.k_first_order) given.push_back(fmt::format("--gain {}", *args.k_first_order));
    if (!given.empty()) {
      throw InputError(fmt::format("{} given with a scenario: --kP, --kE, --time-scale and --gain "
                                   "apply to --graph only; set the scenario's gains in its "
                                   "[control] table",
                                   fmt::join(given, ", ")),
                       args.scenario);
    }
    const Scenario scenario = load_scenario(args.scenario);
    const ClosedLoopModel model = scenario_model(scenario);
    const ModelStability st = analyze_model(model);
    constexpr int kShown = 6;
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
  } else {
    if (args.graph.empty() || args.target.empty()) {
      throw InputError("analyze needs SCENARIO.toml or both --graph and --target");
    }
    GraphAnalysisOptions options;
    if (!args.leader.empty()) options.leader = args.leader;
    options.gain = args.k_first_order.value_or(1.0);
    options.k_power = args.kP.value_or(1.0);
    options.k_energy = args.kE.value_or(1.0);
    options.time_scale = args.time_scale.value_or(1.0);
    options.validate();
    const Graph graph = read_graph(args.graph);
    require_strongly_connected(graph, args.graph);
    if (graph.num_nodes() > kAnalyzeMaxNodes) {
      throw InputError(fmt::format("analyze computes spectra for at most {} agents (dense up to "
                                   "{}, Arnoldi above); this graph has {}",
                                   kAnalyzeMaxNodes, kDenseSpectrumMaxNodes, graph.num_nodes()),
                       args.graph);
    }
    const std::vector<double> target = read_node_values(args.target, graph);
    const double rho = converged_root(perron_root(graph), "Perron root of " + args.graph);
    const WeightDesign d = design_weights(graph, target, rho);
    const GraphAnalysis a = analyze_graph(graph, d, options, args.graph);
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
  }
  write_stdout(j.dump(2) + "\n");
  return 0;
}

}  // namespace

Runner add_analyze(CLI::App& app) {
  auto args = std::make_shared<AnalyzeArgs>();
  auto* cmd =
      app.add_subcommand("analyze", "Spectra, decay rates and the second-order gain condition");
  cmd->add_option("scenario", args->scenario, "Scenario TOML file");
  cmd->add_option("--graph", args->graph, "Edge list CSV (with --target)");
  cmd->add_option("--target", args->target,
                  "Target vector CSV: the Perron vector of every loop analysed");
  cmd->add_option("--leader", args->leader,
                  "Leader of the pinned first-order loop (--graph; default the first node)");
  cmd->add_option("--kP", args->kP,
                  "Power (velocity) gain of the second-order loop (--graph; default 1)");
  cmd->add_option("--kE", args->kE,
                  "Energy (position) gain of the second-order loop (--graph; default 1)");
  cmd->add_option("--time-scale", args->time_scale,
                  "Time scale T of dE/dt = -(1/T) KP P (--graph; default 1)");
  cmd->add_option("--gain", args->k_first_order,
                  "Gain of the first-order loops (--graph; default 1)");
  return [cmd, args]() { return *cmd ? run_analyze(*args) : -1; };
}

}  // namespace perron::cli
