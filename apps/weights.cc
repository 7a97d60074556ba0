// perron weights and perron centrality: weight design with its certificate, and the Perron
// root and vector of a graph.
#include "perron/weights.hpp"

#include <fmt/core.h>

#include <charconv>
#include <cmath>
#include <fstream>
#include <iostream>
#include <optional>
#include <string>
#include <vector>

#include "cli.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/json_reports.hpp"
#include "perron/perron_root.hpp"

namespace perron::cli {

namespace {

struct WeightsArgs {
  std::string graph, target, method = "min-norm", format = "json";
  std::optional<double> eigenvalue;  // '' and non-finite values are refused by main's check
};

// The 1-based line of agent `id` in a node,value file (0 when not found): only on the error
// path, to point at the target that cannot be designed.
int line_of_node(const std::string& path, const std::string& id) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (number == 1 && line.rfind("\xEF\xBB\xBF", 0) == 0) line.erase(0, 3);
    const auto comma = line.find(',');
    std::string field = line.substr(0, comma);
    const auto b = field.find_first_not_of(" \t");
    const auto e = field.find_last_not_of(" \t\r");
    field = b == std::string::npos ? std::string() : field.substr(b, e - b + 1);
    if (field == id && comma != std::string::npos) return number;
  }
  return 0;
}

int run_weights(const WeightsArgs& args) {
  const std::optional<double> given = args.eigenvalue;
  const Graph graph = read_graph(args.graph);
  require_strongly_connected(graph, args.graph);
  refuse_single_agent(graph, args.graph);
  const std::vector<double> target = read_node_values(args.target, graph);
  const PerronResult rho = perron_root(graph);
  // The default lambda = rho(Z) must be certified: an unconverged estimate is not used.
  const double lambda =
      given ? *given
            : converged_root(rho, "Perron root of " + args.graph + " (default eigenvalue)");
  const auto method = args.method == "pinv" ? WeightMethod::kPinv : WeightMethod::kMinNorm;
  WeightDesign design;
  try {
    design = design_weights(graph, target, lambda, method);
  } catch (const TargetRangeError& e) {
    throw InputError(e.what(), args.target, line_of_node(args.target, graph.id(e.agent())));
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
  write_stdout(weights_json(graph, rho, lambda, args.method, design));
  return 0;
}

int run_centrality(const std::string& graph_file) {
  const Graph graph = read_graph(graph_file);
  require_strongly_connected(graph, graph_file);
  refuse_single_agent(graph, graph_file);
  const PerronResult r = perron_root(graph);
  if (!r.converged) {
    std::cerr << fmt::format(
        "perron: error: {}: Perron iteration did not converge (bounds [{}, {}])\n", graph_file,
        r.lower_bound, r.upper_bound);
    return kExitRuntime;
  }
  write_stdout(centrality_json(graph, r));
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
  cmd->add_option("--eigenvalue", args->eigenvalue,
                  "Eigenvalue lambda > 0, normal double (default: rho(Z), certified)");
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
