#pragma once
// Strong connectivity. Assumption 1 of the paper ("directed and connected") must be read as
// strongly connected: that is what makes Z irreducible, which every Perron-Frobenius argument
// uses. Implemented iteratively (no recursion), so it works at 10^6 nodes.
#include <string>
#include <vector>

#include "perron/graph.hpp"

namespace perron {

struct StrongComponents {
  std::vector<NodeIndex> component;  // component[i] in [0, count)
  NodeIndex count = 0;
  bool strongly_connected() const { return count == 1; }
};

StrongComponents strongly_connected_components(const Graph& graph);

// A human-readable one-line description: the number of components, the members of each
// (all of them for small graphs, a few per component and the count for large ones) and one
// concrete pair "agent X cannot reach agent Y".
std::string describe_components(const Graph& graph, const StrongComponents& components);

// Throws InputError("graph is not strongly connected: ...", file) unless strongly connected.
void require_strongly_connected(const Graph& graph, const std::string& file = {});

// The period of a strongly connected graph: the gcd of its cycle lengths, i.e. the number p of
// cyclic classes C_0..C_{p-1} with every link going from C_r to C_{r+1 mod p}. A single agent
// has no cycle (the gcd of an empty set); its period is defined as 1, the number of its cyclic
// classes, so that the period is always a valid modulus (but A = [0] is nilpotent, not
// primitive: primitive iff period 1 and n >= 2). Throws InputError on a graph without agents.
// On a graph that is not strongly connected the value is meaningless (0 when no cycle is met).
NodeIndex graph_period(const Graph& graph);

}  // namespace perron
