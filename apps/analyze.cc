// perron analyze: spectra, decay rates and the second-order gain condition of a scenario's
// loops, or of one graph and target.
#include <fmt/core.h>

#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/perron_root.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "perron/stability.hpp"
#include "perron/weights.hpp"

namespace perron::cli {

namespace {

using nlohmann::json;

json first_order_json(const LoopSpectrum& s) {
  return {{"decay_rate", finite_or_null(s.decay_rate)},
          {"spectral_abscissa", finite_or_null(s.spectral_abscissa)},
          {"stable", s.stable},
          {"spectrum_complete", s.complete},
          {"structural_zero_modes", s.structural_zero_modes}};
}

json second_order_json(const SecondOrderAnalysis& a) {
  json j = first_order_json(a.closed_loop);
  j["gain_bound"] = a.gain_bound ? json(*a.gain_bound) : json();
  j["gain_ratio"] = finite_or_null(a.gain_ratio);
  j["condition_holds"] = a.condition_holds ? json(*a.condition_holds) : json();
  j["min_power_gain"] = a.min_power_gain ? json(*a.min_power_gain) : json();
  return j;
}

struct AnalyzeArgs {
  std::string scenario, graph, target;
  std::optional<double> kP, kE;
  double time_scale = 1.0, k_first_order = 1.0;
};

int run_analyze(const AnalyzeArgs& args) {
  json j;
  if (!args.scenario.empty()) {
    if (!args.graph.empty() || !args.target.empty()) {
      throw InputError("give either SCENARIO.toml or --graph/--target, not both");
    }
    const Scenario scenario = load_scenario(args.scenario);
    const ClosedLoopModel model = scenario_model(scenario);
    const ModelStability st = analyze_model(model);
    j["scenario"] = scenario.name;
    j["nodes"] = model.graph.ids();
    j["spectral_radius"] = model.spectral_radius;
    j["voltage"] = first_order_json(st.voltage);
    j["reactive_power"] = first_order_json(st.reactive);
    j["soc"] = second_order_json(st.soc);
    j["stable"] = st.all_stable();
    if (st.soc.gain_bound) {
      SecondOrderLoop loop{
          &model.graph,           model.power_design.weights, model.power_design.eigenvalue,
          scenario.gains.k_power, scenario.gains.k_energy,    scenario.gains.time_scale};
      const auto rec = recommend_power_gain(loop);
      j["soc"]["recommended"] = {{"k_power", rec.power_gain},
                                 {"k_energy", rec.energy_gain},
                                 {"decay_rate", rec.decay_rate}};
    }
  } else {
    if (args.graph.empty() || args.target.empty()) {
      throw InputError("analyze needs SCENARIO.toml or both --graph and --target");
    }
    const Graph graph = read_graph(args.graph);
    require_strongly_connected(graph, args.graph);
    if (graph.num_nodes() > kDenseSpectrumMaxNodes) {
      throw InputError(
          fmt::format(
              "analyze computes whole spectra and is limited to {} agents (this graph has {})",
              kDenseSpectrumMaxNodes, graph.num_nodes()),
          args.graph);
    }
    const std::vector<double> target = read_node_values(args.target, graph);
    const PerronResult rho = perron_root(graph);
    const WeightDesign d = design_weights(graph, target, rho.root);
    j["nodes"] = graph.ids();
    j["spectral_radius"] = rho.root;
    const LoopSpectrum leaderless =
        analyze_first_order({&graph, d.weights, d.eigenvalue, {}, args.k_first_order});
    j["leaderless"] = first_order_json(leaderless);
    // Pinned first-order loop with the first node as the leader (b = 1), as in the paper's case.
    std::vector<double> pinning(static_cast<std::size_t>(graph.num_nodes()), 0.0);
    pinning[0] = 1.0;
    j["pinned"] = first_order_json(
        analyze_first_order({&graph, d.weights, d.eigenvalue, pinning, args.k_first_order}));
    j["pinned"]["leader"] = graph.id(0);
    SecondOrderLoop loop{
        &graph,         d.weights, d.eigenvalue, args.kP.value_or(1.0), args.kE.value_or(1.0),
        args.time_scale};
    const SecondOrderAnalysis so = analyze_second_order(loop);
    j["second_order"] = second_order_json(so);
    j["second_order"]["k_power"] = loop.power_gain;
    j["second_order"]["k_energy"] = loop.energy_gain;
    j["second_order"]["time_scale"] = loop.time_scale;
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
  cmd->add_option("--kP", args->kP, "Power (velocity) gain of the second-order loop (default 1)");
  cmd->add_option("--kE", args->kE, "Energy (position) gain of the second-order loop (default 1)");
  cmd->add_option("--time-scale", args->time_scale,
                  "Time scale T of dE/dt = -(1/T) KP P (default 1)");
  cmd->add_option("--gain", args->k_first_order, "Gain of the first-order loops (default 1)");
  return [cmd, args]() { return *cmd ? run_analyze(*args) : -1; };
}

}  // namespace perron::cli
