#include "perron/pipeline_bench.hpp"

#include <fmt/core.h>
#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <random>
#include <utility>
#include <vector>
#ifdef _OPENMP
#include <omp.h>
#endif

#include "perron/closed_loop.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/generators.hpp"
#include "perron/perron_root.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"
#include "perron/weights.hpp"

namespace perron {

namespace {

using Clock = std::chrono::steady_clock;

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t h = v.size() / 2;
  return v.size() % 2 == 1 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

// Runs f `repetitions` times and returns the median wall time in seconds.
template <class F>
double timed(int repetitions, F&& f) {
  std::vector<double> times;
  for (int r = 0; r < repetitions; ++r) {
    const auto t0 = Clock::now();
    f();
    times.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
  }
  return median(std::move(times));
}

// Uniform in [0, 1) from the top 53 bits (portable, unlike std::uniform_real_distribution).
double unit(std::mt19937_64& rng) { return static_cast<double>(rng() >> 11) * 0x1.0p-53; }

}  // namespace

void PipelineBenchOptions::validate() const {
  GeneratorOptions g;
  g.family = parse_family(family);
  g.nodes = nodes;
  g.degree = degree;
  g.seed = seed;
  g.validate();
  if (nodes > kMaxNodes)
    throw InputError(fmt::format("bench: nodes must be <= {}, got {}", kMaxNodes, nodes));
  if (static_cast<double>(nodes) * degree > kMaxLinks)
    throw InputError(fmt::format("bench: nodes * degree must be <= {:g}, got {} * {}", kMaxLinks,
                                 nodes, degree));
  if (!std::isfinite(duration) || duration < 0.0 || duration > kMaxDuration) {
    throw InputError(
        fmt::format("bench: duration must be in [0, {:g}] s, got {}", kMaxDuration, duration));
  }
  if (repetitions < 1 || repetitions > kMaxRepetitions) {
    throw InputError(
        fmt::format("bench: repetitions must be in [1, {}], got {}", kMaxRepetitions, repetitions));
  }
  if (!(rtol >= kMinRtol))
    throw InputError(fmt::format("bench: rtol must be >= {:g}, got {}", kMinRtol, rtol));
  if (error_bias && !(*error_bias <= kMaxErrorBias))
    throw InputError(
        fmt::format("bench: error_bias must be <= {:g}, got {}", kMaxErrorBias, *error_bias));
  SolverOptions s;
  s.rtol = rtol;
  s.atol = atol;
  s.method = method;
  s.controller = controller;
  s.error_bias = error_bias;
  s.validate();
}

PipelineBenchReport run_pipeline_bench(const PipelineBenchOptions& options) {
  options.validate();
  PipelineBenchReport report;
  const int reps = options.repetitions;
#ifdef _OPENMP
  report.threads = omp_get_max_threads();
#endif

  GeneratorOptions gen;
  gen.family = parse_family(options.family);
  gen.nodes = options.nodes;
  gen.degree = options.degree;
  gen.seed = options.seed;
  Graph graph;
  std::vector<double> capacity;
  report.generate_s = timed(reps, [&] {
    graph = generate_graph(gen);
    capacity = generate_capacities(options.nodes, options.seed);
  });
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  report.nodes = graph.num_nodes();
  report.links = graph.num_links();

  StrongComponents scc;
  report.scc_s = timed(reps, [&] { scc = strongly_connected_components(graph); });
  if (!scc.strongly_connected()) {
    throw RunFailure("bench: the generated graph is not strongly connected");
  }

  PerronResult rho;
  // The target: a certified relative Collatz-Wielandt gap of 1e-10.
  PerronOptions perron_options;
  perron_options.tolerance = 1e-10;
  perron_options.check_strong_connectivity = false;  // established (and timed) by the scc stage
  report.perron_root_s = timed(reps, [&] { rho = perron_root(graph, {}, perron_options); });
  if (!rho.converged) {
    throw RunFailure(fmt::format(
        "bench: the Perron root did not reach the certified relative gap 1e-10 (gap {})",
        rho.relative_gap()));
  }

  // Fleet parameters, as in bench/peers/simulate_scipy.py: KQ = KP = 1/capacity (the
  // generated targets v), kappa = 1, Vr = 1, one leader (agent 0, b = 1).
  std::mt19937_64 rng(options.seed ^ 0x5bd1e9955bd1e995ULL);
  std::vector<AgentParameters> agents(n);
  for (std::size_t i = 0; i < n; ++i) {
    auto& a = agents[i];
    a.inv_capacity = 1.0 / capacity[i];
    a.droop_q = 1.0 / capacity[i];
    a.kappa = 1.0;
    a.pinning_gain = i == 0 ? 1.0 : 0.0;
    a.reference = 1.0;
  }
  std::vector<double> kappa(n), inv_kq(n), inv_kp(n);
  for (std::size_t i = 0; i < n; ++i) {
    kappa[i] = agents[i].kappa;
    inv_kq[i] = 1.0 / agents[i].droop_q;
    inv_kp[i] = 1.0 / agents[i].inv_capacity;
  }
  const auto m = static_cast<std::size_t>(graph.num_links());
  std::vector<double> wv(m), wq(m), wp(m);
  report.design_weights_s = timed(reps, [&] {
    min_norm_weights(graph, kappa, rho.root, wv);
    min_norm_weights(graph, inv_kq, rho.root, wq);
    min_norm_weights(graph, inv_kp, rho.root, wp);
  });

  if (options.duration > 0.0) {
    const ControlGains gains = fleet_gains();  // the paper's gains, as generated fleets use
    auto design = [&](std::vector<double> target, std::vector<double> weights) {
      WeightDesign d;
      d.target = std::move(target);
      d.eigenvalue = rho.root;
      d.weights = std::move(weights);
      return d;
    };
    ClosedLoopModel model = assemble_closed_loop(std::move(graph), std::move(agents), gains,
                                                 rho.root, design(std::move(kappa), std::move(wv)),
                                                 design(std::move(inv_kq), std::move(wq)),
                                                 design(std::move(inv_kp), std::move(wp)));
    if (!enable_structured_path(model)) {
      throw RunFailure("bench: the closed-form weights were not recognised as structured");
    }
    // Seeded, unequal initial state (the peer's distributions): V ~ 1 + U(-0.05, 0.05),
    // Q ~ U(-0.1, 0.1), Vn = V + KQ Q, E ~ U(0.2, 0.9), P ~ U(-0.1, 0.1).
    std::vector<double> x0(model.state_size());
    const StateView state(x0, n);
    for (std::size_t i = 0; i < n; ++i) {
      const double v = 1.0 + 0.1 * (unit(rng) - 0.5);
      const double q = 0.2 * (unit(rng) - 0.5);
      const double e = 0.2 + 0.7 * unit(rng);
      const double p = 0.2 * (unit(rng) - 0.5);
      state.set_agent(i, {AbstractPlant::voltage_setpoint(model.agents[i].droop_q, v, q), q, e, p});
    }
    SimulationOptions sim;
    sim.duration = options.duration;
    sim.output_interval = options.duration;  // objectives at the start and the end only
    sim.record_none = true;
    sim.solver.rtol = options.rtol;
    sim.solver.atol = options.atol;
    sim.solver.method = options.method;
    sim.solver.controller = options.controller;
    sim.solver.error_bias = options.error_bias;
    SimulationResult result;
    report.simulate_s = timed(reps, [&] { result = simulate(model, x0, sim); });
    if (!result.completed) {
      throw RunFailure("bench: simulation stopped: " + result.failure);
    }
    report.simulated_time_s = result.end_time;
    report.steps = result.steps;
    report.rhs_evaluations = result.rhs_evaluations;
  }

  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  report.peak_rss_bytes = static_cast<std::int64_t>(usage.ru_maxrss) * 1024;
  return report;
}

std::string pipeline_bench_json(const PipelineBenchReport& r) {
  nlohmann::ordered_json j;
  j["nodes"] = r.nodes;
  j["links"] = r.links;
  j["threads"] = r.threads;
  j["generate_s"] = r.generate_s;
  j["scc_s"] = r.scc_s;
  j["perron_root_s"] = r.perron_root_s;
  j["design_weights_s"] = r.design_weights_s;
  j["simulate_s"] = r.simulate_s;
  j["simulated_time_s"] = r.simulated_time_s;
  j["rhs_evaluations"] = r.rhs_evaluations;
  j["steps"] = r.steps;
  j["peak_rss_bytes"] = r.peak_rss_bytes;
  return j.dump();
}

}  // namespace perron
