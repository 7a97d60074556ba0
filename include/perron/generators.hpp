#pragma once
// Seeded graph generators for studies and benchmarks. Same options (and seed) give the same
// graph, and hence the same bytes when written. Every family is strongly connected.
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "perron/graph.hpp"

namespace perron {

enum class GraphFamily {
  kRandom,      // random Hamiltonian-cycle backbone + random links, out-degree `degree`
  kRing,        // directed ring (imprimitive, period n)
  kFeeder,      // bidirectional feeder-like tree plus a few chords
                // (n/20 + 1 one-way chords; the tree is bipartite, so a small feeder can have
                // period 2 when no chord closes an odd cycle, chance ~2^-(n/20 + 1))
  kSmallWorld,  // directed Watts-Strogatz: ring lattice with `degree` successors, rewired
};

struct GeneratorOptions {
  GraphFamily family = GraphFamily::kRandom;
  NodeIndex nodes = 100;
  int degree = 3;  // out-degree (random, small-world); ignored by ring and feeder
  std::uint64_t seed = 1;
  double rewiring = 0.1;  // small-world rewiring probability
  // Throws InputError naming the violated constraint (nodes >= 2, 1 <= degree < nodes, ...).
  void validate() const;
};

// "random", "ring", "feeder", "small-world"; throws InputError listing them otherwise.
GraphFamily parse_family(std::string_view name);
std::string_view family_name(GraphFamily family);

// Node ids are "0".."n-1" (as strings).
Graph generate_graph(const GeneratorOptions& options);

// Per-agent capacities for generated fleets: seeded, positive, in [0.5, 2] (p.u.). Used for the
// targets (v = 1/K) and for generated scenarios. Uniform: 0.5 + 1.5 u with u in [0, 1) from 53
// bits (the CLI inverts this map); the first k values do not depend on `nodes` beyond k.
std::vector<double> generate_capacities(NodeIndex nodes, std::uint64_t seed);

}  // namespace perron
