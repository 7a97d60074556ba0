#pragma once
// A labelled directed communication graph, stored sparse.
//
// Convention (the paper's): z_ij = 1 when agent i receives agent j's state, i.e. there is a link
// j -> i ("source j, target i"). The graph is stored as CSR over *in-neighbours*: row i lists
// the j with z_ij = 1 in ascending order. Every per-link array in the library (weights, for
// instance) is aligned with in_neighbours(): entry k belongs to the link in_neighbours()[k] -> i
// where row_offsets()[i] <= k < row_offsets()[i+1].
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "perron/types.hpp"

namespace perron {

struct Link {
  NodeIndex source;  // the sender j
  NodeIndex target;  // the receiver i (z_ij = 1)
};

// Where each link came from, so that validation errors can name FILE:LINE.
struct LinkOrigin {
  std::string file;
  std::vector<int> lines;  // lines[k] is the line of links[k]; may be empty
};

class Graph {
 public:
  Graph() = default;

  // Builds the graph. Throws InputError (with file and line from `origin` when given) on an empty
  // id list, duplicate ids, an index out of range, a self-loop or a duplicate link.
  static Graph from_links(std::vector<std::string> ids, std::span<const Link> links,
                          const LinkOrigin& origin = {});

  NodeIndex num_nodes() const { return static_cast<NodeIndex>(ids_.size()); }
  LinkIndex num_links() const { return static_cast<LinkIndex>(in_neighbours_.size()); }
  const std::vector<std::string>& ids() const { return ids_; }
  const std::string& id(NodeIndex i) const { return ids_[static_cast<std::size_t>(i)]; }
  std::optional<NodeIndex> find(std::string_view id) const;

  std::span<const LinkIndex> row_offsets() const { return row_offsets_; }      // size n + 1
  std::span<const NodeIndex> in_neighbours() const { return in_neighbours_; }  // size m
  std::span<const NodeIndex> in_neighbours(NodeIndex i) const {
    const auto b = row_offsets_[static_cast<std::size_t>(i)];
    const auto e = row_offsets_[static_cast<std::size_t>(i) + 1];
    return std::span<const NodeIndex>(in_neighbours_)
        .subspan(static_cast<std::size_t>(b), static_cast<std::size_t>(e - b));
  }
  // All links as (source, target), in CSR order (by target, then source).
  std::vector<Link> links() const;

 private:
  std::vector<std::string> ids_;
  std::unordered_map<std::string, NodeIndex> index_;
  std::vector<LinkIndex> row_offsets_{0};
  std::vector<NodeIndex> in_neighbours_;
};

// The transpose pattern: row j lists the i with z_ij = 1 (out-neighbours of j), plus for each
// entry the position of the same link in the graph's in_neighbours() array, so that per-link
// values can be read in transposed order.
struct TransposedPattern {
  std::vector<LinkIndex> row_offsets;     // size n + 1
  std::vector<NodeIndex> out_neighbours;  // size m
  std::vector<LinkIndex> link_position;   // size m, index into Graph::in_neighbours()
};
TransposedPattern transpose(const Graph& graph);

}  // namespace perron
