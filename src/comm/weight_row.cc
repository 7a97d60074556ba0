#include "perron/comm/weight_row.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <string>

#include "perron/error.hpp"

namespace perron::comm {
namespace {

// Works for const and mutable rows (const_iterator / iterator).
template <typename Entries>
auto lower(Entries& entries, NodeIndex sender) {
  return std::lower_bound(entries.begin(), entries.end(), sender,
                          [](const SenderWeight& w, NodeIndex j) { return w.sender < j; });
}

std::string row_name(NodeIndex receiver) {
  return "weight row of agent " + std::to_string(receiver);
}

}  // namespace

const SenderWeight* WeightRow::find(NodeIndex sender) const {
  const auto it = lower(entries, sender);
  return it != entries.end() && it->sender == sender ? &*it : nullptr;
}

bool WeightRow::erase(NodeIndex sender) {
  const auto it = lower(entries, sender);
  if (it == entries.end() || it->sender != sender) return false;
  entries.erase(it);
  return true;
}

void WeightRow::set(const SenderWeight& w) {
  const auto it = lower(entries, w.sender);
  if (it != entries.end() && it->sender == w.sender) {
    *it = w;
  } else {
    entries.insert(it, w);
  }
}

void WeightRow::validate() const {
  if (receiver < 0) throw InputError(row_name(receiver) + ": receiver must be >= 0");
  for (std::size_t k = 0; k < entries.size(); ++k) {
    const SenderWeight& w = entries[k];
    const std::string where = row_name(receiver) + ", entry " + std::to_string(k) + " (sender " +
                              std::to_string(w.sender) + "): ";
    if (w.sender < 0) throw InputError(where + "sender must be >= 0");
    if (w.sender == receiver) throw InputError(where + "an agent is not its own neighbour");
    if (k > 0 && entries[k - 1].sender >= w.sender) {
      throw InputError(where + "senders must be strictly ascending (previous " +
                       std::to_string(entries[k - 1].sender) + ")");
    }
    const double values[] = {w.voltage, w.reactive, w.power};
    const char* names[] = {"voltage", "reactive", "power"};
    for (int l = 0; l < 3; ++l) {
      if (!std::isfinite(values[l]) || values[l] < 0.0) {
        throw InputError(
            fmt::format("{}{} weight {} must be finite and >= 0", where, names[l], values[l]));
      }
    }
  }
}

std::vector<WeightRow> weight_rows(const Graph& graph, std::span<const double> scaled_voltage,
                                   std::span<const double> scaled_reactive,
                                   std::span<const double> scaled_power) {
  const auto m = static_cast<std::size_t>(graph.num_links());
  if (scaled_voltage.size() != m || scaled_reactive.size() != m || scaled_power.size() != m) {
    throw InputError("weight_rows: " + std::to_string(graph.num_links()) +
                     " links but weight arrays of sizes " + std::to_string(scaled_voltage.size()) +
                     ", " + std::to_string(scaled_reactive.size()) + ", " +
                     std::to_string(scaled_power.size()));
  }
  const NodeIndex n = graph.num_nodes();
  const auto offsets = graph.row_offsets();
  const auto nbrs = graph.in_neighbours();
  std::vector<WeightRow> rows(static_cast<std::size_t>(n));
  for (NodeIndex i = 0; i < n; ++i) {
    WeightRow& row = rows[static_cast<std::size_t>(i)];
    row.receiver = i;
    const auto b = static_cast<std::size_t>(offsets[static_cast<std::size_t>(i)]);
    const auto e = static_cast<std::size_t>(offsets[static_cast<std::size_t>(i) + 1]);
    row.entries.reserve(e - b);
    // The CSR lists in-neighbours in ascending order, so the row is sorted as it is built.
    for (std::size_t k = b; k < e; ++k) {
      row.entries.push_back({nbrs[k], scaled_voltage[k], scaled_reactive[k], scaled_power[k]});
    }
  }
  return rows;
}

}  // namespace perron::comm
