#include "scenario_communication.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <initializer_list>
#include <string_view>

#include "perron/error.hpp"
#include "perron/scenario.hpp"

namespace perron {
namespace detail {

namespace {

constexpr std::string_view kFaultKinds[] = {"link_down", "link_up", "agent_leave", "agent_join",
                                            "leader_fail"};

bool is_fault_kind(std::string_view kind) {
  return std::find(std::begin(kFaultKinds), std::end(kFaultKinds), kind) != std::end(kFaultKinds);
}

int line_of(const toml::node& node) { return static_cast<int>(node.source().begin.line); }

// Field access with FILE:LINE in every message; unknown keys are errors.
class Reader {
 public:
  Reader(const toml::table& t, std::string context, const std::string& file)
      : t_(t), context_(std::move(context)), file_(file) {}
  [[noreturn]] void fail(const toml::node& at, const std::string& what) const {
    throw InputError(context_ + ": " + what, file_, line_of(at));
  }
  const toml::node& at(std::string_view key) const {
    const toml::node* n = t_.get(key);
    return n ? *n : t_;
  }
  void allow_only(std::initializer_list<std::string_view> keys) const {
    for (const auto& [key, node] : t_) {
      if (std::find(keys.begin(), keys.end(), key.str()) == keys.end()) {
        std::string list;
        for (auto k : keys) list += (list.empty() ? "" : ", ") + std::string(k);
        fail(node, "unknown key '" + std::string(key.str()) + "' (allowed: " + list + ")");
      }
    }
  }
  std::optional<double> number(std::string_view key) const {
    const toml::node* n = t_.get(key);
    if (!n) return std::nullopt;
    std::optional<double> v;
    if (auto d = n->value_exact<double>())
      v = *d;
    else if (auto i = n->value_exact<int64_t>())
      v = static_cast<double>(*i);
    if (!v) fail(*n, "'" + std::string(key) + "' must be a number");
    if (!std::isfinite(*v)) fail(*n, "'" + std::string(key) + "' must be finite");
    return v;
  }
  std::optional<std::string> string(std::string_view key) const {
    const toml::node* n = t_.get(key);
    if (!n) return std::nullopt;
    auto s = n->value_exact<std::string>();
    if (!s) fail(*n, "'" + std::string(key) + "' must be a string");
    return *s;
  }
  int line() const { return line_of(t_); }

 private:
  const toml::table& t_;
  std::string context_;
  const std::string& file_;
};

}  // namespace

RawCommunication extract_communication(toml::table& root, const std::string& file) {
  RawCommunication raw;
  if (toml::node* n = root.get("communication")) {
    if (!n->is_table())
      throw InputError("'communication' must be a table [communication]", file, line_of(*n));
    raw.communication = *n->as_table();
    root.erase("communication");
  }
  if (toml::node* n = root.get("link_override")) {
    const toml::array* arr = n->as_array();
    if (!arr)
      throw InputError("'link_override' must be an array of tables [[link_override]]", file,
                       line_of(*n));
    for (const toml::node& item : *arr) {
      if (!item.is_table())
        throw InputError("each 'link_override' entry must be a table", file, line_of(item));
      raw.overrides.push_back(*item.as_table());
    }
    root.erase("link_override");
  }
  if (toml::node* n = root.get("control"); n && n->is_table()) {
    toml::table& control = *n->as_table();
    if (const toml::node* b = control.get("backup_leader")) {
      auto id = b->value_exact<std::string>();
      if (!id)
        throw InputError("[control]: 'backup_leader' must be an agent id", file, line_of(*b));
      raw.backup_leader = *id;
      raw.backup_line = line_of(*b);
      control.erase("backup_leader");
    }
  }
  if (toml::node* n = root.get("event"); n && n->is_array()) {
    toml::array& events = *n->as_array();
    for (std::size_t k = events.size(); k-- > 0;) {
      const toml::table* t = events[k].as_table();
      if (!t) continue;  // the core reader reports it
      const toml::node* kind = t->get("kind");
      const auto name = kind ? kind->value_exact<std::string>() : std::nullopt;
      if (name && is_fault_kind(*name)) {
        raw.faults.insert(raw.faults.begin(), *t);
        events.erase(events.begin() + static_cast<std::ptrdiff_t>(k));
      }
    }
  }
  return raw;
}

void resolve_communication(const RawCommunication& raw, Scenario& s) {
  const std::string& file = s.file;
  if (!raw.communication) {
    if (!raw.overrides.empty())
      throw InputError("[[link_override]] needs a [communication] table", file,
                       line_of(raw.overrides.front()));
    if (!raw.faults.empty())
      throw InputError("[[event]] kind '" +
                           raw.faults.front().get("kind")->value_exact<std::string>().value_or("") +
                           "' needs a [communication] table (the agent-level simulator)",
                       file, line_of(raw.faults.front()));
    if (raw.backup_leader)
      throw InputError("[control]: 'backup_leader' needs a [communication] table", file,
                       raw.backup_line);
    return;
  }
  auto index_of = [&](const Reader& r, std::string_view key) -> NodeIndex {
    const auto id = r.string(key);
    if (!id) r.fail(r.at(key), "missing '" + std::string(key) + "'");
    for (std::size_t i = 0; i < s.agents.size(); ++i)
      if (s.agents[i].id == *id) return static_cast<NodeIndex>(i);
    r.fail(r.at(key), "unknown agent '" + printable(*id) + "'");
  };
  auto has_link = [&](NodeIndex j, NodeIndex i) {
    return std::any_of(s.links.begin(), s.links.end(),
                       [&](const Link& l) { return l.source == j && l.target == i; });
  };

  CommunicationSpec spec;
  sim::CommunicationOptions& o = spec.options;
  {
    const Reader r(*raw.communication, "[communication]", file);
    spec.line = r.line();
    r.allow_only({"period", "delay", "delay_jitter", "loss", "loss_model", "burst_length",
                  "staleness_timeout", "redesign_latency", "seed"});
    o.period = r.number("period").value_or(o.period);
    o.channel.delay = r.number("delay").value_or(0.0);
    o.channel.delay_jitter = r.number("delay_jitter").value_or(0.0);
    o.channel.loss = r.number("loss").value_or(0.0);
    if (const auto m = r.string("loss_model")) {
      const auto model = comm::parse_loss_model(*m);
      if (!model)
        r.fail(r.at("loss_model"),
               "'loss_model' must be \"bernoulli\" or \"gilbert-elliott\", got \"" + printable(*m) +
                   "\"");
      o.channel.loss_model = *model;
    }
    o.channel.burst_length = r.number("burst_length").value_or(1.0);
    if (r.number("burst_length") && o.channel.loss_model != comm::LossModel::kGilbertElliott)
      r.fail(r.at("burst_length"), "'burst_length' needs loss_model = \"gilbert-elliott\"");
    o.staleness_timeout = r.number("staleness_timeout").value_or(o.staleness_timeout);
    o.redesign_latency = r.number("redesign_latency").value_or(0.0);
    if (const toml::node* n = raw.communication->get("seed")) {
      const auto seed = n->value_exact<int64_t>();
      if (!seed || *seed < 0) r.fail(*n, "'seed' must be an integer >= 0");
      o.seed = static_cast<std::uint64_t>(*seed);
    }
    try {
      o.validate(static_cast<NodeIndex>(s.agents.size()));
    } catch (const InputError& e) {
      throw InputError(std::string("[communication]: ") + e.what(), file, r.line());
    }
  }
  for (const toml::table& t : raw.overrides) {
    const Reader r(t, "[[link_override]]", file);
    r.allow_only({"source", "target", "delay", "loss"});
    sim::LinkOverride ov;
    ov.source = index_of(r, "source");
    ov.target = index_of(r, "target");
    if (!has_link(ov.source, ov.target))
      r.fail(t, "no [[link]] from '" + s.agents[static_cast<std::size_t>(ov.source)].id + "' to '" +
                    s.agents[static_cast<std::size_t>(ov.target)].id + "'");
    ov.delay = r.number("delay");
    ov.loss = r.number("loss");
    comm::ChannelOptions c = o.channel;
    c.delay = ov.delay.value_or(c.delay);
    c.loss = ov.loss.value_or(c.loss);
    try {
      c.validate();
    } catch (const InputError& e) {
      throw InputError(std::string("[[link_override]]: ") + e.what(), file, r.line());
    }
    o.overrides.push_back(ov);
  }
  if (raw.backup_leader) {
    const auto it = std::find_if(s.agents.begin(), s.agents.end(),
                                 [&](const AgentSpec& a) { return a.id == *raw.backup_leader; });
    if (it == s.agents.end())
      throw InputError(
          "[control]: unknown agent '" + printable(*raw.backup_leader) + "' in 'backup_leader'",
          file, raw.backup_line);
    o.backup_leader = static_cast<NodeIndex>(it - s.agents.begin());
  }
  for (const toml::table& t : raw.faults) {
    const Reader r(t, "[[event]]", file);
    sim::FaultEvent f;
    const std::string kind = r.string("kind").value_or("");
    const auto time = r.number("time");
    if (!time) r.fail(t, "missing required key 'time'");
    f.time = *time;
    if (f.time < 0.0 || f.time > s.duration)
      r.fail(r.at("time"), "'time' must be in [0, duration = " + format_number(s.duration) +
                               "], got " + format_number(f.time));
    if (kind == "link_down" || kind == "link_up") {
      r.allow_only({"time", "kind", "source", "target"});
      f.kind = kind == "link_down" ? sim::FaultKind::kLinkDown : sim::FaultKind::kLinkUp;
      f.source = index_of(r, "source");
      f.target = index_of(r, "target");
      if (!has_link(f.source, f.target))
        r.fail(t, "no [[link]] from '" + s.agents[static_cast<std::size_t>(f.source)].id +
                      "' to '" + s.agents[static_cast<std::size_t>(f.target)].id + "'");
    } else if (kind == "agent_leave") {
      r.allow_only({"time", "kind", "agent"});
      f.kind = sim::FaultKind::kAgentLeave;
      f.agent = index_of(r, "agent");
    } else if (kind == "agent_join") {
      r.allow_only({"time", "kind", "agent", "soc0", "p0", "q0", "v0"});
      f.kind = sim::FaultKind::kAgentJoin;
      f.agent = index_of(r, "agent");
      const AgentSpec& a = s.agents[static_cast<std::size_t>(f.agent)];
      const double q0 = r.number("q0").value_or(a.q0), v0 = r.number("v0").value_or(a.v0);
      // Vn = v0 + KQ q0, so that the joining agent's output voltage is v0 (as initial_state).
      f.join_state = AgentState{v0 + a.parameters.droop_q * q0, q0,
                                r.number("soc0").value_or(a.soc0), r.number("p0").value_or(a.p0)};
    } else {  // leader_fail
      r.allow_only({"time", "kind", "agent"});
      f.kind = sim::FaultKind::kLeaderFail;
      if (t.contains("agent")) {
        f.agent = index_of(r, "agent");
        if (!s.agents[static_cast<std::size_t>(f.agent)].leader)
          r.fail(r.at("agent"),
                 "agent '" + s.agents[static_cast<std::size_t>(f.agent)].id + "' is not a leader");
      }
      if (o.backup_leader && !std::isfinite(o.staleness_timeout))
        r.fail(t,
               "leader_fail with a backup_leader needs a finite [communication] "
               "staleness_timeout (the failover happens when the leader's messages go stale)");
    }
    spec.faults.push_back(f);
    spec.fault_lines.push_back(r.line());
  }
  s.communication = std::move(spec);
}

}  // namespace detail

sim::AgentSimulationOptions communication_options(const Scenario& scenario,
                                                  const ClosedLoopModel& model,
                                                  const SimulationOptions& base) {
  (void)model;
  sim::AgentSimulationOptions o;
  o.base = base;
  if (scenario.communication) {
    o.communication = scenario.communication->options;
    o.faults = scenario.communication->faults;
  }
  return o;
}

}  // namespace perron
