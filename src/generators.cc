#include "perron/generators.hpp"

#include <fmt/format.h>

#include <charconv>
#include <cmath>
#include <random>
#include <string>
#include <unordered_set>
#include <utility>
#include <vector>

#include "perron/error.hpp"

namespace perron {

namespace {

// std::mt19937_64's output sequence is fixed by the standard, but the distributions in <random>
// are not: libstdc++ and libc++ map the same engine output to different integers. The mappings
// below are ours, so a seed gives the same graph (and the same bytes) with every toolchain.
using Engine = std::mt19937_64;

// Uniform integer in [0, range), range >= 1. Rejects the lowest 2^64 mod range outputs so that
// every residue is hit by exactly floor(2^64 / range) engine values (no modulo bias).
std::uint64_t uniform_below(Engine& rng, std::uint64_t range) {
  const std::uint64_t reject_below = (0 - range) % range;  // == 2^64 mod range
  std::uint64_t x;
  do {
    x = rng();
  } while (x < reject_below);
  return x % range;
}

NodeIndex uniform_node(Engine& rng, NodeIndex n) {
  return static_cast<NodeIndex>(uniform_below(rng, static_cast<std::uint64_t>(n)));
}

// Uniform double in [0, 1) from the top 53 bits: exact in IEEE arithmetic, hence portable.
double uniform_unit(Engine& rng) { return static_cast<double>(rng() >> 11) * 0x1.0p-53; }

// Nodes whose out-degree is at least a quarter of n pick their targets from an explicit list of
// candidates (O(n) per node, which is O(degree) there). Below that, rejection sampling against
// a marker array needs fewer than 4/3 draws per target on average and O(1) work per draw.
bool dense(NodeIndex n, int degree) { return 4 * static_cast<std::int64_t>(degree) >= n; }

std::string format_double(double x) { return fmt::format("{}", x); }

std::vector<std::string> numbered_ids(NodeIndex n) {
  std::vector<std::string> ids(static_cast<std::size_t>(n));
  for (NodeIndex i = 0; i < n; ++i) ids[static_cast<std::size_t>(i)] = std::to_string(i);
  return ids;
}

std::vector<Link> ring_links(NodeIndex n) {
  std::vector<Link> links(static_cast<std::size_t>(n));
  for (NodeIndex i = 0; i < n; ++i) links[static_cast<std::size_t>(i)] = {i, (i + 1) % n};
  return links;
}

// A Hamiltonian cycle through a random permutation guarantees strong connectivity; the extra
// random out-links make the graph an expander-like, in practice primitive, graph.
std::vector<Link> random_links(NodeIndex n, int degree, Engine& rng) {
  const auto nu = static_cast<std::size_t>(n);
  std::vector<NodeIndex> order(nu);
  for (NodeIndex i = 0; i < n; ++i) order[static_cast<std::size_t>(i)] = i;
  for (std::size_t k = nu - 1; k > 0; --k) {  // Fisher-Yates
    std::swap(order[k], order[static_cast<std::size_t>(uniform_below(rng, k + 1))]);
  }
  std::vector<NodeIndex> successor(nu);
  for (std::size_t k = 0; k < nu; ++k) {
    successor[static_cast<std::size_t>(order[k])] = order[(k + 1) % nu];
  }

  std::vector<Link> links;
  links.reserve(nu * static_cast<std::size_t>(degree));
  if (dense(n, degree)) {
    std::vector<NodeIndex> candidates;
    candidates.reserve(nu);
    for (NodeIndex i = 0; i < n; ++i) {
      const NodeIndex next = successor[static_cast<std::size_t>(i)];
      links.push_back({i, next});
      candidates.clear();
      for (NodeIndex t = 0; t < n; ++t) {
        if (t != i && t != next) candidates.push_back(t);
      }
      // Partial Fisher-Yates: the first degree - 1 slots become a uniform sample.
      for (std::size_t k = 0; k + 1 < static_cast<std::size_t>(degree); ++k) {
        const std::size_t r = k + uniform_below(rng, candidates.size() - k);
        std::swap(candidates[k], candidates[r]);
        links.push_back({i, candidates[k]});
      }
    }
  } else {
    // chosen_by[t] == i: t is i itself or already an out-neighbour of i. Never needs clearing,
    // because each node only ever tests for its own index.
    std::vector<NodeIndex> chosen_by(nu, -1);
    for (NodeIndex i = 0; i < n; ++i) {
      const NodeIndex next = successor[static_cast<std::size_t>(i)];
      links.push_back({i, next});
      chosen_by[static_cast<std::size_t>(i)] = i;
      chosen_by[static_cast<std::size_t>(next)] = i;
      for (int have = 1; have < degree;) {
        const NodeIndex t = uniform_node(rng, n);
        if (chosen_by[static_cast<std::size_t>(t)] == i) continue;
        chosen_by[static_cast<std::size_t>(t)] = i;
        links.push_back({i, t});
        ++have;
      }
    }
  }
  return links;
}

// Radial distribution feeders are long and thin: each new bus hangs off one of the few most
// recent ones, so the depth grows linearly in n (about 2n / (window + 1)) instead of the log n
// of a uniform random recursive tree. Chords stand in for meshed ties and normally-open points,
// and (with a tree path back of even length) create odd cycles, making the graph primitive.
constexpr NodeIndex kFeederWindow = 8;

std::vector<Link> feeder_links(NodeIndex n, Engine& rng) {
  const auto nu = static_cast<std::size_t>(n);
  std::vector<NodeIndex> parent(nu, -1);
  std::vector<Link> links;
  const std::size_t possible_chords = (nu - 1) * (nu - 2);  // ordered pairs not in the tree
  const std::size_t chords = std::min(nu / 20 + 1, possible_chords);
  links.reserve(2 * (nu - 1) + chords);
  for (NodeIndex k = 1; k < n; ++k) {
    const NodeIndex lo = k > kFeederWindow ? k - kFeederWindow : 0;
    const NodeIndex p = lo + uniform_node(rng, k - lo);
    parent[static_cast<std::size_t>(k)] = p;
    links.push_back({p, k});
    links.push_back({k, p});
  }
  // One set for all chords (about n/20 entries), used only for membership, so its iteration
  // order cannot leak into the output.
  std::unordered_set<std::uint64_t> chord_set;
  chord_set.reserve(chords);
  const auto key = [nu](NodeIndex s, NodeIndex t) {
    return static_cast<std::uint64_t>(s) * nu + static_cast<std::uint64_t>(t);
  };
  while (chord_set.size() < chords) {
    const NodeIndex s = uniform_node(rng, n);
    const NodeIndex t = uniform_node(rng, n);
    if (s == t || parent[static_cast<std::size_t>(s)] == t ||
        parent[static_cast<std::size_t>(t)] == s) {
      continue;  // self-loop or already a tree link
    }
    // Rejecting the reverse of an existing chord keeps every chord one-way, so the
    // bidirectional links are exactly the tree.
    if (chord_set.count(key(t, s)) != 0) continue;
    if (!chord_set.insert(key(s, t)).second) continue;
    links.push_back({s, t});
  }
  return links;
}

// Directed Watts-Strogatz. Slot 0 of each node (i -> i+1) is never rewired: that ring keeps the
// graph strongly connected whatever the rewiring probability.
std::vector<Link> small_world_links(NodeIndex n, int degree, double rewiring, Engine& rng) {
  const auto nu = static_cast<std::size_t>(n);
  const auto d = static_cast<std::size_t>(degree);
  std::vector<Link> links(nu * d);
  for (NodeIndex i = 0; i < n; ++i) {
    for (int s = 1; s <= degree; ++s) {
      links[static_cast<std::size_t>(i) * d + static_cast<std::size_t>(s - 1)] = {i, (i + s) % n};
    }
  }
  // With degree == n - 1 every other node is already a target: nothing to rewire to.
  if (rewiring <= 0.0 || degree == 1 || degree == n - 1) return links;

  if (dense(n, degree)) {
    // free_targets holds the nodes that are neither i nor a current target of i. Rewiring swaps
    // the chosen free node with the released old target, keeping the list exact in O(1).
    std::vector<NodeIndex> free_targets;
    free_targets.reserve(nu);
    for (NodeIndex i = 0; i < n; ++i) {
      free_targets.clear();
      for (NodeIndex t = degree + 1; t < n; ++t) free_targets.push_back((i + t) % n);
      for (std::size_t s = 1; s < d; ++s) {
        if (uniform_unit(rng) >= rewiring) continue;
        const std::size_t r = uniform_below(rng, free_targets.size());
        Link& link = links[static_cast<std::size_t>(i) * d + s];
        std::swap(link.target, free_targets[r]);
      }
    }
  } else {
    // target_of[t] == i: t is i itself or currently a target of i (see random_links).
    std::vector<NodeIndex> target_of(nu, -1);
    for (NodeIndex i = 0; i < n; ++i) {
      target_of[static_cast<std::size_t>(i)] = i;
      for (int s = 1; s <= degree; ++s) target_of[static_cast<std::size_t>((i + s) % n)] = i;
      for (std::size_t s = 1; s < d; ++s) {
        if (uniform_unit(rng) >= rewiring) continue;
        NodeIndex t;
        do {
          t = uniform_node(rng, n);
        } while (target_of[static_cast<std::size_t>(t)] == i);
        Link& link = links[static_cast<std::size_t>(i) * d + s];
        // The old target becomes available again, as in the original model.
        target_of[static_cast<std::size_t>(link.target)] = -1;
        target_of[static_cast<std::size_t>(t)] = i;
        link.target = t;
      }
    }
  }
  return links;
}

}  // namespace

void GeneratorOptions::validate() const {
  if (nodes < 2) {
    throw InputError("graph generator: nodes must be at least 2 (got " + std::to_string(nodes) +
                     ")");
  }
  // Ring and feeder ignore the degree, so their (possibly default) degree is not checked: a
  // 2-node ring must not fail because the default degree is 3.
  if (family == GraphFamily::kRandom || family == GraphFamily::kSmallWorld) {
    if (degree < 1 || degree > nodes - 1) {
      throw InputError("graph generator: degree must be in [1, nodes - 1] = [1, " +
                       std::to_string(nodes - 1) + "] for " + std::string(family_name(family)) +
                       " graphs with " + std::to_string(nodes) + " nodes (got " +
                       std::to_string(degree) + ")");
    }
  }
  // Checked for every family: unlike the degree, a probability outside [0, 1] (or NaN) is
  // meaningless whatever the family, and the default is always valid.
  if (!(rewiring >= 0.0 && rewiring <= 1.0)) {
    throw InputError("graph generator: rewiring probability must be in [0, 1] (got " +
                     format_double(rewiring) + ")");
  }
}

GraphFamily parse_family(std::string_view name) {
  if (name == "random") return GraphFamily::kRandom;
  if (name == "ring") return GraphFamily::kRing;
  if (name == "feeder") return GraphFamily::kFeeder;
  if (name == "small-world") return GraphFamily::kSmallWorld;
  throw InputError("unknown graph family '" + std::string(name) +
                   "' (expected random, ring, feeder or small-world)");
}

std::string_view family_name(GraphFamily family) {
  switch (family) {
    case GraphFamily::kRandom:
      return "random";
    case GraphFamily::kRing:
      return "ring";
    case GraphFamily::kFeeder:
      return "feeder";
    case GraphFamily::kSmallWorld:
      return "small-world";
  }
  return "unknown";
}

Graph generate_graph(const GeneratorOptions& options) {
  options.validate();
  Engine rng(options.seed);
  std::vector<Link> links;
  switch (options.family) {
    case GraphFamily::kRandom:
      links = random_links(options.nodes, options.degree, rng);
      break;
    case GraphFamily::kRing:
      links = ring_links(options.nodes);
      break;
    case GraphFamily::kFeeder:
      links = feeder_links(options.nodes, rng);
      break;
    case GraphFamily::kSmallWorld:
      links = small_world_links(options.nodes, options.degree, options.rewiring, rng);
      break;
  }
  return Graph::from_links(numbered_ids(options.nodes), links);
}

std::vector<double> generate_capacities(NodeIndex nodes, std::uint64_t seed) {
  if (nodes < 0) {
    throw InputError("capacity generator: nodes must be non-negative (got " +
                     std::to_string(nodes) + ")");
  }
  // A different stream from generate_graph's for the same seed, so that capacities are not
  // correlated with the graph's structure (e.g. the random family's permutation).
  Engine rng(seed ^ 0x9e3779b97f4a7c15ULL);
  std::vector<double> capacity(static_cast<std::size_t>(nodes));
  // Uniform in [0.5, 2): the CLI inverts this affine map to reuse draws as uniforms.
  for (double& c : capacity) c = 0.5 + 1.5 * uniform_unit(rng);
  return capacity;
}

}  // namespace perron
