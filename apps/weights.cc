// perron weights and perron centrality: weight design with its certificate, and the Perron
// root and vector of a graph.
#include "perron/weights.hpp"

#include <fmt/core.h>

#include <iostream>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/perron_root.hpp"

namespace perron::cli {

namespace {

using nlohmann::json;

struct WeightsArgs {
  std::string graph, target, method = "min-norm", format = "json";
  std::optional<double> eigenvalue;
};

int run_weights(const WeightsArgs& args) {
  const Graph graph = read_graph(args.graph);
  require_strongly_connected(graph, args.graph);
  const std::vector<double> target = read_node_values(args.target, graph);
  const PerronResult rho = perron_root(graph);
  const double lambda = args.eigenvalue.value_or(rho.root);
  const auto method = args.method == "pinv" ? WeightMethod::kPinv : WeightMethod::kMinNorm;
  WeightDesign design;
  try {
    design = design_weights(graph, target, lambda, method);
  } catch (const InputError& e) {
    throw InputError(e.what(), e.file().empty() ? args.graph : e.file(), e.line());
  }
  const auto links = graph.links();
  if (args.format == "csv") {
    std::string out = "source,target,weight\n";
    for (std::size_t k = 0; k < links.size(); ++k) {
      out += fmt::format("{},{},{}\n", graph.id(links[k].source), graph.id(links[k].target),
                         design.weights[k]);
    }
    write_stdout(out);
    return 0;
  }
  json w = json::array();
  for (std::size_t k = 0; k < links.size(); ++k) {
    w.push_back({{"source", graph.id(links[k].source)},
                 {"target", graph.id(links[k].target)},
                 {"weight", design.weights[k]}});
  }
  const auto& c = design.certificate;
  json j = {{"nodes", graph.ids()},
            {"spectral_radius", rho.root},
            {"eigenvalue", lambda},
            {"method", args.method},
            {"weights", w},
            {"certificate",
             {{"max_residual", c.max_residual},
              {"min_weight", c.min_weight},
              {"perron_root", c.perron_root},
              {"perron_bounds", {c.perron_lower, c.perron_upper}},
              {"left_vector", c.left_vector}}}};
  write_stdout(j.dump(2) + "\n");
  return 0;
}

int run_centrality(const std::string& graph_file) {
  const Graph graph = read_graph(graph_file);
  require_strongly_connected(graph, graph_file);
  const PerronResult r = perron_root(graph);
  if (!r.converged) {
    std::cerr << fmt::format(
        "perron: error: {}: Perron iteration did not converge (bounds [{}, {}])\n", graph_file,
        r.lower_bound, r.upper_bound);
    return kExitRuntime;
  }
  json j = {{"nodes", graph.ids()},
            {"spectral_radius", r.root},
            {"bounds", {r.lower_bound, r.upper_bound}},
            {"vector", r.vector},
            {"primitive", r.primitive},
            {"period", graph_period(graph)},
            {"iterations", r.iterations}};
  write_stdout(j.dump(2) + "\n");
  return 0;
}

}  // namespace

Runner add_weights(CLI::App& app) {
  auto args = std::make_shared<WeightsArgs>();
  auto* cmd = app.add_subcommand("weights",
                                 "Design link weights with a prescribed Perron vector (Lemma 1)");
  cmd->add_option("--graph", args->graph, "Edge list CSV (source,target) or Matrix Market .mtx")
      ->required();
  cmd->add_option("--target", args->target, "Target vector CSV (node,value), values > 0")
      ->required();
  cmd->add_option("--eigenvalue", args->eigenvalue, "Eigenvalue lambda > 0 (default: rho(Z))");
  cmd->add_option("--method", args->method,
                  "min-norm (closed form, O(m)) or pinv (dense oracle, small graphs)")
      ->check(CLI::IsMember({"min-norm", "pinv"}))
      ->capture_default_str();
  cmd->add_option("--format", args->format, "json or csv (source,target,weight)")
      ->check(CLI::IsMember({"json", "csv"}))
      ->capture_default_str();
  return [cmd, args]() { return *cmd ? run_weights(*args) : -1; };
}

Runner add_centrality(CLI::App& app) {
  auto graph = std::make_shared<std::string>();
  auto* cmd = app.add_subcommand("centrality",
                                 "Perron root and vector (eigenvector centrality) of a graph");
  cmd->add_option("--graph", *graph, "Edge list CSV (source,target) or Matrix Market .mtx")
      ->required();
  return [cmd, graph]() { return *cmd ? run_centrality(*graph) : -1; };
}

}  // namespace perron::cli
