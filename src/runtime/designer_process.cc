#include "perron/runtime/designer_process.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "perron/error.hpp"
#include "perron/runtime/agent_process.hpp"
#include "perron/runtime/wire.hpp"
#include "perron/runtime/zmq_transport.hpp"
#include "perron/weights.hpp"

namespace perron::runtime {

comm::WeightRow design_present_row(const ClosedLoopModel& model, NodeIndex i,
                                   const std::vector<bool>& present) {
  comm::WeightRow row;
  row.receiver = i;
  std::vector<NodeIndex> senders;
  for (NodeIndex j : model.graph.in_neighbours(i))
    if (present[j]) senders.push_back(j);
  std::sort(senders.begin(), senders.end());
  if (senders.empty()) return row;
  const auto loop = [&](const WeightDesign& d, auto target) {
    std::vector<double> v, w(senders.size());
    for (NodeIndex j : senders) v.push_back(target(j));
    design_row(d.eigenvalue, target(i), v, w);
    for (double& x : w) x /= d.eigenvalue;  // the law multiplies by w / l
    return w;
  };
  const auto& a = model.agents;
  const auto wv = loop(model.voltage_design, [&](NodeIndex j) { return a[j].kappa; });
  const auto wq = loop(model.reactive_design, [&](NodeIndex j) { return 1.0 / a[j].droop_q; });
  const auto wp = loop(model.power_design, [&](NodeIndex j) { return 1.0 / a[j].inv_capacity; });
  for (std::size_t k = 0; k < senders.size(); ++k)
    row.entries.push_back({senders[k], wv[k], wq[k], wp[k]});
  return row;
}

DesignerStats run_designer(const Fleet& fleet, const DesignerRunOptions& options,
                           const std::atomic<bool>& stop) {
  const Scenario& sc = fleet.scenario;
  const ClosedLoopModel model = scenario_model(sc);
  const auto n = model.num_agents();
  ZmqTransportOptions to;
  to.bind = fleet.endpoint(-1);
  to.curve = fleet.runtime.curve;
  std::map<std::string, NodeIndex> key_owner;
  std::vector<std::string> keys(n);
  if (to.curve) {
    to.own_key = read_key_pair(fleet.keys_dir(), kDesignerName);
    for (NodeIndex i = 0; i < n; ++i) {
      keys[i] = read_public_key(fleet.keys_dir(), sc.agents[i].id);
      key_owner[keys[i]] = i;
      to.allowed_keys.insert(keys[i]);
    }
  }
  ZmqTransport transport(to);
  std::vector<std::string> endpoint(n);
  for (NodeIndex i = 0; i < n; ++i) {
    endpoint[i] = fleet.endpoint(i);
    transport.add_peer(endpoint[i], keys[i]);
  }
  std::ofstream log(options.log, std::ios::trunc);
  if (!log) throw RunFailure("cannot write the designer log", options.log.string());

  DesignerStats stats;
  std::vector<bool> present(n, false);
  std::vector<std::uint32_t> incarnation(n, 0);
  std::vector<double> last_seen(n, 0.0);
  std::vector<std::uint64_t> last_sequence(n, 0);
  std::uint64_t revision = 0;
  std::vector<std::vector<std::uint8_t>> rows(n);
  const double t0 = steady_seconds();
  const auto record = [&](const char* what, NodeIndex agent) {
    nlohmann::json j;
    j["time"] = steady_seconds() - t0;
    j["event"] = what;
    j["agent"] = agent >= 0 ? nlohmann::json(sc.agents[agent].id) : nlohmann::json();
    j["revision"] = revision;
    nlohmann::json p = nlohmann::json::array();
    for (NodeIndex i = 0; i < n; ++i)
      if (present[i]) p.push_back(sc.agents[i].id);
    j["present"] = p;
    log << j.dump() << '\n' << std::flush;
  };
  const auto send_rows = [&] {
    for (NodeIndex i = 0; i < n; ++i)
      if (present[i] && transport.send(endpoint[i], rows[i])) ++stats.rows_sent;
  };
  const auto redesign = [&] {
    ++revision;
    ++stats.redesigns;
    for (NodeIndex i = 0; i < n; ++i) {
      RowMessage m;
      m.revision = revision;
      m.row = design_present_row(model, i, present);
      for (const auto& e : m.row.entries) m.incarnations.push_back(incarnation[e.sender]);
      rows[i] = encode_row(m);
    }
    record("redesign", -1);
    send_rows();
  };

  std::vector<ReceivedBytes> inbox;
  double next_resend = t0;
  bool designed = false;
  const double leave_timeout = fleet.leave_timeout();
  while (!stop.load()) {
    const double now = steady_seconds();
    if (options.duration && now - t0 > *options.duration) break;
    bool changed = false;
    inbox.clear();
    transport.poll(inbox);
    for (const ReceivedBytes& r : inbox) {
      const auto a = decode_announcement(r.bytes);
      if (!a || a->agent >= n) {
        ++stats.rejected;
        continue;
      }
      const NodeIndex i = a->agent;
      if (to.curve && (key_owner.count(r.peer) == 0 || key_owner.at(r.peer) != i)) {
        ++stats.rejected;
        continue;
      }
      if (a->kind == Announcement::kLeaving) {
        if (present[i] && a->incarnation == incarnation[i]) {
          present[i] = false;
          ++stats.leaves;
          record("leave", i);
          changed = true;
        }
        continue;
      }
      if (!present[i] || a->incarnation != incarnation[i]) {
        present[i] = true;
        incarnation[i] = a->incarnation;
        ++stats.joins;
        record("join", i);
        changed = true;
      } else if (a->sequence <= last_sequence[i]) {
        ++stats.rejected;  // a replayed or reordered announcement
        continue;
      }
      last_sequence[i] = a->sequence;
      last_seen[i] = now;
    }
    for (NodeIndex i = 0; i < n; ++i) {
      if (present[i] && now - last_seen[i] > leave_timeout) {
        present[i] = false;
        ++stats.leaves;
        record("stale", i);
        changed = true;
      }
    }
    // The first design waits (at most startup_grace) for the whole fleet, so that no agent
    // starts on a partial row only because a neighbour process started a moment later.
    bool all = true;
    for (NodeIndex i = 0; i < n; ++i) all = all && present[i];
    const bool hold = !designed && !all && now - t0 < options.startup_grace;
    if ((changed || !designed) && !hold && std::count(present.begin(), present.end(), true) > 0) {
      designed = true;
      redesign();
      next_resend = now + options.resend_interval;
    } else if (designed && now >= next_resend) {
      send_rows();
      next_resend = now + options.resend_interval;
    }
    transport.wait(0.02);
  }
  record("stop", -1);
  return stats;
}

}  // namespace perron::runtime
