#pragma once
// The JSON documents `perron weights`, `perron centrality` and `perron analyze` print, built in
// one place so that every front end (the CLI, the Python module) emits the same keys and the
// same bytes. Each function returns the pretty-printed document (indent 2) followed by '\n',
// exactly what the CLI writes to stdout; non-finite numbers are written as null.
#include <span>
#include <string>
#include <string_view>

#include "perron/graph.hpp"
#include "perron/model_stability.hpp"
#include "perron/perron_root.hpp"
#include "perron/scenario.hpp"
#include "perron/weights.hpp"

namespace perron {

// A lone agent has no link: rho(Z) = 0 and W v = lambda v has no solution for lambda > 0.
// Throws InputError (naming `file`) for a graph with fewer than 2 agents: what `perron weights`
// and `perron centrality` check after strong connectivity.
void refuse_single_agent(const Graph& graph, const std::string& file = {});

// `perron weights --format json`: nodes, spectral_radius (of Z; null unless converged),
// eigenvalue, method, weights [{source, target, weight}] in CSR order, certificate.
std::string weights_json(const Graph& graph, const PerronResult& rho, double eigenvalue,
                         std::string_view method, const WeightDesign& design);

// The "certificate" object of weights_json alone (compact, no trailing newline): max_residual,
// min_weight, perron_root (null unless the independent check converged), independent_check,
// perron_bounds, left_vector.
std::string certificate_json(const WeightCertificate& certificate);

// `perron centrality` for a converged result: nodes, spectral_radius, bounds, vector,
// primitive, period, iterations.
std::string centrality_json(const Graph& graph, const PerronResult& result);

// `perron analyze SCENARIO.toml`: the scenario's model, the spectra of its three loops, the
// verdict, and (when the gain bound is known) the recommended kP.
std::string analyze_scenario_report(const Scenario& scenario);

// `perron analyze` refuses graphs above this many agents (dense spectra up to
// kDenseSpectrumMaxNodes, Arnoldi above): Arnoldi takes ~10 s at 5000 agents on small-world
// graphs and minutes at 10^4.
inline constexpr NodeIndex kAnalyzeMaxNodes = 5000;
// Throws InputError (naming `graph_file`) unless the graph is strongly connected and has at
// most kAnalyzeMaxNodes agents: the checks `perron analyze --graph` makes before reading the
// targets.
void require_analyzable(const Graph& graph, const std::string& graph_file = {});

// `perron analyze --graph --target`: require_analyzable, then designs the weights for `target` with
// lambda = rho(Z) (certified: RunFailure otherwise), and reports the leaderless, pinned and
// second-order loops. `options` must be valid (GraphAnalysisOptions::validate()).
std::string analyze_graph_report(const Graph& graph, std::span<const double> target,
                                 const GraphAnalysisOptions& options,
                                 const std::string& graph_file = {});

}  // namespace perron
