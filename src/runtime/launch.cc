#include "perron/runtime/launch.hpp"

#include <charconv>
#include <cmath>
#include <nlohmann/json.hpp>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/model_stability.hpp"
#include "perron/report.hpp"
#include "perron/runtime/zmq_transport.hpp"

namespace perron::runtime {

namespace fs = std::filesystem;

std::vector<std::string> ensure_fleet_keys(const Fleet& fleet) {
  std::vector<std::string> names = {kDesignerName}, written;
  for (const AgentSpec& a : fleet.scenario.agents) names.push_back(a.id);
  for (const std::string& name : names) {
    if (fs::exists(fleet.keys_dir() / (name + ".secret"))) continue;
    write_key_pair(fleet.keys_dir(), name, generate_curve_keypair());
    written.push_back(name);
  }
  return written;
}

namespace {

struct LogRow {
  double t;
  double v, q, vn, e, p;
};

std::vector<LogRow> read_log(const fs::path& path) {
  const std::string text = read_file(path);
  std::vector<LogRow> rows;
  std::size_t begin = text.find('\n');
  if (begin == std::string::npos) return rows;
  ++begin;
  while (begin < text.size()) {
    std::size_t end = text.find('\n', begin);
    if (end == std::string::npos) break;  // a last line being written (killed agent)
    double f[7] = {};
    const char* c = text.data() + begin;
    const char* stop = text.data() + end;
    bool ok = true;
    for (int k = 0; k < 7 && ok; ++k) {
      auto r = std::from_chars(c, stop, f[k]);
      ok = r.ec == std::errc();
      c = r.ptr + 1;
    }
    if (ok) rows.push_back({f[1], f[2], f[3], f[4], f[5], f[6]});
    begin = end + 1;
  }
  return rows;
}

}  // namespace

MergedRun merge_agent_logs(const Fleet& fleet, const fs::path& log_dir) {
  const Scenario& sc = fleet.scenario;
  const ClosedLoopModel model = scenario_model(sc);
  const auto n = static_cast<std::size_t>(model.num_agents());
  std::vector<std::vector<LogRow>> logs(n);
  nlohmann::json runtime = nlohmann::json::object();
  for (std::size_t i = 0; i < n; ++i) {
    const fs::path csv = log_dir / ("agent-" + sc.agents[i].id + ".csv");
    if (!fs::exists(csv)) throw RunFailure("agent log missing", csv.string());
    logs[i] = read_log(csv);
    if (logs[i].empty()) throw RunFailure("agent log has no rows", csv.string());
    fs::path json = csv;
    json.replace_extension(".json");
    if (fs::exists(json)) runtime[sc.agents[i].id] = nlohmann::json::parse(read_file(json));
  }
  SimulationResult result;
  for (std::size_t i = 0; i < n; ++i) result.recorded.push_back(static_cast<NodeIndex>(i));
  const double h = fleet.runtime.period;
  const double duration = fleet.duration();
  std::vector<double> grid = output_grid(duration, std::max(sc.output_interval, h));
  std::vector<std::size_t> at(n, 0);
  std::vector<double> last_state(4 * n);
  // The objectives on the grid (the simulator's measures), and the settling time after the
  // last event: the first grid time from which the measure stays within the tolerance.
  double last_event = 0.0;
  for (const EventSpec& e : sc.events) last_event = std::max(last_event, e.event.time);
  std::vector<double> refs = model_references(model);
  for (const EventSpec& e : sc.events)
    if (e.event.kind == EventKind::kReference)
      for (std::size_t i = 0; i < n; ++i)
        if ((e.event.agent < 0 && model.agents[i].pinning_gain > 0) ||
            e.event.agent == static_cast<NodeIndex>(i))
          refs[i] = e.event.value;
  const std::vector<double> target = voltage_equilibrium(model, refs);
  result.voltage_target = target;
  std::optional<double> settle[4];
  bool inside[4] = {false, false, false, false};
  double measure[4] = {};
  for (const double t : grid) {
    bool all = true;
    for (std::size_t i = 0; i < n; ++i) {
      while (at[i] + 1 < logs[i].size() && logs[i][at[i] + 1].t <= t + 1e-9 * h) ++at[i];
      all = all && logs[i][at[i]].t <= t + 1e-9 * h;
    }
    if (!all) continue;
    std::vector<double> row(5 * n);
    double kq_lo = INFINITY, kq_hi = -INFINITY, e_lo = INFINITY, e_hi = -INFINITY, kp_lo = INFINITY,
           kp_hi = -INFINITY, v_err = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      const LogRow& r = logs[i][at[i]];
      row[i] = r.v, row[n + i] = r.q, row[2 * n + i] = r.vn, row[3 * n + i] = r.e,
      row[4 * n + i] = r.p;
      const AgentParameters& a = model.agents[i];
      v_err = std::max(v_err, std::abs(r.v - target[i]));
      kq_lo = std::min(kq_lo, a.droop_q * r.q), kq_hi = std::max(kq_hi, a.droop_q * r.q);
      e_lo = std::min(e_lo, r.e), e_hi = std::max(e_hi, r.e);
      kp_lo = std::min(kp_lo, a.inv_capacity * r.p), kp_hi = std::max(kp_hi, a.inv_capacity * r.p);
      last_state[i] = r.v, last_state[n + i] = r.q, last_state[2 * n + i] = r.e,
      last_state[3 * n + i] = r.p;
    }
    measure[0] = v_err, measure[1] = kq_hi - kq_lo, measure[2] = e_hi - e_lo,
    measure[3] = kp_hi - kp_lo;
    for (int m = 0; m < 4; ++m) {
      if (t + 1e-12 < last_event) continue;
      if (measure[m] <= sc.settling_tolerance) {
        if (!inside[m]) settle[m] = t;
        inside[m] = true;
      } else {
        inside[m] = false;
        settle[m].reset();
      }
    }
    result.times.push_back(t);
    result.rows.push_back(std::move(row));
  }
  if (result.times.empty()) throw RunFailure("agent logs share no time", log_dir.string());
  ObjectiveSummary* o[4] = {&result.voltage, &result.reactive, &result.soc, &result.active};
  for (int m = 0; m < 4; ++m) {
    o[m]->final_values.assign(last_state.begin() + m * n, last_state.begin() + (m + 1) * n);
    o[m]->final_error = measure[m];
    o[m]->settling_time = settle[m];
  }
  result.completed = result.times.back() >= duration - 1e-9 * duration - h;
  result.end_time = result.times.back();
  if (!result.completed) result.failure = "the agents stopped before the end of the horizon";
  const ModelStability stability = analyze_model(model);
  MergedRun merged;
  merged.timeseries = timeseries_csv(model, result);
  nlohmann::json summary = nlohmann::json::parse(summary_json(sc, model, result, stability));
  summary["run"]["solver"] = "perron launch (agent processes)";
  summary["run"]["period"] = h;
  summary["run"]["lock_step"] = fleet.runtime.lock_step;
  summary["runtime"] = runtime;
  merged.summary = summary.dump(2) + "\n";
  return merged;
}

}  // namespace perron::runtime
