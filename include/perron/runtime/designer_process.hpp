#pragma once
// The designer (`perron designer`): the one party that knows every agent's targets (kappa,
// 1/KQ, 1/KP, from the fleet file), computes each present agent's weight rows and sends each
// agent only its own (wire.hpp, "PW"). It re-designs when an agent joins (its first
// announcement, or a new incarnation: it restarted) or leaves (a "leaving" announcement, or no
// announcement for the leave timeout).
//
// A re-design is row-local (weights.hpp, design_row): for receiver i, over the in-neighbours
// j of the fleet graph that are present,
//     w_ij / l = v_i v_j / s_i,   s_i = sum_{j present in N_i} v_j^2,
// per loop (v = kappa, 1/KQ, 1/KP), so that sum_j w_ij v_j = l v_i still holds for every
// present receiver: the consensus targets of the agents that are left are unchanged (the
// Perron-vector property of the sub-fleet), provided the present sub-graph stays strongly
// connected (not checked here: a cut agent's departure splits the fleet, and each part then
// agrees within itself). With every agent present the rows equal comm::weight_rows(model).
#include <atomic>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <set>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/comm/weight_row.hpp"
#include "perron/runtime/fleet.hpp"

namespace perron::runtime {

// Receiver i's row over the `present` agents (scaled weights w/l of the three loops).
comm::WeightRow design_present_row(const ClosedLoopModel& model, NodeIndex i,
                                   const std::vector<bool>& present);

struct DesignerRunOptions {
  std::filesystem::path log;       // JSON lines: joins, leaves, re-designs
  std::optional<double> duration;  // s of real time (default: until SIGTERM)
  double resend_interval = 0.5;    // s between repeated sends of the current rows
  double startup_grace = 10.0;     // s the first design waits for every agent to announce
};

struct DesignerStats {
  std::uint64_t redesigns = 0, joins = 0, leaves = 0, rows_sent = 0, rejected = 0;
};

DesignerStats run_designer(const Fleet& fleet, const DesignerRunOptions& options,
                           const std::atomic<bool>& stop);

}  // namespace perron::runtime
