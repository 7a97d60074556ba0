#include "perron/graph.hpp"

#include <algorithm>
#include <cassert>
#include <string>

#include "perron/error.hpp"

namespace perron {

namespace {
int origin_line(const LinkOrigin& origin, std::size_t k) {
  return k < origin.lines.size() ? origin.lines[k] : 0;
}
}  // namespace

Graph Graph::from_links(std::vector<std::string> ids, std::span<const Link> links,
                        const LinkOrigin& origin) {
  if (ids.empty()) throw InputError("graph has no agents", origin.file);
  Graph g;
  g.index_.reserve(ids.size());
  for (std::size_t i = 0; i < ids.size(); ++i) {
    if (ids[i].empty())
      throw InputError("agent " + std::to_string(i) + " has an empty id", origin.file);
    if (!g.index_.emplace(ids[i], static_cast<NodeIndex>(i)).second) {
      throw InputError("duplicate agent id '" + ids[i] + "'", origin.file);
    }
  }
  const auto n = static_cast<NodeIndex>(ids.size());
  g.ids_ = std::move(ids);

  // Counting sort by target gives CSR rows; then sort each row by source and look for repeats.
  std::vector<LinkIndex> offsets(static_cast<std::size_t>(n) + 1, 0);
  constexpr std::size_t kNone = static_cast<std::size_t>(-1);
  std::size_t first_self_loop = kNone;
  for (std::size_t k = 0; k < links.size(); ++k) {
    const Link& l = links[k];
    if (l.source < 0 || l.source >= n || l.target < 0 || l.target >= n) {
      throw InputError("link " + std::to_string(k) + " refers to an agent index out of range [0, " +
                           std::to_string(n) + ")",
                       origin.file, origin_line(origin, k));
    }
    // Remember the first self-loop rather than throwing: a duplicate link earlier in the input
    // is the first problem and must be the one reported.
    if (l.source == l.target && first_self_loop == kNone) first_self_loop = k;
    ++offsets[static_cast<std::size_t>(l.target) + 1];
  }
  for (std::size_t i = 0; i < static_cast<std::size_t>(n); ++i) offsets[i + 1] += offsets[i];
  // Fast path: scatter the 4-byte sources into their rows, sort each row, and look for repeats.
  // Only when the input has a problem is the slower pass below run, which keeps each link's
  // number beside its source so that the earliest problem can be named with its line.
  {
    std::vector<LinkIndex> fill(offsets.begin(), offsets.end() - 1);
    g.in_neighbours_.resize(links.size());
    for (const Link& l : links) {
      g.in_neighbours_[static_cast<std::size_t>(fill[static_cast<std::size_t>(l.target)]++)] =
          l.source;
    }
  }
  bool repeated = false;
  for (NodeIndex i = 0; i < n; ++i) {
    auto b = g.in_neighbours_.begin() + offsets[static_cast<std::size_t>(i)];
    auto e = g.in_neighbours_.begin() + offsets[static_cast<std::size_t>(i) + 1];
    std::sort(b, e);
    repeated = repeated || std::adjacent_find(b, e) != e;
  }
  if (first_self_loop == kNone && !repeated) {
    g.row_offsets_ = std::move(offsets);
    return g;
  }
  std::vector<LinkIndex> fill(offsets.begin(), offsets.end() - 1);
  std::vector<std::pair<NodeIndex, std::size_t>> entries(links.size());
  for (std::size_t k = 0; k < links.size(); ++k) {
    entries[static_cast<std::size_t>(fill[static_cast<std::size_t>(links[k].target)]++)] = {
        links[k].source, k};
  }
  std::size_t first_duplicate = kNone;
  std::size_t duplicate_of = 0;
  NodeIndex duplicate_target = 0;
  for (NodeIndex i = 0; i < n; ++i) {
    auto b = entries.begin() + offsets[static_cast<std::size_t>(i)];
    auto e = entries.begin() + offsets[static_cast<std::size_t>(i) + 1];
    std::sort(b, e);
    for (auto it = b; it != e; ++it) {
      // Within equal sources the entries are sorted by link number, so it->second is the
      // repeat; keep the earliest repeat over all rows.
      if (it != b && it->first == (it - 1)->first && it->second < first_duplicate) {
        first_duplicate = it->second;
        duplicate_of = (it - 1)->second;
        duplicate_target = i;
      }
    }
  }
  if (first_self_loop != kNone && first_self_loop < first_duplicate) {
    const Link& l = links[first_self_loop];
    throw InputError("self-loop on agent '" + g.ids_[static_cast<std::size_t>(l.source)] +
                         "' (an agent does not receive its own state over a link)",
                     origin.file, origin_line(origin, first_self_loop));
  }
  assert(first_duplicate != kNone);
  const int earlier = origin_line(origin, duplicate_of);
  throw InputError(
      "duplicate link " + g.ids_[static_cast<std::size_t>(links[first_duplicate].source)] + " -> " +
          g.ids_[static_cast<std::size_t>(duplicate_target)] +
          (earlier > 0 ? " (first given on line " + std::to_string(earlier) + ")" : std::string()),
      origin.file, origin_line(origin, first_duplicate));
}

std::optional<NodeIndex> Graph::find(std::string_view id) const {
  auto it = index_.find(std::string(id));
  if (it == index_.end()) return std::nullopt;
  return it->second;
}

std::vector<Link> Graph::links() const {
  std::vector<Link> out;
  out.reserve(in_neighbours_.size());
  for (NodeIndex i = 0; i < num_nodes(); ++i) {
    for (NodeIndex j : in_neighbours(i)) out.push_back({j, i});
  }
  return out;
}

TransposedPattern transpose(const Graph& graph) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  TransposedPattern t;
  t.row_offsets.assign(n + 1, 0);
  const auto nbrs = graph.in_neighbours();
  for (NodeIndex j : nbrs) ++t.row_offsets[static_cast<std::size_t>(j) + 1];
  for (std::size_t j = 0; j < n; ++j) t.row_offsets[j + 1] += t.row_offsets[j];
  std::vector<LinkIndex> fill(t.row_offsets.begin(), t.row_offsets.end() - 1);
  t.out_neighbours.resize(nbrs.size());
  t.link_position.resize(nbrs.size());
  const auto offsets = graph.row_offsets();
  for (std::size_t i = 0; i < n; ++i) {
    for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) {
      const auto j = static_cast<std::size_t>(nbrs[static_cast<std::size_t>(k)]);
      const auto pos = static_cast<std::size_t>(fill[j]++);
      t.out_neighbours[pos] = static_cast<NodeIndex>(i);
      t.link_position[pos] = k;
    }
  }
  return t;
}

}  // namespace perron
