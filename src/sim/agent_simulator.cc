#include "perron/sim/agent_simulator.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>
#include <queue>
#include <set>
#include <span>
#include <utility>

#include "perron/comm/agent_controller.hpp"
#include "perron/comm/model_rows.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/weights.hpp"

namespace perron::sim {

const char* to_string(FaultKind kind) {
  switch (kind) {
    case FaultKind::kLinkDown:
      return "link_down";
    case FaultKind::kLinkUp:
      return "link_up";
    case FaultKind::kAgentLeave:
      return "agent_leave";
    case FaultKind::kAgentJoin:
      return "agent_join";
    case FaultKind::kLeaderFail:
      return "leader_fail";
  }
  return "?";
}

void CommunicationOptions::validate(NodeIndex num_agents) const {
  require_positive(period, "communication.period (s)");
  channel.validate();
  if (!(staleness_timeout > 0.0))
    throw InputError(fmt::format("staleness_timeout must be > 0 (s), got {}", staleness_timeout));
  if (!std::isfinite(redesign_latency) || redesign_latency < 0.0)
    throw InputError(
        fmt::format("redesign_latency must be finite and >= 0 (s), got {}", redesign_latency));
  if (!phase.empty() && phase.size() != static_cast<std::size_t>(num_agents))
    throw InputError(fmt::format("phase has {} entries for {} agents", phase.size(), num_agents));
  for (const double p : phase) {
    if (!(p >= 0.0 && p < period))
      throw InputError(fmt::format("phase must be in [0, period = {}), got {}", period, p));
  }
  for (const LinkOverride& o : overrides) {
    comm::ChannelOptions c = channel;
    c.delay = o.delay.value_or(c.delay);
    c.loss = o.loss.value_or(c.loss);
    c.validate();
  }
  if (backup_leader && (*backup_leader < 0 || *backup_leader >= num_agents))
    throw InputError(fmt::format("backup_leader {} is not an agent", *backup_leader));
}

void AgentSimulationOptions::validate(const ClosedLoopModel& model) const {
  base.validate(model.num_agents());
  communication.validate(model.num_agents());
  const NodeIndex n = model.num_agents();
  for (const FaultEvent& f : faults) {
    if (!(f.time >= 0.0 && f.time <= base.duration))
      throw InputError(
          fmt::format("{} event time must be in [0, duration], got {}", to_string(f.kind), f.time));
    const bool link = f.kind == FaultKind::kLinkDown || f.kind == FaultKind::kLinkUp;
    if (link) {
      const auto nb = f.target >= 0 && f.target < n ? model.graph.in_neighbours(f.target)
                                                    : std::span<const NodeIndex>{};
      if (std::find(nb.begin(), nb.end(), f.source) == nb.end())
        throw InputError(fmt::format("{}: {} -> {} is not a link of the graph", to_string(f.kind),
                                     f.source, f.target));
    } else if (f.kind != FaultKind::kLeaderFail || f.agent >= 0) {
      if (f.agent < 0 || f.agent >= n)
        throw InputError(fmt::format("{}: agent {} is not an agent", to_string(f.kind), f.agent));
    }
    if (f.kind == FaultKind::kLeaderFail && communication.backup_leader &&
        !std::isfinite(communication.staleness_timeout))
      throw InputError(
          "leader_fail with a backup_leader needs a finite staleness_timeout (the failover "
          "happens when the leader's last message goes stale)");
  }
}

namespace {

// The abstract plant between samples, exactly (see the header): per agent the battery's SoC
// anchored at t_a, and the set-point ramp held by the controller.
//   P(s) = p_k + r_p min(max(s - t_k, 0), h),   E(t) = E(t_a) - (KP/T) int_{t_a}^{t} P(s) ds.
double ramp_integral(double p_k, double r_p, double h, double u) {
  // int_0^u (p_k + r_p min(s, h)) ds for u >= 0.
  const double c = std::min(u, h);
  return p_k * u + r_p * (0.5 * c * c + c * (u - c));
}

struct Sample {
  double t;
  int cls;  // 1 designer delivery / failover, 3 agent sample
  std::int64_t index;
  std::uint64_t generation;
  bool operator>(const Sample& o) const {
    if (t != o.t) return t > o.t;
    if (cls != o.cls) return cls > o.cls;
    return index > o.index;
  }
};

struct Pending {
  double arrival;
  AgentMessage message;
  bool operator>(const Pending& o) const {
    if (arrival != o.arrival) return arrival > o.arrival;
    if (message.stamp.sender != o.message.stamp.sender)
      return message.stamp.sender > o.message.stamp.sender;
    return message.stamp.sequence > o.message.stamp.sequence;
  }
};
using Inbox = std::priority_queue<Pending, std::vector<Pending>, std::greater<>>;

struct Tracker {
  double tolerance;
  std::optional<double> since;
  double last = 0.0;
  void sample(double t, double m, double after) {
    last = m;
    if (!(m <= tolerance))
      since.reset();
    else if (!since && t >= after)
      since = t;
  }
  std::optional<double> settled() const { return last <= tolerance ? since : std::nullopt; }
};

class Fleet {
 public:
  Fleet(const ClosedLoopModel& model, std::span<const double> x0,
        const AgentSimulationOptions& options)
      : m_(model),
        o_(options),
        c_(options.communication),
        n_(model.num_agents()),
        nu_(static_cast<std::size_t>(n_)),
        x0_(x0.begin(), x0.end()),
        transposed_(transpose(model.graph)),
        link_down_(static_cast<std::size_t>(model.graph.num_links()), false),
        active_(nu_, true),
        generation_(nu_, 0),
        e_anchor_(nu_),
        t_anchor_(nu_, 0.0),
        inbox_(nu_),
        pinning_(nu_),
        references_(model_references(model)) {
    const std::vector<comm::WeightRow> rows = comm::weight_rows(model);
    // One channel per CSR link k = (j -> i), its options the default or its override.
    std::map<std::pair<NodeIndex, NodeIndex>, const LinkOverride*> overrides;
    for (const LinkOverride& ov : c_.overrides) overrides[{ov.source, ov.target}] = &ov;
    const auto offsets = model.graph.row_offsets();
    const auto nbrs = model.graph.in_neighbours();
    channels_.reserve(nbrs.size());
    link_target_.resize(nbrs.size());
    for (NodeIndex i = 0; i < n_; ++i) {
      for (auto k = offsets[static_cast<std::size_t>(i)];
           k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
        const NodeIndex j = nbrs[static_cast<std::size_t>(k)];
        comm::ChannelOptions co = c_.channel;
        if (auto it = overrides.find({j, i}); it != overrides.end()) {
          co.delay = it->second->delay.value_or(co.delay);
          co.loss = it->second->loss.value_or(co.loss);
        }
        channels_.emplace_back(co, c_.seed, j, i);
        link_target_[static_cast<std::size_t>(k)] = i;
      }
    }
    // Agents whose first membership event is a join start outside the fleet.
    std::vector<FaultEvent> faults = o_.faults;
    std::stable_sort(faults.begin(), faults.end(),
                     [](const FaultEvent& a, const FaultEvent& b) { return a.time < b.time; });
    std::vector<bool> seen(nu_, false);
    for (const FaultEvent& f : faults) {
      if (f.agent < 0 || seen[static_cast<std::size_t>(f.agent)]) continue;
      if (f.kind == FaultKind::kAgentJoin) active_[static_cast<std::size_t>(f.agent)] = false;
      if (f.kind == FaultKind::kAgentJoin || f.kind == FaultKind::kAgentLeave ||
          f.kind == FaultKind::kLeaderFail)
        seen[static_cast<std::size_t>(f.agent)] = true;
    }
    const ConstStateView x(x0_, nu_);
    for (NodeIndex i = 0; i < n_; ++i) {
      const auto iu = static_cast<std::size_t>(i);
      pinning_[iu] = model.agents[iu].pinning_gain;
      make_controller(i, x.agent(iu), rows[iu], 0);
      e_anchor_[iu] = x.e()[iu];
    }
    // The initial fleet's design: rows whose in-neighbourhood differs from the full graph's
    // (an agent that is absent at t = 0) are designed before the start (no latency).
    for (NodeIndex i = 0; i < n_; ++i) {
      const auto iu = static_cast<std::size_t>(i);
      if (!active_[iu]) continue;
      if (active_in_neighbours(i).size() != model.graph.in_neighbours(i).size())
        controllers_[iu]->set_row(design(i));
    }
    update_topology(0.0);
  }

  AgentSimulationResult run();

 private:
  void make_controller(NodeIndex i, const AgentState& s, comm::WeightRow row,
                       std::uint64_t sequence_start) {
    const auto iu = static_cast<std::size_t>(i);
    AgentParameters a = m_.agents[iu];
    a.pinning_gain = pinning_[iu];
    a.reference = references_[iu];
    comm::AgentControllerOptions co;
    co.period = c_.period;
    co.mailbox.staleness_timeout = c_.staleness_timeout;
    co.sequence_start = sequence_start;
    if (controllers_.size() < nu_) controllers_.resize(nu_);
    controllers_[iu] = std::make_unique<comm::AgentController>(i, a, m_.gains, std::move(row),
                                                               SetPoints{s.vn, s.q, s.p}, co);
  }

  double phase(std::size_t i) const { return c_.phase.empty() ? 0.0 : c_.phase[i]; }
  // The first sample index k with phase + k h >= t.
  std::int64_t first_sample_at_or_after(std::size_t i, double t) const {
    auto k = static_cast<std::int64_t>(std::ceil((t - phase(i)) / c_.period));
    k = std::max<std::int64_t>(k, 0);
    while (k > 0 && phase(i) + static_cast<double>(k - 1) * c_.period >= t) --k;
    while (phase(i) + static_cast<double>(k) * c_.period < t) ++k;
    return k;
  }

  bool link_active(std::size_t k, NodeIndex j, NodeIndex i) const {
    return !link_down_[k] && active_[static_cast<std::size_t>(j)] &&
           active_[static_cast<std::size_t>(i)];
  }
  std::vector<NodeIndex> active_in_neighbours(NodeIndex i) const {
    std::vector<NodeIndex> out;
    const auto b = m_.graph.row_offsets()[static_cast<std::size_t>(i)];
    const auto nb = m_.graph.in_neighbours(i);
    for (std::size_t r = 0; r < nb.size(); ++r)
      if (link_active(static_cast<std::size_t>(b) + r, nb[r], i)) out.push_back(nb[r]);
    return out;
  }

  // Row i by the row-local closed form (design_row) for its active in-neighbours, scaled by
  // 1/l: entries (v_i / s_i) v_j per loop, targets v = kappa, 1/KQ, 1/KP.
  comm::WeightRow design(NodeIndex i) const {
    const auto senders = active_in_neighbours(i);
    comm::WeightRow row{i, {}};
    if (senders.empty()) return row;
    const auto iu = static_cast<std::size_t>(i);
    std::vector<double> tv, tq, tp, w(senders.size());
    for (NodeIndex j : senders) {
      const AgentParameters& a = m_.agents[static_cast<std::size_t>(j)];
      tv.push_back(a.kappa);
      tq.push_back(1.0 / a.droop_q);
      tp.push_back(1.0 / a.inv_capacity);
    }
    row.entries.resize(senders.size());
    for (std::size_t r = 0; r < senders.size(); ++r) row.entries[r].sender = senders[r];
    const AgentParameters& a = m_.agents[iu];
    auto fill = [&](const WeightDesign& d, double own, const std::vector<double>& t,
                    double comm::SenderWeight::*field) {
      design_row(d.eigenvalue, own, t, w);
      for (std::size_t r = 0; r < w.size(); ++r) row.entries[r].*field = w[r] / d.eigenvalue;
    };
    fill(m_.voltage_design, a.kappa, tv, &comm::SenderWeight::voltage);
    fill(m_.reactive_design, 1.0 / a.droop_q, tq, &comm::SenderWeight::reactive);
    fill(m_.power_design, 1.0 / a.inv_capacity, tp, &comm::SenderWeight::power);
    return row;
  }

  double soc_at(std::size_t i, double t) const {
    const comm::AgentController& c = *controllers_[i];
    if (!active_[i]) return e_anchor_[i];
    const double tk = c.last_step_time().value_or(t_anchor_[i]);
    const double pk = c.set_points_at(tk).p, rp = c.rates().p, h = c_.period;
    const double integral =
        ramp_integral(pk, rp, h, t - tk) - ramp_integral(pk, rp, h, t_anchor_[i] - tk);
    return e_anchor_[i] - m_.agents[i].inv_capacity / m_.gains.time_scale * integral;
  }
  void anchor(std::size_t i, double t) {
    e_anchor_[i] = soc_at(i, t);
    t_anchor_[i] = t;
  }
  AgentState state_at(std::size_t i, double t) const {
    const comm::AgentController& c = *controllers_[i];
    const SetPoints sp = active_[i] ? c.set_points_at(t) : c.set_points_at(t_anchor_[i]);
    return {sp.vn, sp.q, soc_at(i, t), sp.p};
  }

  void schedule_sample(std::size_t i, std::int64_t k) {
    queue_.push({phase(i) + static_cast<double>(k) * c_.period, 3, static_cast<std::int64_t>(i),
                 generation_[i]});
    next_k_[i] = k;
  }

  void agent_sample(std::size_t i, double t);
  void apply_scenario_event(const Event& e, double t);
  void apply_fault(const FaultEvent& f, double t);
  void leave(std::size_t i, double t);
  void topology_changed(double t, const std::vector<NodeIndex>& receivers, EventReport& report);
  void update_topology(double t);
  Objectives measure(double t, std::vector<AgentState>& states) const;
  void update_targets();
  void open_event(EventReport report);

  const ClosedLoopModel& m_;
  const AgentSimulationOptions& o_;
  const CommunicationOptions& c_;
  NodeIndex n_;
  std::size_t nu_;
  std::vector<double> x0_;
  TransposedPattern transposed_;
  std::vector<comm::Channel> channels_;
  std::vector<NodeIndex> link_target_;
  std::vector<bool> link_down_, active_;
  std::vector<std::uint64_t> generation_;
  std::vector<std::unique_ptr<comm::AgentController>> controllers_;
  std::vector<double> e_anchor_, t_anchor_;
  std::vector<Inbox> inbox_;
  std::vector<double> pinning_, references_, target_;
  std::vector<std::int64_t> next_k_;
  std::priority_queue<Sample, std::vector<Sample>, std::greater<>> queue_;
  std::vector<comm::WeightRow> deliveries_;  // designer messages in flight, by index
  std::vector<int> component_;               // per agent, -1 when absent
  TopologyReport topology_;
  AgentSimulationResult result_;
  std::vector<std::size_t> open_;  // reports whose segment is running
  Objectives last_objectives_;
  bool have_objectives_ = false;
  std::optional<NodeIndex> failed_leader_;
  std::int64_t failover_index_ = -1;
};

void Fleet::update_targets() {
  ClosedLoopModel current = m_;
  for (std::size_t i = 0; i < nu_; ++i) current.agents[i].pinning_gain = pinning_[i];
  bool any = false;
  for (double b : pinning_) any = any || b > 0.0;
  target_ = any ? voltage_equilibrium(current, references_) : std::vector<double>(nu_, 0.0);
}

void Fleet::update_topology(double t) {
  std::vector<Link> links;
  for (NodeIndex i = 0; i < n_; ++i) {
    for (NodeIndex j : active_in_neighbours(i)) links.push_back({j, i});
  }
  const Graph g = Graph::from_links(m_.graph.ids(), links);
  const StrongComponents sc = strongly_connected_components(g);
  component_.assign(nu_, -1);
  std::map<NodeIndex, int> renumber;  // SCC id -> index among components with active agents
  TopologyReport report;
  report.time = t;
  for (std::size_t i = 0; i < nu_; ++i) {
    if (!active_[i]) {
      report.absent.push_back(static_cast<NodeIndex>(i));
      continue;
    }
    const auto [it, fresh] =
        renumber.try_emplace(sc.component[i], static_cast<int>(renumber.size()));
    if (fresh) report.components.emplace_back();
    component_[i] = it->second;
    ComponentReport& c = report.components[static_cast<std::size_t>(it->second)];
    c.agents.push_back(static_cast<NodeIndex>(i));
    if (pinning_[i] > 0.0) c.leaders.push_back(static_cast<NodeIndex>(i));
  }
  for (const Link& l : links) {
    const int ci = component_[static_cast<std::size_t>(l.target)];
    if (ci != component_[static_cast<std::size_t>(l.source)])
      report.components[static_cast<std::size_t>(ci)].receives_from_other_components = true;
  }
  for (ComponentReport& c : report.components) c.can_track_reference = !c.leaders.empty();
  report.strongly_connected = report.components.size() <= 1;
  topology_ = report;
  if (!report.strongly_connected) result_.partitions.push_back(report);
}

Objectives Fleet::measure(double t, std::vector<AgentState>& states) const {
  Objectives o;
  states.resize(nu_);
  const std::size_t nc = topology_.components.size();
  std::vector<double> lo(4 * nc, INFINITY), hi(4 * nc, -INFINITY);
  for (std::size_t i = 0; i < nu_; ++i) {
    states[i] = state_at(i, t);
    if (!active_[i]) continue;
    const AgentParameters& a = m_.agents[i];
    const AgentState& s = states[i];
    o.voltage =
        std::max(o.voltage, std::abs(AbstractPlant::output_voltage(a.droop_q, s) - target_[i]));
    const auto c = static_cast<std::size_t>(component_[i]);
    const double v[4] = {a.droop_q * s.q, s.e, a.inv_capacity * s.p, 0.0};
    for (int q = 0; q < 3; ++q) {
      lo[4 * c + static_cast<std::size_t>(q)] =
          std::min(lo[4 * c + static_cast<std::size_t>(q)], v[q]);
      hi[4 * c + static_cast<std::size_t>(q)] =
          std::max(hi[4 * c + static_cast<std::size_t>(q)], v[q]);
    }
  }
  for (std::size_t c = 0; c < nc; ++c) {
    o.reactive = std::max(o.reactive, hi[4 * c] - lo[4 * c]);
    o.soc = std::max(o.soc, hi[4 * c + 1] - lo[4 * c + 1]);
    o.active = std::max(o.active, hi[4 * c + 2] - lo[4 * c + 2]);
  }
  return o;
}

void Fleet::agent_sample(std::size_t i, double t) {
  comm::AgentController& c = *controllers_[i];
  Inbox& box = inbox_[i];
  CommunicationStats& st = result_.stats;
  while (!box.empty() && box.top().arrival <= t) {
    const Pending p = box.top();
    box.pop();
    ++st.events_processed;
    if (c.deliver(p.message, p.arrival) == comm::Acceptance::kAccepted)
      ++st.delivered;
    else
      ++st.rejected;
  }
  anchor(i, t);
  // The set points at t_{k+1} are sp_k + h r_k exactly (the ZOH), whatever the rounding of
  // t_{k+1} - t_k: the controller's end-of-hold value.
  const SetPoints sp = c.set_points();
  const AgentParameters& a = m_.agents[i];
  const Measurement y{sp.vn - a.droop_q * sp.q, sp.q, sp.p, e_anchor_[i]};
  const comm::ControllerStep step = c.step(y, t);
  ++st.agent_steps;
  if (step.averages.used > 0)
    st.max_age_used = std::max(st.max_age_used, step.averages.max_age_since_send);
  // Publish on every active out-link.
  const auto b = transposed_.row_offsets[i], e = transposed_.row_offsets[i + 1];
  for (auto r = b; r < e; ++r) {
    const auto k = static_cast<std::size_t>(transposed_.link_position[static_cast<std::size_t>(r)]);
    const NodeIndex target = transposed_.out_neighbours[static_cast<std::size_t>(r)];
    if (!link_active(k, static_cast<NodeIndex>(i), target)) continue;
    ++st.sent;
    const std::optional<double> at = channels_[k].transmit(step.message, t);
    if (!at) {
      ++st.lost;
      continue;
    }
    if (*at - t > c_.period) ++st.delivered_late;
    inbox_[static_cast<std::size_t>(target)].push({*at, step.message});
  }
  schedule_sample(i, next_k_[i] + 1);
}

void Fleet::open_event(EventReport report) {
  report.before = last_objectives_;
  report.after = last_objectives_;
  result_.events.push_back(std::move(report));
  open_.push_back(result_.events.size() - 1);
}

void Fleet::topology_changed(double t, const std::vector<NodeIndex>& receivers,
                             EventReport& report) {
  std::set<NodeIndex> rows(receivers.begin(), receivers.end());
  for (NodeIndex i : rows) {
    if (!active_[static_cast<std::size_t>(i)]) continue;
    deliveries_.push_back(design(i));
    queue_.push({t + c_.redesign_latency, 1, static_cast<std::int64_t>(deliveries_.size() - 1), 0});
    ++report.rows_redesigned;
    ++result_.stats.rows_redesigned;
  }
  update_topology(t);
  report.topology = topology_;
}

void Fleet::leave(std::size_t i, double t) {
  anchor(i, t);  // the battery stops: its state is frozen from here
  const comm::AgentController& c = *controllers_[i];
  const SetPoints sp = c.set_points_at(t);
  const double e = e_anchor_[i];
  // Freeze: a controller with zero rate holding sp (its mailbox is dropped with it).
  make_controller(static_cast<NodeIndex>(i), AgentState{sp.vn, sp.q, e, sp.p},
                  comm::WeightRow{static_cast<NodeIndex>(i), {}}, c.sequence());
  controllers_[i]->reset_set_points(sp, t);
  active_[i] = false;
  ++generation_[i];
  result_.stats.dropped_at_absent += inbox_[i].size();  // in flight to it: never read
  inbox_[i] = Inbox{};
}

void Fleet::apply_fault(const FaultEvent& f, double t) {
  EventReport report;
  report.time = t;
  report.kind = to_string(f.kind);
  std::vector<NodeIndex> receivers;
  auto out_neighbours = [&](NodeIndex j) {
    const auto ju = static_cast<std::size_t>(j);
    for (auto r = transposed_.row_offsets[ju]; r < transposed_.row_offsets[ju + 1]; ++r)
      receivers.push_back(transposed_.out_neighbours[static_cast<std::size_t>(r)]);
  };
  switch (f.kind) {
    case FaultKind::kLinkDown:
    case FaultKind::kLinkUp: {
      const auto nb = m_.graph.in_neighbours(f.target);
      const auto k =
          static_cast<std::size_t>(m_.graph.row_offsets()[static_cast<std::size_t>(f.target)] +
                                   (std::find(nb.begin(), nb.end(), f.source) - nb.begin()));
      link_down_[k] = f.kind == FaultKind::kLinkDown;
      report.description =
          fmt::format("link {} -> {}", m_.graph.id(f.source), m_.graph.id(f.target));
      receivers.push_back(f.target);
      break;
    }
    case FaultKind::kAgentLeave:
    case FaultKind::kLeaderFail: {
      NodeIndex a = f.agent;
      if (a < 0) {
        for (std::size_t i = 0; i < nu_ && a < 0; ++i)
          if (active_[i] && pinning_[i] > 0.0) a = static_cast<NodeIndex>(i);
      }
      if (a < 0 || !active_[static_cast<std::size_t>(a)]) {
        report.description = "no such agent in the fleet (ignored)";
        break;
      }
      report.description = fmt::format("agent {}", m_.graph.id(a));
      const auto au = static_cast<std::size_t>(a);
      if (f.kind == FaultKind::kLeaderFail && c_.backup_leader && *c_.backup_leader != a) {
        failed_leader_ = a;
        queue_.push({t + c_.staleness_timeout, 1, failover_index_, 0});
        report.description += fmt::format(", failover to {} at t = {}",
                                          m_.graph.id(*c_.backup_leader), t + c_.staleness_timeout);
      }
      leave(au, t);
      out_neighbours(a);
      break;
    }
    case FaultKind::kAgentJoin: {
      const auto au = static_cast<std::size_t>(f.agent);
      report.description = fmt::format("agent {}", m_.graph.id(f.agent));
      if (active_[au]) {
        report.description += " (already in the fleet; ignored)";
        break;
      }
      const AgentState s = f.join_state.value_or(ConstStateView(x0_, nu_).agent(au));
      active_[au] = true;
      ++generation_[au];
      // Its own row arrives from the designer like every other (until then: the self-loop).
      make_controller(f.agent, s, comm::WeightRow{f.agent, {}}, controllers_[au]->sequence());
      e_anchor_[au] = s.e;
      t_anchor_[au] = t;
      schedule_sample(au, first_sample_at_or_after(au, t));
      receivers.push_back(f.agent);
      out_neighbours(f.agent);
      break;
    }
  }
  topology_changed(t, receivers, report);
  update_targets();
  open_event(std::move(report));
}

void Fleet::apply_scenario_event(const Event& e, double t) {
  EventReport report;
  report.time = t;
  if (e.kind == EventKind::kLoad) {
    const auto i = static_cast<std::size_t>(e.agent);
    report.kind = "load";
    report.description = fmt::format("agent {}", m_.graph.id(e.agent));
    if (active_[i]) {
      anchor(i, t);  // P jumps: the SoC integral restarts at t
      controllers_[i]->shift_set_points({0.0, e.dQ, e.dP});
    }
  } else {
    report.kind = "reference";
    report.description =
        e.agent < 0 ? "every leader" : fmt::format("agent {}", m_.graph.id(e.agent));
    for (std::size_t i = 0; i < nu_; ++i) {
      if (e.agent == static_cast<NodeIndex>(i) || (e.agent < 0 && pinning_[i] > 0.0)) {
        references_[i] = e.value;
        controllers_[i]->set_reference(e.value);
      }
    }
    update_targets();
  }
  open_event(std::move(report));
}

AgentSimulationResult Fleet::run() {
  SimulationResult& base = result_.base;
  const SimulationOptions& so = o_.base;
  const std::vector<double> grid = output_grid(so.duration, so.output_interval);
  if (!so.record_none) {
    if (so.record.empty()) {
      for (NodeIndex i = 0; i < n_; ++i) base.recorded.push_back(i);
    } else {
      base.recorded = so.record;
    }
  }
  // Scenario events in time order, the faults after the load/reference events of equal time.
  struct Scheduled {
    double time;
    int order;
    std::size_t index;
    bool fault;
  };
  std::vector<Scheduled> events;
  for (std::size_t k = 0; k < so.events.size(); ++k)
    events.push_back({so.events[k].time, 0, k, false});
  for (std::size_t k = 0; k < o_.faults.size(); ++k)
    events.push_back({o_.faults[k].time, 1, k, true});
  std::stable_sort(events.begin(), events.end(), [](const Scheduled& a, const Scheduled& b) {
    return a.time != b.time ? a.time < b.time : a.order < b.order;
  });
  double last_event_time = events.empty() ? 0.0 : events.back().time;
  if (c_.backup_leader) {
    for (const FaultEvent& f : o_.faults)
      if (f.kind == FaultKind::kLeaderFail)
        last_event_time = std::max(last_event_time, f.time + c_.staleness_timeout);
  }

  update_targets();
  next_k_.assign(nu_, 0);
  for (std::size_t i = 0; i < nu_; ++i)
    if (active_[i]) schedule_sample(i, 0);

  Tracker tv{so.settling_tolerance, {}, 0}, tq = tv, te = tv, tp = tv;
  std::vector<Tracker> event_trackers;
  std::vector<AgentState> states;
  std::size_t next_event = 0, next_output = 0;
  bool diverged = false;

  while (!diverged) {
    const double te_next = next_event < events.size() ? events[next_event].time : INFINITY;
    const double to_next = next_output < grid.size() ? grid[next_output] : INFINITY;
    const double tq_next = queue_.empty() ? INFINITY : queue_.top().t;
    if (next_output >= grid.size()) break;  // past the horizon
    ++result_.stats.events_processed;
    // Class order at equal times: scenario events, designer deliveries/failover, output, agents.
    if (te_next <= to_next && te_next <= tq_next) {
      const Scheduled& s = events[next_event++];
      // A new event closes the segments of the previous ones.
      if (!open_.empty() && result_.events[open_.front()].time < s.time) open_.clear();
      if (s.fault)
        apply_fault(o_.faults[s.index], s.time);
      else
        apply_scenario_event(so.events[s.index], s.time);
      continue;
    }
    if (tq_next < to_next || (tq_next == to_next && queue_.top().cls < 2)) {
      const Sample smp = queue_.top();
      queue_.pop();
      if (smp.cls == 3) {
        const auto i = static_cast<std::size_t>(smp.index);
        if (smp.generation != generation_[i] || !active_[i]) continue;
        agent_sample(i, smp.t);
      } else if (smp.index == failover_index_) {
        // The backup takes over the failed leader's pinning and reference.
        const auto b = static_cast<std::size_t>(*c_.backup_leader);
        const auto f = static_cast<std::size_t>(*failed_leader_);
        if (!open_.empty() && result_.events[open_.front()].time < smp.t) open_.clear();
        EventReport report;
        report.time = smp.t;
        report.kind = "leader_failover";
        pinning_[f] = 0.0;
        if (active_[b]) {
          report.description =
              fmt::format("agent {} takes over from {}", m_.graph.id(*c_.backup_leader),
                          m_.graph.id(*failed_leader_));
          pinning_[b] = std::max(pinning_[b], m_.agents[f].pinning_gain);
          references_[b] = references_[f];
          controllers_[b]->set_pinning_gain(pinning_[b]);
          controllers_[b]->set_reference(references_[b]);
        } else {
          report.description = fmt::format("backup {} is not in the fleet: no failover",
                                           m_.graph.id(*c_.backup_leader));
        }
        update_topology(smp.t);
        report.topology = topology_;
        update_targets();
        open_event(std::move(report));
      } else {
        comm::WeightRow& row = deliveries_[static_cast<std::size_t>(smp.index)];
        const auto i = static_cast<std::size_t>(row.receiver);
        if (active_[i]) {
          controllers_[i]->set_row(std::move(row));
          ++result_.stats.row_messages;
        }
      }
      continue;
    }
    // Output sample.
    const double t = grid[next_output++];
    const Objectives ob = measure(t, states);
    last_objectives_ = ob;
    for (std::size_t r : open_) {
      EventReport& rep = result_.events[r];
      rep.after = ob;
      if (!ob.met(so.settling_tolerance))
        rep.reconverge_time.reset();
      else if (!rep.reconverge_time)
        rep.reconverge_time = t - rep.time;
    }
    tv.sample(t, ob.voltage, last_event_time);
    tq.sample(t, ob.reactive, last_event_time);
    te.sample(t, ob.soc, last_event_time);
    tp.sample(t, ob.active, last_event_time);
    double max_abs = 0.0;
    for (std::size_t i = 0; i < nu_; ++i) {
      const AgentState& s = states[i];
      for (double v : {s.vn, s.q, s.e, s.p})
        max_abs = std::isfinite(v) ? std::max(max_abs, std::abs(v)) : INFINITY;
      if (!base.soc_out_of_range && active_[i] && (s.e < 0.0 || s.e > 1.0))
        base.soc_out_of_range = SocExcursion{static_cast<NodeIndex>(i), t, s.e};
    }
    std::vector<double> row;
    if (!base.recorded.empty()) {
      row.reserve(5 * base.recorded.size());
      for (NodeIndex i : base.recorded) {
        const auto iu = static_cast<std::size_t>(i);
        row.push_back(AbstractPlant::output_voltage(m_.agents[iu].droop_q, states[iu]));
      }
      for (NodeIndex i : base.recorded) row.push_back(states[static_cast<std::size_t>(i)].q);
      for (NodeIndex i : base.recorded) row.push_back(states[static_cast<std::size_t>(i)].vn);
      for (NodeIndex i : base.recorded) row.push_back(states[static_cast<std::size_t>(i)].e);
      for (NodeIndex i : base.recorded) row.push_back(states[static_cast<std::size_t>(i)].p);
    }
    base.times.push_back(t);
    base.rows.push_back(std::move(row));
    if (so.on_sample) so.on_sample(t);
    if (max_abs > so.divergence_limit) {
      diverged = true;
      base.diverged = true;
      base.failure = "state diverged (max |x| = " + format_number(max_abs) + " > " +
                     format_number(so.divergence_limit) + ")";
    }
  }
  // Reports of events whose segment ended without re-converging keep an empty time; a
  // re-convergence found earlier but lost later was reset above.
  base.end_time = base.times.empty() ? 0.0 : base.times.back();
  base.completed = base.failure.empty();
  base.voltage_target = target_;
  const double end = base.end_time;
  std::vector<AgentState> final_states;
  measure(end, final_states);
  for (auto* ob : {&base.voltage, &base.reactive, &base.soc, &base.active})
    ob->final_values.resize(nu_);
  for (std::size_t i = 0; i < nu_; ++i) {
    const AgentState& s = final_states[i];
    base.voltage.final_values[i] = AbstractPlant::output_voltage(m_.agents[i].droop_q, s);
    base.reactive.final_values[i] = s.q;
    base.soc.final_values[i] = s.e;
    base.active.final_values[i] = s.p;
  }
  base.voltage.final_error = tv.last;
  base.reactive.final_error = tq.last;
  base.soc.final_error = te.last;
  base.active.final_error = tp.last;
  base.voltage.settling_time = tv.settled();
  base.reactive.settling_time = tq.settled();
  base.soc.settling_time = te.settled();
  base.active.settling_time = tp.settled();
  if (!base.completed) {
    for (auto* ob : {&base.voltage, &base.reactive, &base.soc, &base.active})
      ob->settling_time.reset();
    for (EventReport& r : result_.events) r.reconverge_time.reset();
  }
  base.steps = static_cast<long>(result_.stats.agent_steps);
  result_.healed = topology_.strongly_connected;
  return std::move(result_);
}

}  // namespace

AgentSimulationResult simulate_agents(const ClosedLoopModel& model, std::span<const double> x0,
                                      const AgentSimulationOptions& options) {
  options.validate(model);
  if (x0.size() != model.state_size())
    throw InputError(
        fmt::format("initial state has {} entries, expected {}", x0.size(), model.state_size()));
  Fleet fleet(model, x0, options);
  return fleet.run();
}

}  // namespace perron::sim
