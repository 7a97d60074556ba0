#include "perron/runtime/agent_process.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>
#include <tuple>

#include "perron/atomic_file.hpp"
#include "perron/comm/agent_controller.hpp"
#include "perron/comm/codec.hpp"
#include "perron/error.hpp"
#include "perron/runtime/modbus_device.hpp"
#include "perron/runtime/wire.hpp"
#include "perron/runtime/zmq_transport.hpp"

namespace perron::runtime {

double steady_seconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void AgentRunOptions::validate() const {
  if (log.empty()) throw InputError("agent log path must not be empty");
  if (duration && !(std::isfinite(*duration) && *duration > 0))
    throw InputError("--duration must be finite and > 0, got " + format_number(*duration));
  if (!(startup_timeout > 0)) throw InputError("startup timeout must be > 0");
}

double quantile(std::vector<double> samples, double p) {
  if (samples.empty()) return 0.0;
  std::sort(samples.begin(), samples.end());
  const auto rank = static_cast<std::size_t>(std::ceil(p * static_cast<double>(samples.size())));
  return samples[std::min(samples.size() - 1, rank == 0 ? 0 : rank - 1)];
}

std::string agent_stats_json(const AgentStats& s) {
  nlohmann::json j;
  j["agent"] = s.id;
  j["periods"] = s.periods;
  j["missed_periods"] = s.missed_periods;
  j["missed_fraction"] =
      s.periods ? double(s.missed_periods) / double(s.periods + s.missed_periods) : 0.0;
  j["messages_received"] = s.latencies.size();
  j["latency_p50"] = quantile(s.latencies, 0.5);
  j["latency_p99"] = quantile(s.latencies, 0.99);
  j["latency_max"] = quantile(s.latencies, 1.0);
  j["max_age_used"] = s.max_age_used;
  std::uint64_t rejected = 0;
  for (const auto& [why, n] : s.rejected) rejected += n;
  j["messages_rejected"] = rejected;
  j["rejected"] = s.rejected;
  j["accepted"] = s.accepted;
  j["rows_installed"] = s.rows_installed;
  j["lock_step_timeouts"] = s.lock_step_timeouts;
  j["sent"] = s.sent;
  j["send_refused"] = s.send_refused;
  j["unauthenticated_handshakes"] = s.unauthenticated;
  j["stopped_by_signal"] = s.stopped_by_signal;
  return j.dump(2) + "\n";
}

namespace {

// This agent's own abstract plant (plant.hpp), advanced exactly over one hold interval: the set
// points ramp sp_k + r (t - t_k) for h, then stay at sp_{k+1}; Q and P follow them, so
//   E(t_k + dt) = E_k - (KP / T) (h P_k + h^2 r_P / 2 + (dt - h) P_{k+1}).
class LocalDevice {
 public:
  LocalDevice(const AgentParameters& a, const ControlGains& g, const AgentState& s0)
      : a_(a), g_(g), s_(s0) {}
  Measurement read() const { return AbstractPlant::measure(a_.droop_q, s_); }
  SetPoints set_points() const { return {s_.vn, s_.q, s_.p}; }
  void advance(const SetPoints& next, const SetPointRates& r, double h, double dt) {
    s_.e -= a_.inv_capacity / g_.time_scale * (h * s_.p + 0.5 * h * h * r.p + (dt - h) * next.p);
    s_.vn = next.vn;
    s_.q = next.q;
    s_.p = next.p;
  }
  void pick_up_load(double dP, double dQ) { AbstractPlant::pick_up_load(s_, dP, dQ); }
  const AgentState& state() const { return s_; }

 private:
  AgentParameters a_;
  ControlGains g_;
  AgentState s_;
};

struct Pending {
  AgentMessage message;
  double arrival = 0.0;
};

}  // namespace

AgentStats run_agent(const Fleet& fleet, NodeIndex id, const AgentRunOptions& options,
                     const std::atomic<bool>& stop) {
  options.validate();
  const Scenario& sc = fleet.scenario;
  const auto n = static_cast<NodeIndex>(sc.agents.size());
  if (id < 0 || id >= n) throw InputError("agent index out of range");
  const ClosedLoopModel model = scenario_model(sc);
  const Graph& graph = model.graph;
  const double h = fleet.runtime.period;
  const double duration = options.duration.value_or(fleet.duration());
  const auto last_step = static_cast<std::uint64_t>(std::llround(std::floor(duration / h + 1e-9)));
  const bool lock_step = fleet.runtime.lock_step;

  AgentStats stats;
  stats.id = sc.agents[id].id;

  // Keys: own pair, in-neighbours' and the designer's public keys (who may send to us),
  // out-neighbours' (whom we authenticate as servers).
  const auto keys = fleet.keys_dir();
  ZmqTransportOptions to;
  to.bind = fleet.endpoint(id);
  to.curve = fleet.runtime.curve;
  to.send_queue = lock_step ? 4096 : 8;
  std::map<std::string, NodeIndex> key_owner;  // public key -> agent (-1: designer)
  std::vector<std::string> public_key(n);
  std::string designer_key;
  if (to.curve) {
    to.own_key = read_key_pair(keys, stats.id);
    designer_key = read_public_key(keys, kDesignerName);
    to.allowed_keys.insert(designer_key);
    key_owner[designer_key] = -1;
    for (NodeIndex j = 0; j < n; ++j) {
      if (j == id) continue;
      public_key[j] = read_public_key(keys, sc.agents[j].id);
      key_owner[public_key[j]] = j;
    }
    for (NodeIndex j : graph.in_neighbours(id)) to.allowed_keys.insert(public_key[j]);
  }
  ZmqTransport transport(to);
  std::ofstream capture;
  if (!options.capture.empty()) {
    capture.open(options.capture, std::ios::binary | std::ios::trunc);
    if (!capture) throw RunFailure("cannot write the capture", options.capture.string());
  }
  const auto send = [&](const std::string& to_endpoint, std::span<const std::uint8_t> bytes) {
    if (capture.is_open()) {
      const auto size = static_cast<std::uint32_t>(bytes.size());
      for (int k = 0; k < 4; ++k) capture.put(static_cast<char>(size >> (8 * k)));
      capture.write(reinterpret_cast<const char*>(bytes.data()), bytes.size());
    }
    return transport.send(to_endpoint, bytes);
  };
  std::vector<NodeIndex> outs;
  for (NodeIndex j = 0; j < n; ++j) {
    for (NodeIndex k : graph.in_neighbours(j))
      if (k == id) outs.push_back(j);
  }
  std::vector<std::string> out_endpoint;
  for (NodeIndex j : outs) {
    out_endpoint.push_back(fleet.endpoint(j));
    transport.add_peer(out_endpoint.back(), public_key[j]);
  }
  const std::string designer_endpoint = fleet.endpoint(-1);
  transport.add_peer(designer_endpoint, designer_key);
  std::vector<bool> is_in(n, false);
  for (NodeIndex j : graph.in_neighbours(id)) is_in[j] = true;

  // Initial state: the scenario's (V(0) = v0).
  const AgentSpec& spec = sc.agents[id];
  const AgentParameters& params = model.agents[id];
  AgentState s0{AbstractPlant::voltage_setpoint(params.droop_q, spec.v0, spec.q0), spec.q0,
                spec.soc0, spec.p0};
  LocalDevice device(params, model.gains, s0);
  // The Modbus device, when the fleet says so: it owns the plant (load events are the plant's),
  // and an agent that (re)starts continues from the set points the device holds.
  std::unique_ptr<ModbusDevice> modbus;
  SetPoints initial = device.set_points();
  if (fleet.runtime.device == RuntimeOptions::DeviceKind::kModbus) {
    ModbusDeviceOptions mo;
    std::tie(mo.host, mo.port) = fleet.device_address(id);
    mo.timeout = std::max(5.0, lock_step ? options.startup_timeout : 5.0);
    modbus = std::make_unique<ModbusDevice>(mo);
    if (auto sp = modbus->read_set_points()) initial = *sp;
  }
  comm::AgentControllerOptions co;
  co.period = h;
  co.mailbox.staleness_timeout = fleet.mailbox_staleness();
  // Real time: sequences continue from the wall clock in microseconds, so that a restarted
  // agent's messages are above its old ones even when no designer tells its neighbours of the
  // restart (the incarnation in the rows covers the case of a wall clock stepped back).
  // Lock-step numbers steps from 0 (message of step k = sequence k + 1): its waits rely on it.
  if (!lock_step)
    co.sequence_start =
        static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::microseconds>(
                                       std::chrono::system_clock::now().time_since_epoch())
                                       .count());
  comm::WeightRow empty_row;
  empty_row.receiver = id;
  comm::AgentController controller(id, params, model.gains, empty_row, initial, co);

  std::random_device entropy;
  const std::uint32_t incarnation = entropy() | 1u;
  std::uint64_t announce_sequence = 0;
  const auto announce = [&](Announcement::Kind kind) {
    Announcement a{kind, id, incarnation, ++announce_sequence, steady_seconds()};
    const auto bytes = encode_announcement(a);
    send(designer_endpoint, bytes);
  };

  std::uint64_t revision = 0;
  bool have_row = false;
  std::map<NodeIndex, std::uint32_t> known_incarnation;
  std::map<NodeIndex, std::deque<Pending>> pending;  // lock-step: messages of later steps
  std::uint64_t step = 0;                            // k of the step about to run
  std::vector<ReceivedBytes> inbox;
  const auto reject = [&](const std::string& why) { ++stats.rejected[why]; };

  const auto deliver = [&](const AgentMessage& m, double arrival) {
    const comm::Acceptance a = controller.deliver(m, arrival);
    switch (a) {
      case comm::Acceptance::kAccepted:
        ++stats.accepted;
        break;
      case comm::Acceptance::kReplayed:
        reject("replayed");
        break;
      case comm::Acceptance::kOutOfOrder:
        reject("out_of_order");
        break;
      case comm::Acceptance::kInvalid:
        reject("invalid");
        break;
    }
  };
  // Announcements go out from every receive, i.e. also while the agent waits (for its first row,
  // a neighbour's connection or a lock-step neighbour): a waiting agent is not a gone one.
  double next_announce = 0.0;
  const auto receive = [&] {
    inbox.clear();
    transport.poll(inbox);
    const double now = steady_seconds();
    if (now >= next_announce) {
      announce(Announcement::kAlive);
      next_announce = now + fleet.runtime.announce_interval;
    }
    for (const ReceivedBytes& r : inbox) {
      const auto owner = key_owner.find(r.peer);
      switch (message_kind(r.bytes)) {
        case MessageKind::kRow: {
          std::string why;
          auto row = decode_row(r.bytes, &why);
          if (!row) {
            reject("row_malformed");
            break;
          }
          if (to.curve && (owner == key_owner.end() || owner->second != -1)) {
            reject("row_not_from_designer");
            break;
          }
          if (row->row.receiver != id) {
            reject("row_for_another_agent");
            break;
          }
          if (have_row && row->revision <= revision) break;  // an older or repeated design
          for (std::size_t k = 0; k < row->row.entries.size(); ++k) {
            const NodeIndex j = row->row.entries[k].sender;
            const auto it = known_incarnation.find(j);
            if (it != known_incarnation.end() && it->second != row->incarnations[k]) {
              controller.mailbox().forget(j);  // j restarted: its sequence starts again
              pending.erase(j);
            }
            known_incarnation[j] = row->incarnations[k];
          }
          controller.set_row(std::move(row->row));
          revision = row->revision;
          have_row = true;
          ++stats.rows_installed;
          break;
        }
        case MessageKind::kAgent: {
          const comm::DecodeResult d = comm::decode(r.bytes);
          if (!d.ok()) {
            reject(comm::to_string(d.status));
            break;
          }
          const NodeIndex j = d.message.stamp.sender;
          if (j < 0 || j >= n || !is_in[j]) {
            reject("not_an_in_neighbour");
            break;
          }
          if (to.curve && (owner == key_owner.end() || owner->second != j)) {
            reject("sender_key_mismatch");
            break;
          }
          stats.latencies.push_back(now - d.message.stamp.send_time);
          if (lock_step && d.message.stamp.sequence > step + 1)
            pending[j].push_back({d.message, now});
          else
            deliver(d.message, now);
          break;
        }
        default:
          reject("unknown_kind");
          break;
      }
    }
  };

  // Wait for the first row (the designer may start after us), announcing meanwhile.
  {
    const double until = steady_seconds() + options.startup_timeout;
    while (!have_row && !stop.load()) {
      const double now = steady_seconds();
      if (now > until)
        throw RunFailure(fmt::format(
            "agent {}: no weight row from the designer at {} within {:g} s", printable(stats.id),
            printable(designer_endpoint), options.startup_timeout));
      if (now >= next_announce) {
        announce(Announcement::kAlive);
        next_announce = now + fleet.runtime.announce_interval;
      }
      transport.wait(0.02);
      receive();
    }
  }

  // The state before the first step, as sequence 0, sent to every out-neighbour until its
  // connection is up: in real time the neighbours' first step then finds it in the mailbox
  // instead of empty averages (as if every neighbour had reported zeros), and the connections
  // exist before the first deadline.
  {
    AgentMessage m0 =
        make_message(params, model.gains, modbus ? modbus->read().measurement : device.read());
    m0.stamp = MessageStamp{id, co.sequence_start, steady_seconds()};
    const comm::EncodedMessage bytes = comm::encode(m0);
    const double until = steady_seconds() + options.startup_timeout;
    for (const std::string& ep : out_endpoint) {
      // The out-neighbour may not have bound yet: retry until its connection is up.
      while (!send(ep, bytes) && steady_seconds() < until && !stop.load()) {
        transport.wait(0.005);
        receive();
      }
    }
  }

  std::ofstream log(options.log, std::ios::trunc);
  if (!log) throw RunFailure("cannot write the agent log", options.log.string());
  log << "k,time,V,Q,Vn,E,P,used,missing,max_age,revision\n";

  // Events of this agent (load) and of every leader (reference), applied at the first step
  // whose plant time t_k = k h reaches them.
  std::vector<const EventSpec*> events;
  for (const EventSpec& e : sc.events) {
    const bool mine = e.event.kind == EventKind::kLoad
                          ? e.event.agent == id
                          : (e.event.agent < 0 ? params.pinning_gain > 0 : e.event.agent == id);
    if (mine) events.push_back(&e);
  }
  std::size_t next_event = 0;

  const double t0 = options.start_time.value_or(steady_seconds());
  std::vector<bool> absent(n, false);  // lock-step: timed out, not waited for until it speaks
  const auto deadline_of = [&](std::uint64_t k) { return t0 + static_cast<double>(k) * h; };

  while (step <= last_step && !stop.load()) {
    // Real time: serve the socket until the deadline of this step; deadlines already past are
    // missed periods, skipped with the set points held.
    if (!lock_step) {
      for (;;) {
        receive();
        const double left = deadline_of(step) - steady_seconds();
        if (left <= 0 || stop.load()) break;
        if (left < 1e-3)
          std::this_thread::sleep_for(std::chrono::duration<double>(left));
        else
          transport.wait(left - 5e-4);
      }
      const double late = steady_seconds() - deadline_of(step);
      if (late > h) {
        const auto skip = static_cast<std::uint64_t>(std::floor(late / h));
        stats.missed_periods += skip;
        step += skip;
        if (!modbus)
          device.advance(device.set_points(), SetPointRates{}, 0.0, static_cast<double>(skip) * h);
        if (step > last_step) break;
      }
    }
    if (stop.load()) break;
    double t = static_cast<double>(step) * h;
    const double now = steady_seconds();
    while (!modbus && next_event < events.size() &&
           events[next_event]->event.time <= t + 1e-9 * h) {
      const Event& e = events[next_event++]->event;
      if (e.kind == EventKind::kLoad) {
        device.pick_up_load(e.dP, e.dQ);
        controller.reset_set_points(device.set_points(), now);
      } else {
        controller.set_reference(e.value);
      }
    }
    // Publish y_k first: the message step() will return (make_message of the same y_k, the
    // next sequence, this send time), so that in lock-step every agent's step k uses its
    // neighbours' y_k: x_{k+1} = x_k + h f(x_k), the forward-Euler sampled system, which keeps
    // the consensus loops' invariants u^T x exactly (a one-period delay would shift them by
    // O(h k) at every jump). With the rate r_k held over [t_k, t_k+1) (LocalDevice::advance):
    //   sp_{k+1} = sp_k + h r_k,   E_{k+1} = E_k - (KP/T) (h P_k + h^2 r_P,k / 2),
    // the ZOH system of docs/theory.md 9.1 that `perron analyze` certifies and that the
    // agent-level simulator runs over ideal links (tests/runtime_launch_test.py: equal).
    Measurement y;
    std::uint64_t device_step = 0;
    if (modbus) {
      const DeviceReading r = modbus->read();  // lock-step: blocks until the plant's step k
      y = r.measurement;
      device_step = r.step;
      t = r.plant_time;
    } else {
      y = device.read();
    }
    AgentMessage mine = make_message(params, model.gains, y);
    mine.stamp = MessageStamp{id, controller.sequence() + 1, now};
    const comm::EncodedMessage bytes = comm::encode(mine);
    for (const std::string& ep : out_endpoint) {
      if (send(ep, bytes))
        ++stats.sent;
      else
        ++stats.send_refused;
    }
    if (lock_step) {
      // Wait for every row sender's message of step k (sequence k + 1).
      const std::uint64_t need = step + 1;
      const auto release = [&] {
        for (auto& [j, q] : pending) {
          while (!q.empty() && q.front().message.stamp.sequence <= need) {
            deliver(q.front().message, q.front().arrival);
            q.pop_front();
          }
        }
      };
      receive();
      release();
      const double until = steady_seconds() +
                           (step == 0 ? options.startup_timeout : fleet.runtime.lock_step_timeout);
      for (;;) {
        bool ready = true;
        for (const comm::SenderWeight& w : controller.row().entries) {
          const comm::HeldMessage* held = controller.mailbox().latest(w.sender);
          const bool has = held && held->message.stamp.sequence >= need;
          if (has) absent[w.sender] = false;
          if (!has && !absent[w.sender]) ready = false;
        }
        if (ready || stop.load()) break;
        if (steady_seconds() > until) {
          for (const comm::SenderWeight& w : controller.row().entries) {
            const comm::HeldMessage* held = controller.mailbox().latest(w.sender);
            if (!(held && held->message.stamp.sequence >= need)) absent[w.sender] = true;
          }
          ++stats.lock_step_timeouts;
          break;
        }
        transport.wait(0.01);
        receive();
        release();
      }
      if (stop.load()) break;
    }
    const comm::ControllerStep out = controller.step(y, now);
    // Logged: x_k (Vn by the droop, V = Vn - KQ Q, so that both devices log the same state).
    const AgentState s =
        modbus
            ? AgentState{AbstractPlant::voltage_setpoint(params.droop_q, y.v, y.q), y.q, y.soc, y.p}
            : device.state();
    log << step << ',' << format_number(t) << ',' << format_number(y.v) << ',' << format_number(s.q)
        << ',' << format_number(s.vn) << ',' << format_number(s.e) << ',' << format_number(s.p)
        << ',' << out.averages.used << ',' << out.averages.missing << ','
        << format_number(out.averages.max_age) << ',' << revision << '\n';
    stats.max_age_used = std::max(stats.max_age_used, out.averages.max_age);
    ++stats.periods;
    if (modbus)
      modbus->write(controller.set_points(), device_step);
    else
      device.advance(controller.set_points(), out.rates, h, h);
    if (steady_seconds() >= next_announce) {
      announce(Announcement::kAlive);
      next_announce = steady_seconds() + fleet.runtime.announce_interval;
    }
    if (step % 100 == 0) log.flush();
    ++step;
  }
  stats.stopped_by_signal = stop.load();
  announce(Announcement::kLeaving);
  log.flush();
  const TransportCounters c = transport.counters();
  stats.unauthenticated = c.unauthenticated;
  if (c.malformed) stats.rejected["transport_malformed"] += c.malformed;
  if (c.oversized) stats.rejected["transport_oversized"] += c.oversized;
  // Give the leaving announcement a moment to go out (linger is 0).
  transport.wait(0.02);
  std::filesystem::path json = options.log;
  json.replace_extension(".json");
  write_file_atomic(json, agent_stats_json(stats));
  return stats;
}

}  // namespace perron::runtime
