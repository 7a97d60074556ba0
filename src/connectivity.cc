#include "perron/connectivity.hpp"

#include <algorithm>
#include <deque>
#include <numeric>
#include <string>

#include "perron/error.hpp"

namespace perron {

// Iterative Tarjan on the in-neighbour CSR. Following in-neighbours walks the links backwards;
// strongly connected components of the reversed graph are those of the graph itself.
StrongComponents strongly_connected_components(const Graph& graph) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  constexpr NodeIndex kUnvisited = -1;
  std::vector<NodeIndex> index(n, kUnvisited), low(n, 0);
  std::vector<char> on_stack(n, 0);
  std::vector<NodeIndex> stack;
  // Explicit call stack: (node, next neighbour position).
  std::vector<std::pair<NodeIndex, LinkIndex>> call;
  StrongComponents result;
  result.component.assign(n, -1);
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  NodeIndex counter = 0;
  for (std::size_t root = 0; root < n; ++root) {
    if (index[root] != kUnvisited) continue;
    call.emplace_back(static_cast<NodeIndex>(root), offsets[root]);
    index[root] = low[root] = counter++;
    stack.push_back(static_cast<NodeIndex>(root));
    on_stack[root] = 1;
    while (!call.empty()) {
      auto& [v, pos] = call.back();
      const auto vu = static_cast<std::size_t>(v);
      if (pos < offsets[vu + 1]) {
        const auto w = static_cast<std::size_t>(nbrs[static_cast<std::size_t>(pos++)]);
        if (index[w] == kUnvisited) {
          index[w] = low[w] = counter++;
          stack.push_back(static_cast<NodeIndex>(w));
          on_stack[w] = 1;
          call.emplace_back(static_cast<NodeIndex>(w), offsets[w]);
        } else if (on_stack[w]) {
          low[vu] = std::min(low[vu], index[w]);
        }
        continue;
      }
      if (low[vu] == index[vu]) {
        NodeIndex w;
        do {
          w = stack.back();
          stack.pop_back();
          on_stack[static_cast<std::size_t>(w)] = 0;
          result.component[static_cast<std::size_t>(w)] = result.count;
        } while (w != v);
        ++result.count;
      }
      const NodeIndex finished = v;
      call.pop_back();
      if (!call.empty()) {
        const auto parent = static_cast<std::size_t>(call.back().first);
        low[parent] = std::min(low[parent], low[static_cast<std::size_t>(finished)]);
      }
    }
  }
  return result;
}

std::string describe_components(const Graph& graph, const StrongComponents& components) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  const auto count = static_cast<std::size_t>(components.count);
  std::vector<std::vector<NodeIndex>> members(count);
  for (std::size_t i = 0; i < n; ++i) {
    members[static_cast<std::size_t>(components.component[i])].push_back(static_cast<NodeIndex>(i));
  }
  constexpr std::size_t kMaxListedComponents = 8;
  constexpr std::size_t kMaxListedMembers = 5;
  std::string out = std::to_string(count) + " strongly connected components:";
  for (std::size_t c = 0; c < std::min(count, kMaxListedComponents); ++c) {
    out += " {";
    const auto& m = members[c];
    const bool all = n <= 20 || m.size() <= kMaxListedMembers;
    for (std::size_t k = 0; k < (all ? m.size() : kMaxListedMembers); ++k) {
      if (k) out += ",";
      out += graph.id(m[k]);
    }
    if (!all) out += ",... (" + std::to_string(m.size()) + " agents)";
    out += "}";
  }
  if (count > kMaxListedComponents)
    out += " ... (" + std::to_string(count - kMaxListedComponents) + " more)";
  if (count > 1) {
    // A component that no link leaves (a sink of the condensation) cannot reach any agent
    // outside it. A link j -> i leaves component(j) when component(i) differs.
    std::vector<char> has_exit(count, 0);
    const auto offsets = graph.row_offsets();
    const auto nbrs = graph.in_neighbours();
    for (std::size_t i = 0; i < n; ++i) {
      for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) {
        const auto j = static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)]);
        if (components.component[j] != components.component[i]) {
          has_exit[static_cast<std::size_t>(components.component[j])] = 1;
        }
      }
    }
    const auto sink =
        static_cast<std::size_t>(std::find(has_exit.begin(), has_exit.end(), 0) - has_exit.begin());
    const NodeIndex from = members[sink].front();
    const NodeIndex to = members[sink == 0 ? 1 : 0].front();
    out += "; agent " + graph.id(from) + " cannot reach agent " + graph.id(to);
  }
  return out;
}

void require_strongly_connected(const Graph& graph, const std::string& file) {
  const StrongComponents c = strongly_connected_components(graph);
  if (!c.strongly_connected()) {
    throw InputError("graph is not strongly connected: " + describe_components(graph, c), file);
  }
}

// For a strongly connected graph, the period is gcd over all links j -> i of
// (depth(j) + 1 - depth(i)) for BFS depths from any root. BFS here runs on the reversed
// graph (in-neighbours), which has the same cycles and hence the same period.
NodeIndex graph_period(const Graph& graph) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (n == 0) throw InputError("graph has no agents");
  if (n == 1) return 1;  // no cycle: one cyclic class by definition (see the header)
  std::vector<NodeIndex> depth(n, -1);
  std::deque<NodeIndex> queue{0};
  depth[0] = 0;
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  NodeIndex period = 0;
  while (!queue.empty()) {
    const auto v = static_cast<std::size_t>(queue.front());
    queue.pop_front();
    for (LinkIndex k = offsets[v]; k < offsets[v + 1]; ++k) {
      const auto w = static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)]);
      if (depth[w] < 0) {
        depth[w] = depth[v] + 1;
        queue.push_back(static_cast<NodeIndex>(w));
      } else {
        period = std::gcd(period, std::abs(depth[v] + 1 - depth[w]));
      }
    }
  }
  return period;
}

}  // namespace perron
