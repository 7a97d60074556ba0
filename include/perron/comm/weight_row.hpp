#pragma once
// Weights keyed by sender: one receiver's row of the three designed weight matrices, held as
// (sender, w/l per loop) pairs instead of positions in the CSR arrays of closed_loop.hpp.
//
// What goes here: the row a receiver multiplies its received messages by, and nothing that
// needs the simulator. A link that vanishes is one entry erased; a link that appears (or a row
// re-designed after a topology change, issue 8) is a new row; a message that arrives late finds
// its weight by its sender id, so nothing is re-indexed. A designer process sends each agent
// exactly this struct (issue 9).
//
// For receiver i the entries are, per in-neighbour j,
//     voltage  = wV_ij / lV,   reactive = wQ_ij / lQ,   power = wP_ij / lP,
// the factors of the per-agent law's neighbour averages (control_law.hpp):
//     avg.v = sum_j voltage_j V_j,  avg.q = sum_j reactive_j Q_j,
//     avg.p = sum_j power_j P_j,    avg.ed = sum_j power_j Ed_j   (the SoC loop uses power's).
// Entries are kept in ascending sender order so that a row built from the CSR sums in the same
// order as closed_loop_rhs_agentwise (bitwise equal results) and lookups are binary searches.
//
// Dependencies: types.hpp and graph.hpp only (the light core). The bridge from a
// ClosedLoopModel is comm/model_rows.hpp.
#include <span>
#include <vector>

#include "perron/graph.hpp"
#include "perron/types.hpp"

namespace perron::comm {

// The scaled weights of one link j -> i, for the three loops.
struct SenderWeight {
  NodeIndex sender = -1;  // j
  double voltage = 0.0;   // wV_ij / lV
  double reactive = 0.0;  // wQ_ij / lQ
  double power = 0.0;     // wP_ij / lP (active power and SoC loops)
};

// Receiver i's row. Invariant (checked by validate): senders strictly ascending, each >= 0 and
// != receiver, every weight finite and >= 0 (the design gives > 0; 0 is a link switched off).
struct WeightRow {
  NodeIndex receiver = -1;
  std::vector<SenderWeight> entries;

  // The entry of `sender`, or nullptr when j is not (or no longer) an in-neighbour.
  const SenderWeight* find(NodeIndex sender) const;
  // Removes `sender`'s entry (the link j -> i is gone). Returns whether there was one.
  bool erase(NodeIndex sender);
  // Inserts or replaces `w.sender`'s entry, keeping the order.
  void set(const SenderWeight& w);
  // Throws InputError naming the receiver, the entry and the violated constraint. Rows built
  // here satisfy it; it exists for rows that arrive from elsewhere (a designer, a file).
  void validate() const;
};

// Every receiver's row from CSR-aligned scaled weights (entry k belongs to the link
// graph.in_neighbours()[k] -> i, as in ClosedLoopModel::scaled_*). Throws InputError when a
// span's size is not graph.num_links().
std::vector<WeightRow> weight_rows(const Graph& graph, std::span<const double> scaled_voltage,
                                   std::span<const double> scaled_reactive,
                                   std::span<const double> scaled_power);

}  // namespace perron::comm
