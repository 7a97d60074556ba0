#include "perron/report_communication.hpp"

#include <cmath>
#include <nlohmann/json.hpp>

#include "perron/report.hpp"

namespace perron {

namespace {

using nlohmann::json;

json number_or_null(double v) { return std::isfinite(v) ? json(v) : json(); }

json objectives(const sim::Objectives& o) {
  return {{"voltage_max_abs_error", number_or_null(o.voltage)},
          {"reactive_sharing_spread", number_or_null(o.reactive)},
          {"soc_balance_spread", number_or_null(o.soc)},
          {"active_sharing_spread", number_or_null(o.active)}};
}

json ids(const ClosedLoopModel& m, const std::vector<NodeIndex>& agents) {
  json a = json::array();
  for (NodeIndex i : agents) a.push_back(m.graph.id(i));
  return a;
}

json topology(const ClosedLoopModel& m, const sim::TopologyReport& t) {
  json c = json::array();
  for (const sim::ComponentReport& k : t.components) {
    // What this component can still meet: V^r tracking needs a leader inside it; sharing and
    // SoC balance hold among its own agents only (and only when nothing outside drives it).
    c.push_back({{"agents", ids(m, k.agents)},
                 {"leaders", ids(m, k.leaders)},
                 {"can_track_reference", k.can_track_reference},
                 {"sharing", k.receives_from_other_components ? "follows another component"
                                                              : "within this component"},
                 {"receives_from_other_components", k.receives_from_other_components}});
  }
  return {{"time", t.time},
          {"strongly_connected", t.strongly_connected},
          {"components", t.strongly_connected ? json::array() : c},
          {"absent", ids(m, t.absent)}};
}

}  // namespace

std::string summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                         const sim::AgentSimulationResult& result, const ModelStability& st) {
  json j = json::parse(summary_json(scenario, model, result.base, st));
  // The fault events (and failovers) join the scenario's load/reference events, so that the
  // figures mark them too.
  for (const sim::EventReport& e : result.events) {
    if (e.kind == "load" || e.kind == "reference") continue;
    j["events"].push_back(
        {{"time", e.time}, {"kind", e.kind}, {"agent", json()}, {"description", e.description}});
  }
  const sim::CommunicationOptions& o = scenario.communication->options;
  json c;
  c["simulator"] = "agent-level, sampled (zero-order hold)";
  c["period"] = o.period;
  c["delay"] = o.channel.delay;
  c["delay_jitter"] = o.channel.delay_jitter;
  c["loss"] = o.channel.loss;
  c["loss_model"] = comm::to_string(o.channel.loss_model);
  c["burst_length"] = o.channel.burst_length;
  c["staleness_timeout"] = number_or_null(o.staleness_timeout);
  c["redesign_latency"] = o.redesign_latency;
  c["seed"] = o.seed;
  c["backup_leader"] = o.backup_leader ? json(model.graph.id(*o.backup_leader)) : json();
  const sim::CommunicationStats& s = result.stats;
  c["messages"] = {{"sent", s.sent},
                   {"lost", s.lost},
                   {"delivered", s.delivered},
                   {"delivered_late", s.delivered_late},
                   {"rejected_out_of_order", s.rejected},
                   {"dropped_at_absent_agent", s.dropped_at_absent}};
  c["max_age_used"] = s.max_age_used;
  c["agent_steps"] = s.agent_steps;
  c["rows_redesigned"] = s.rows_redesigned;
  c["row_messages"] = s.row_messages;
  c["events_processed"] = s.events_processed;
  json events = json::array();
  for (const sim::EventReport& e : result.events) {
    json x = {{"time", e.time},
              {"kind", e.kind},
              {"description", e.description},
              {"objectives_before", objectives(e.before)},
              {"objectives_after", objectives(e.after)},
              {"reconverge_time", e.reconverge_time ? json(*e.reconverge_time) : json()},
              {"rows_redesigned", e.rows_redesigned}};
    if (e.topology) x["topology"] = topology(model, *e.topology);
    events.push_back(std::move(x));
  }
  c["events"] = std::move(events);
  json partitions = json::array();
  for (const sim::TopologyReport& t : result.partitions) partitions.push_back(topology(model, t));
  c["partitions"] = std::move(partitions);
  c["healed"] = result.healed;
  j["communication"] = std::move(c);
  return j.dump(2) + "\n";
}

}  // namespace perron
