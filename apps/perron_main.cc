// perron — command-line front end. The contract (subcommands, options, JSON shapes, exit codes)
// is documented in the README and used by scripts and tests; keep it stable.
//   exit 0: success; 1: numerical or run-time failure; 2: bad input or usage.
//   errors: one line on stderr, "perron: error: FILE:LINE: message".
#include <fmt/core.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "perron/atomic_file.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/generators.hpp"
#include "perron/graph_io.hpp"
#include "perron/perron_root.hpp"
#include "perron/pipeline_bench.hpp"
#include "perron/plotting.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"
#include "perron/stability.hpp"
#include "perron/weights.hpp"

namespace {

using nlohmann::json;
namespace fs = std::filesystem;

constexpr int kExitRuntime = 1;
constexpr int kExitInput = 2;

// A failure that is not bad input: exit 1.
struct RuntimeFailure : std::runtime_error {
  using std::runtime_error::runtime_error;
};

json finite_or_null(double v) { return std::isfinite(v) ? json(v) : json(); }

json first_order_json(const perron::LoopSpectrum& s) {
  return {{"decay_rate", finite_or_null(s.decay_rate)},
          {"spectral_abscissa", finite_or_null(s.spectral_abscissa)},
          {"stable", s.stable},
          {"spectrum_complete", s.complete},
          {"structural_zero_modes", s.structural_zero_modes}};
}

json second_order_json(const perron::SecondOrderAnalysis& a) {
  json j = first_order_json(a.closed_loop);
  j["gain_bound"] = a.gain_bound ? json(*a.gain_bound) : json();
  j["gain_ratio"] = finite_or_null(a.gain_ratio);
  j["condition_holds"] = a.condition_holds ? json(*a.condition_holds) : json();
  j["min_power_gain"] = a.min_power_gain ? json(*a.min_power_gain) : json();
  return j;
}

// Refusal text for unstable gains (used by simulate and analyze).
std::optional<std::string> instability(const perron::ModelStability& st,
                                       const perron::ControlGains& g) {
  if (!st.voltage.stable)
    return fmt::format("voltage loop is not stable (spectral abscissa {})",
                       st.voltage.spectral_abscissa);
  if (!st.reactive.stable)
    return fmt::format("reactive-power loop is not stable (spectral abscissa {})",
                       st.reactive.spectral_abscissa);
  if (st.soc.condition_holds && !*st.soc.condition_holds) {
    return fmt::format(
        "SoC/active-power loop is unstable: k_power^2 * time_scale / k_energy = {:.6g} does not "
        "exceed the gain bound {:.6g}; "
        "use k_power > {:.6g} (for k_energy = {:g}, time_scale = {:g}) or pass --allow-unstable",
        st.soc.gain_ratio, *st.soc.gain_bound, *st.soc.min_power_gain, g.k_energy, g.time_scale);
  }
  if (!st.spectra_computed) return std::nullopt;  // second-order condition unverified at this size
  if (!st.soc.closed_loop.stable)
    return fmt::format("SoC/active-power loop is not stable (spectral abscissa {})",
                       st.soc.closed_loop.spectral_abscissa);
  return std::nullopt;
}

void write_stdout(const std::string& text) {
  std::fwrite(text.data(), 1, text.size(), stdout);
  std::fflush(stdout);
}

// ---------------------------------------------------------------------------------------------
struct SimulateArgs {
  std::string scenario;
  std::string out = "perron-out";
  bool no_plots = false;
  bool allow_unstable = false;
  bool quiet = false;
  std::vector<std::string> record;  // overrides [output] record
  int record_every = 0;             // record agents 0, K, 2K, ...
};

// A progress bar on stderr for long runs: only when stderr is a terminal, not --quiet, and the
// run has taken more than two seconds; redrawn at most five times a second.
class ProgressBar {
 public:
  ProgressBar(double duration, bool enabled)
      : duration_(duration), enabled_(enabled && ::isatty(2)) {}
  ~ProgressBar() { finish(); }
  // Clears the bar so that later messages start on a clean line.
  void finish() {
    if (drawn_) std::cerr << "\r" << std::string(60, ' ') << "\r" << std::flush;
    drawn_ = false;
    enabled_ = false;
  }
  void update(double t) {
    if (!enabled_) return;
    const auto now = std::chrono::steady_clock::now();
    const double elapsed = std::chrono::duration<double>(now - start_).count();
    if (elapsed < 2.0 || std::chrono::duration<double>(now - last_).count() < 0.2) return;
    last_ = now;
    drawn_ = true;
    const double f = std::clamp(t / duration_, 0.0, 1.0);
    const int filled = static_cast<int>(f * 30);
    std::cerr << fmt::format("\rperron: [{}{}] {:5.1f}% t = {:g} s",
                             std::string(static_cast<std::size_t>(filled), '#'),
                             std::string(static_cast<std::size_t>(30 - filled), '.'), 100 * f, t)
              << std::flush;
  }

 private:
  double duration_;
  bool enabled_;
  bool drawn_ = false;
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now(), last_ = start_;
};

int run_simulate(const SimulateArgs& args) {
  perron::Scenario scenario =
      args.scenario.empty()
          ? perron::parse_scenario(perron::paper_case_toml(), "paper_case.toml (built in)")
          : perron::load_scenario(args.scenario);
  if (!args.record.empty() && args.record_every > 0)
    throw perron::InputError("give --record or --record-every, not both");
  if (!args.record.empty()) scenario.record = args.record;
  if (args.record_every < 0)
    throw perron::InputError(fmt::format("--record-every must be >= 1, got {}", args.record_every));
  const perron::ClosedLoopModel model = perron::scenario_model(scenario);
  const perron::ModelStability stability = perron::analyze_model(model);
  if (!stability.spectra_computed && !args.quiet) {
    std::cerr << fmt::format(
        "perron: warning: {} agents: spectra not computed (above {}); the first-order loops are "
        "stable by theorem, the second-order gain condition is not verified\n",
        model.num_agents(), perron::kDenseSpectrumMaxNodes);
  }
  if (auto why = instability(stability, scenario.gains)) {
    if (!args.allow_unstable) throw perron::InputError(*why, scenario.file);
    if (!args.quiet)
      std::cerr << "perron: warning: " << *why << " — simulating anyway (--allow-unstable)\n";
  }
  perron::SimulationOptions options = perron::scenario_options(scenario, model);
  if (args.record_every > 0) {
    options.record.clear();
    for (perron::NodeIndex i = 0; i < model.num_agents(); i += args.record_every)
      options.record.push_back(i);
  }
  ProgressBar progress(options.duration, !args.quiet);
  options.on_sample = [&progress](double t) { progress.update(t); };
  const perron::SimulationResult result =
      perron::simulate(model, perron::initial_state(scenario, model), options);
  progress.finish();

  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw perron::InputError("cannot create output directory: " + ec.message(), out.string());
  perron::write_file_atomic(out / "timeseries.csv", perron::timeseries_csv(model, result));
  perron::write_file_atomic(out / "summary.json",
                            perron::summary_json(scenario, model, result, stability));

  if (result.soc_out_of_range && !args.quiet) {
    const auto& x = *result.soc_out_of_range;
    std::cerr << fmt::format(
        "perron: warning: SoC of agent {} left [0, 1] at t = {:g} s (E = {:.6g}); "
        "the linear model has no SoC limits\n",
        model.graph.id(x.agent), x.time, x.value);
  }
  if (!result.completed) {
    std::cerr << "perron: error: " << scenario.file << ": simulation stopped: " << result.failure
              << "\n";
    return kExitRuntime;
  }
  if (!args.no_plots) {
    const perron::PlotOutcome plot = perron::plot_results(out);
    if (!plot.ok) {
      std::cerr << "perron: error: " << plot.message << "\n";
      return kExitRuntime;
    }
  }
  if (!args.quiet) {
    std::cerr << fmt::format(
        "perron: {} — {} agents, {:g} s simulated ({} steps): voltage error {:.3g}, Q spread "
        "{:.3g}, "
        "SoC spread {:.3g}, P spread {:.3g}; wrote {}\n",
        scenario.name, model.num_agents(), result.end_time, result.steps,
        result.voltage.final_error, result.reactive.final_error, result.soc.final_error,
        result.active.final_error, out.string());
  }
  return 0;
}

// ---------------------------------------------------------------------------------------------
struct WeightsArgs {
  std::string graph, target, method = "min-norm", format = "json";
  std::optional<double> eigenvalue;
};

int run_weights(const WeightsArgs& args) {
  const perron::Graph graph = perron::read_graph(args.graph);
  perron::require_strongly_connected(graph, args.graph);
  const std::vector<double> target = perron::read_node_values(args.target, graph);
  const perron::PerronResult rho = perron::perron_root(graph);
  const double lambda = args.eigenvalue.value_or(rho.root);
  const auto method =
      args.method == "pinv" ? perron::WeightMethod::kPinv : perron::WeightMethod::kMinNorm;
  perron::WeightDesign design;
  try {
    design = perron::design_weights(graph, target, lambda, method);
  } catch (const perron::InputError& e) {
    throw perron::InputError(e.what(), e.file().empty() ? args.graph : e.file(), e.line());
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
  const perron::Graph graph = perron::read_graph(graph_file);
  perron::require_strongly_connected(graph, graph_file);
  const perron::PerronResult r = perron::perron_root(graph);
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
            {"period", perron::graph_period(graph)},
            {"iterations", r.iterations}};
  write_stdout(j.dump(2) + "\n");
  return 0;
}

// ---------------------------------------------------------------------------------------------
struct AnalyzeArgs {
  std::string scenario, graph, target;
  std::optional<double> kP, kE;
  double time_scale = 1.0, k_first_order = 1.0;
};

int run_analyze(const AnalyzeArgs& args) {
  json j;
  if (!args.scenario.empty()) {
    if (!args.graph.empty() || !args.target.empty()) {
      throw perron::InputError("give either SCENARIO.toml or --graph/--target, not both");
    }
    const perron::Scenario scenario = perron::load_scenario(args.scenario);
    const perron::ClosedLoopModel model = perron::scenario_model(scenario);
    const perron::ModelStability st = perron::analyze_model(model);
    j["scenario"] = scenario.name;
    j["nodes"] = model.graph.ids();
    j["spectral_radius"] = model.spectral_radius;
    j["voltage"] = first_order_json(st.voltage);
    j["reactive_power"] = first_order_json(st.reactive);
    j["soc"] = second_order_json(st.soc);
    j["stable"] = st.all_stable();
    if (st.soc.gain_bound) {
      perron::SecondOrderLoop loop{
          &model.graph,           model.power_design.weights, model.power_design.eigenvalue,
          scenario.gains.k_power, scenario.gains.k_energy,    scenario.gains.time_scale};
      const auto rec = perron::recommend_power_gain(loop);
      j["soc"]["recommended"] = {{"k_power", rec.power_gain},
                                 {"k_energy", rec.energy_gain},
                                 {"decay_rate", rec.decay_rate}};
    }
  } else {
    if (args.graph.empty() || args.target.empty()) {
      throw perron::InputError("analyze needs SCENARIO.toml or both --graph and --target");
    }
    const perron::Graph graph = perron::read_graph(args.graph);
    perron::require_strongly_connected(graph, args.graph);
    if (graph.num_nodes() > perron::kDenseSpectrumMaxNodes) {
      throw perron::InputError(
          fmt::format(
              "analyze computes whole spectra and is limited to {} agents (this graph has {})",
              perron::kDenseSpectrumMaxNodes, graph.num_nodes()),
          args.graph);
    }
    const std::vector<double> target = perron::read_node_values(args.target, graph);
    const perron::PerronResult rho = perron::perron_root(graph);
    const perron::WeightDesign d = perron::design_weights(graph, target, rho.root);
    j["nodes"] = graph.ids();
    j["spectral_radius"] = rho.root;
    const perron::LoopSpectrum leaderless =
        perron::analyze_first_order({&graph, d.weights, d.eigenvalue, {}, args.k_first_order});
    j["leaderless"] = first_order_json(leaderless);
    // Pinned first-order loop with the first node as the leader (b = 1), as in the paper's case.
    std::vector<double> pinning(static_cast<std::size_t>(graph.num_nodes()), 0.0);
    pinning[0] = 1.0;
    j["pinned"] = first_order_json(perron::analyze_first_order(
        {&graph, d.weights, d.eigenvalue, pinning, args.k_first_order}));
    j["pinned"]["leader"] = graph.id(0);
    perron::SecondOrderLoop loop{
        &graph,         d.weights, d.eigenvalue, args.kP.value_or(1.0), args.kE.value_or(1.0),
        args.time_scale};
    const perron::SecondOrderAnalysis so = perron::analyze_second_order(loop);
    j["second_order"] = second_order_json(so);
    j["second_order"]["k_power"] = loop.power_gain;
    j["second_order"]["k_energy"] = loop.energy_gain;
    j["second_order"]["time_scale"] = loop.time_scale;
  }
  write_stdout(j.dump(2) + "\n");
  return 0;
}

// ---------------------------------------------------------------------------------------------
struct GenerateArgs {
  std::string family = "random", out;
  perron::NodeIndex nodes = 0;
  int degree = 3;
  std::uint64_t seed = 1;
  double duration = 10.0;
  bool scenario = false;
};

// Writes DIR/edges.csv and DIR/target.csv (v = the generated capacities, i.e. 1/KP); with
// --scenario also DIR/agents.csv and DIR/scenario.toml, a fleet that `perron simulate` runs.
int run_generate(const GenerateArgs& args) {
  perron::GeneratorOptions opt;
  opt.family = perron::parse_family(args.family);
  opt.nodes = args.nodes;
  opt.degree = args.degree;
  opt.seed = args.seed;
  opt.validate();
  const perron::Graph graph = perron::generate_graph(opt);
  const std::vector<double> capacity = perron::generate_capacities(graph.num_nodes(), args.seed);
  const fs::path out(args.out);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw perron::InputError("cannot create output directory: " + ec.message(), out.string());
  perron::write_edge_csv(out / "edges.csv", graph);
  perron::write_node_values(out / "target.csv", graph, capacity);
  if (args.scenario) {
    // Per-agent data derived deterministically from the seed: KQ = KP = 1/capacity, kappa in
    // [0.95, 1.05], SoC in [0.5, 0.9]; every 50th agent is a leader (pinning one agent of a
    // large fleet gives a voltage decay rate that falls with n).
    const auto kappa_draw = perron::generate_capacities(graph.num_nodes(), args.seed + 1);
    const auto soc_draw = perron::generate_capacities(graph.num_nodes(), args.seed + 2);
    std::string agents = "id,kappa,droop_q,inv_capacity,soc0,p0,q0,v0,leader\n";
    agents.reserve(static_cast<std::size_t>(graph.num_nodes()) * 80);
    for (perron::NodeIndex i = 0; i < graph.num_nodes(); ++i) {
      const auto iu = static_cast<std::size_t>(i);
      const double u_kappa = (kappa_draw[iu] - 0.5) / 1.5, u_soc = (soc_draw[iu] - 0.5) / 1.5;
      agents += fmt::format("{},{},{},{},{},{},{},{},{}\n", graph.id(i), 0.95 + 0.1 * u_kappa,
                            1.0 / capacity[iu], 1.0 / capacity[iu], 0.5 + 0.4 * u_soc, 0.02, 0.05,
                            1.0, i % 50 == 0 ? 1 : 0);
    }
    perron::write_file_atomic(out / "agents.csv", agents);
    perron::write_file_atomic(
        out / "scenario.toml",
        fmt::format("# Generated by: perron generate --family {} --nodes {} --degree {} --seed {} "
                    "--scenario\n"
                    "[scenario]\nname = \"{}-{}\"\nduration = {}\noutput_interval = {}\n\n"
                    "[graph]\nagents = \"agents.csv\"\nedges = \"edges.csv\"\n\n"
                    "[control]\nk_voltage = 2.0\nk_reactive = 2.0\nk_power = 4.0\nk_energy = 10.0\n"
                    "time_scale = 10.0\nsoc_reference = 1.0\n\n"
                    "[solver]\nrtol = 1e-6\natol = 1e-9\nmethod = \"dormand-prince-7-4-5\"\n\n"
                    "[output]\nrecord = [\"{}\"]\n",
                    args.family, args.nodes, args.degree, args.seed, args.family, args.nodes,
                    args.duration, args.duration / 100.0, graph.id(0)));
  }
  return 0;
}

int run_bench(const perron::PipelineBenchOptions& options) {
  const perron::PipelineBenchReport report = perron::run_pipeline_bench(options);
  write_stdout(perron::pipeline_bench_json(report) + "\n");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "perron: distributed multiconsensus control of battery energy storage fleets.\n"
      "Designs communication weights with a prescribed Perron (eigenvector-centrality) vector,\n"
      "analyses the closed loops and simulates the voltage, reactive-power and SoC controllers."};
  app.require_subcommand(1);
  app.set_version_flag("--version", "perron 0.1.0");

  SimulateArgs sim;
  auto* simulate =
      app.add_subcommand("simulate", "Simulate a scenario (default: the paper's built-in case)");
  simulate->add_option("scenario", sim.scenario, "Scenario TOML file (omit for the paper's case)");
  simulate
      ->add_option("--out", sim.out, "Output directory (timeseries.csv, summary.json, figures/)")
      ->capture_default_str();
  simulate->add_flag("--no-plots", sim.no_plots, "Do not draw figures");
  simulate->add_flag("--allow-unstable", sim.allow_unstable,
                     "Simulate even when the gains make a loop unstable");
  simulate->add_flag("--quiet", sim.quiet, "No progress bar, warnings or summary line on stderr");
  simulate
      ->add_option("--record", sim.record,
                   "Agents whose traces are written (comma-separated ids; default: [output] "
                   "record, else all)")
      ->delimiter(',');
  simulate->add_option("--record-every", sim.record_every,
                       "Write the traces of every K-th agent (0, K, 2K, ...)");

  WeightsArgs wa;
  auto* weights = app.add_subcommand(
      "weights", "Design link weights with a prescribed Perron vector (Lemma 1)");
  weights->add_option("--graph", wa.graph, "Edge list CSV (source,target) or Matrix Market .mtx")
      ->required();
  weights->add_option("--target", wa.target, "Target vector CSV (node,value), values > 0")
      ->required();
  weights->add_option("--eigenvalue", wa.eigenvalue, "Eigenvalue lambda > 0 (default: rho(Z))");
  weights
      ->add_option("--method", wa.method,
                   "min-norm (closed form, O(m)) or pinv (dense oracle, small graphs)")
      ->check(CLI::IsMember({"min-norm", "pinv"}))
      ->capture_default_str();
  weights->add_option("--format", wa.format, "json or csv (source,target,weight)")
      ->check(CLI::IsMember({"json", "csv"}))
      ->capture_default_str();

  std::string centrality_graph;
  auto* centrality = app.add_subcommand(
      "centrality", "Perron root and vector (eigenvector centrality) of a graph");
  centrality
      ->add_option("--graph", centrality_graph,
                   "Edge list CSV (source,target) or Matrix Market .mtx")
      ->required();

  AnalyzeArgs an;
  auto* analyze =
      app.add_subcommand("analyze", "Spectra, decay rates and the second-order gain condition");
  analyze->add_option("scenario", an.scenario, "Scenario TOML file");
  analyze->add_option("--graph", an.graph, "Edge list CSV (with --target)");
  analyze->add_option("--target", an.target,
                      "Target vector CSV: the Perron vector of every loop analysed");
  analyze->add_option("--kP", an.kP, "Power (velocity) gain of the second-order loop (default 1)");
  analyze->add_option("--kE", an.kE, "Energy (position) gain of the second-order loop (default 1)");
  analyze->add_option("--time-scale", an.time_scale,
                      "Time scale T of dE/dt = -(1/T) KP P (default 1)");
  analyze->add_option("--gain", an.k_first_order, "Gain of the first-order loops (default 1)");

  GenerateArgs ga;
  auto* generate = app.add_subcommand(
      "generate", "Generate a seeded strongly connected graph (edges.csv, target.csv)");
  generate->add_option("--family", ga.family, "random, ring, feeder or small-world")
      ->capture_default_str();
  generate->add_option("--nodes", ga.nodes, "Number of agents")->required();
  generate->add_option("--degree", ga.degree, "Out-degree (random, small-world)")
      ->capture_default_str();
  generate->add_option("--seed", ga.seed, "Random seed (same seed, same bytes)")
      ->capture_default_str();
  generate->add_option("--out", ga.out, "Output directory")->required();
  generate->add_flag("--scenario", ga.scenario,
                     "Also write agents.csv and scenario.toml for `perron simulate`");
  generate->add_option("--duration", ga.duration, "Horizon of the generated scenario (s)")
      ->capture_default_str();

  perron::PipelineBenchOptions ba;
  auto* bench = app.add_subcommand(
      "bench", "Time the pipeline in memory on a generated graph (JSON on stdout)");
  bench->add_option("--family", ba.family, "random, ring, feeder or small-world")
      ->capture_default_str();
  bench->add_option("--nodes", ba.nodes, "Number of agents")->capture_default_str();
  bench->add_option("--degree", ba.degree, "Out-degree")->capture_default_str();
  bench->add_option("--seed", ba.seed, "Random seed")->capture_default_str();
  bench->add_option("--duration", ba.duration, "Simulated seconds (0 skips the simulation)")
      ->capture_default_str();
  bench->add_option("--rtol", ba.rtol, "Relative tolerance")->capture_default_str();
  bench->add_option("--atol", ba.atol, "Absolute tolerance")->capture_default_str();
  bench->add_option("--repetitions", ba.repetitions, "Runs per stage (the median is reported)")
      ->capture_default_str();
  bench->add_option("--method", ba.method, "ARKODE explicit table")->capture_default_str();
  bench->add_option("--controller", ba.controller,
                    "Step-size controller: pid, pi or i (default: ARKODE's)");
  bench->add_option("--error-bias", ba.error_bias, "ARKODE error bias, >= 1 (default: ARKODE's)");

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForAllHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    std::cerr << "perron: error: " << e.what() << " (see perron --help)\n";
    return kExitInput;
  }
  try {
    if (*simulate) return run_simulate(sim);
    if (*weights) return run_weights(wa);
    if (*centrality) return run_centrality(centrality_graph);
    if (*analyze) return run_analyze(an);
    if (*generate) return run_generate(ga);
    if (*bench) return run_bench(ba);
  } catch (const perron::InputError& e) {
    std::cerr << "perron: error: " << e.located() << "\n";
    return kExitInput;
  } catch (const std::exception& e) {
    std::cerr << "perron: error: " << e.what() << "\n";
    return kExitRuntime;
  }
  return kExitInput;
}
