// The kernels of the pipeline at n = 10^3 .. 10^6 agents, random family, out-degree 5: weight
// design (min_norm_weights, three loops' worth is 3x one call), perron_root, one closed-loop
// right-hand side (structured and general weighted path, 1 and 2 threads) and SCC.
// Bytes processed for the RHS are the compulsory bytes of one pass (see rhs_bytes), so that
// bytes_per_second can be quoted as a fraction of stream_bench's triad bandwidth.
#include <benchmark/benchmark.h>

#include <map>
#include <memory>
#include <random>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/connectivity.hpp"
#include "perron/generators.hpp"
#include "perron/perron_root.hpp"
#include "perron/weights.hpp"

namespace {

using namespace perron;

struct Fleet {
  Graph graph;
  std::vector<double> target;  // 1 / KP (capacities)
  double rho = 0.0;
  std::unique_ptr<ClosedLoopModel> model;  // built on first use
  std::vector<double> x, dx, work, refs;
};

Fleet& fleet(NodeIndex n) {
  static std::map<NodeIndex, std::unique_ptr<Fleet>> cache;
  auto& f = cache[n];
  if (!f) {
    f = std::make_unique<Fleet>();
    GeneratorOptions g;
    g.family = GraphFamily::kRandom;
    g.nodes = n;
    g.degree = 5;
    g.seed = 1;
    f->graph = generate_graph(g);
    f->target = generate_capacities(n, 1);
  }
  return *f;
}

double fleet_rho(Fleet& f) {
  if (f.rho == 0.0) f.rho = perron_root(f.graph).root;
  return f.rho;
}

ClosedLoopModel& fleet_model(Fleet& f) {
  if (!f.model) {
    const auto n = static_cast<std::size_t>(f.graph.num_nodes());
    const double rho = fleet_rho(f);
    std::mt19937_64 rng(7);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    std::vector<AgentParameters> agents(n);
    std::vector<double> kappa(n), inv_kq(n), inv_kp(n);
    for (std::size_t i = 0; i < n; ++i) {
      agents[i].inv_capacity = 1.0 / f.target[i];
      agents[i].droop_q = 0.05 / f.target[i];
      agents[i].kappa = 0.98 + 0.04 * u(rng);
      agents[i].pinning_gain = i % 1000 == 0 ? 1.0 : 0.0;
      kappa[i] = agents[i].kappa;
      inv_kq[i] = 1.0 / agents[i].droop_q;
      inv_kp[i] = f.target[i];
    }
    auto design = [&](std::vector<double> t) {
      WeightDesign d;
      d.weights.resize(static_cast<std::size_t>(f.graph.num_links()));
      min_norm_weights(f.graph, t, rho, d.weights);
      d.target = std::move(t);
      d.eigenvalue = rho;
      return d;
    };
    ControlGains gains{2.0, 2.0, 4.0, 10.0, 10.0, 1.0};
    f.model = std::make_unique<ClosedLoopModel>(assemble_closed_loop(
        f.graph, std::move(agents), gains, rho, design(kappa), design(inv_kq), design(inv_kp)));
    enable_structured_path(*f.model);
    f.x.resize(f.model->state_size());
    for (double& v : f.x) v = u(rng);
    f.dx.resize(f.x.size());
    f.work.resize(rhs_workspace_size(*f.model));
    f.refs = model_references(*f.model);
  }
  return *f.model;
}

// Compulsory bytes of one RHS pass (each array element read or written once, gathers counted
// at the bytes used; write-allocate not counted, as in STREAM).
//   structured: pass 1 reads x (32 B/agent), AgentParameters (40), message scales (24) and
//     writes the interleaved messages (32); pass 2 reads offsets (8), indices (4/link), one
//     32-byte message per link, row scales (24), AgentParameters (40), references (8), x (32)
//     and writes dx (32): 272 n + 36 m.
//   weighted: pass 1 x (32), AgentParameters (40), V and Ed written (16); pass 2 offsets (8),
//     indices (4/link), three weights (24/link), four gathered doubles (32/link),
//     AgentParameters (40), references (8), x (32), dx (32): 208 n + 60 m.
std::int64_t rhs_bytes(const ClosedLoopModel& m, bool structured) {
  const auto n = static_cast<std::int64_t>(m.num_agents());
  const auto l = static_cast<std::int64_t>(m.graph.num_links());
  return structured ? 272 * n + 36 * l : 208 * n + 60 * l;
}

void run_rhs(benchmark::State& state, bool structured) {
  Fleet& f = fleet(static_cast<NodeIndex>(state.range(0)));
  ClosedLoopModel& m = fleet_model(f);
  m.structured = structured;
  m.threads = static_cast<int>(state.range(1));
  for (auto _ : state) {
    closed_loop_rhs(m, f.refs, f.x, f.dx, f.work);
    benchmark::DoNotOptimize(f.dx.data());
    benchmark::ClobberMemory();
  }
  m.structured = true;
  m.threads = 0;
  state.SetItemsProcessed(state.iterations() * m.graph.num_links());
  state.SetBytesProcessed(state.iterations() * rhs_bytes(m, structured));
}

void BM_RhsStructured(benchmark::State& state) { run_rhs(state, true); }
void BM_RhsWeighted(benchmark::State& state) { run_rhs(state, false); }

void BM_MinNormWeights(benchmark::State& state) {
  Fleet& f = fleet(static_cast<NodeIndex>(state.range(0)));
  std::vector<double> w(static_cast<std::size_t>(f.graph.num_links()));
  for (auto _ : state) {
    min_norm_weights(f.graph, f.target, 1.0, w);
    benchmark::DoNotOptimize(w.data());
  }
  const auto n = static_cast<std::int64_t>(f.graph.num_nodes());
  const auto l = static_cast<std::int64_t>(f.graph.num_links());
  state.SetItemsProcessed(state.iterations() * l);
  // offsets + target (8/agent each), indices read twice (8/link), two gathers (16/link),
  // weights written (8/link).
  state.SetBytesProcessed(state.iterations() * (16 * n + 32 * l));
}

void BM_PerronRoot(benchmark::State& state) {
  Fleet& f = fleet(static_cast<NodeIndex>(state.range(0)));
  int iterations = 0;
  for (auto _ : state) {
    const PerronResult r = perron_root(f.graph);
    iterations = r.iterations;
    benchmark::DoNotOptimize(r.root);
  }
  state.counters["iterations"] = iterations;
  state.SetItemsProcessed(state.iterations() * f.graph.num_links());
}

void BM_StronglyConnectedComponents(benchmark::State& state) {
  Fleet& f = fleet(static_cast<NodeIndex>(state.range(0)));
  for (auto _ : state) {
    const StrongComponents c = strongly_connected_components(f.graph);
    benchmark::DoNotOptimize(c.count);
  }
  state.SetItemsProcessed(state.iterations() * f.graph.num_links());
}

void sizes(benchmark::internal::Benchmark* b) {
  for (long n : {1'000L, 10'000L, 100'000L, 1'000'000L}) b->Arg(n);
  b->Unit(benchmark::kMillisecond);
}
void sizes_threads(benchmark::internal::Benchmark* b) {
  for (long n : {1'000L, 10'000L, 100'000L, 1'000'000L})
    for (long t : {1L, 2L}) b->Args({n, t});
  b->ArgNames({"n", "threads"});
  b->Unit(benchmark::kMillisecond);
  b->UseRealTime();
}

BENCHMARK(BM_MinNormWeights)->Apply(sizes);
BENCHMARK(BM_PerronRoot)->Apply(sizes);
BENCHMARK(BM_RhsStructured)->Apply(sizes_threads);
BENCHMARK(BM_RhsWeighted)->Apply(sizes_threads);
BENCHMARK(BM_StronglyConnectedComponents)->Apply(sizes);

}  // namespace

BENCHMARK_MAIN();
