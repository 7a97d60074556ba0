#include "perron/report.hpp"

#include <charconv>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>

#include "perron/error.hpp"

namespace perron {

namespace {

void append_number(std::string& out, double v) {
  char buf[32];
  auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  out.append(buf, end);
}

nlohmann::json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

nlohmann::json values(std::span<const double> v) {
  nlohmann::json a = nlohmann::json::array();
  for (double x : v) a.push_back(number_or_null(x));
  return a;
}

nlohmann::json optional_number(const std::optional<double>& v) {
  return v && std::isfinite(*v) ? nlohmann::json(*v) : nlohmann::json();
}

nlohmann::json objective(const ObjectiveSummary& o, const char* measure_name) {
  nlohmann::json j;
  j["final"] = values(o.final_values);
  j[measure_name] = number_or_null(o.final_error);
  j["settling_time"] = optional_number(o.settling_time);
  return j;
}

}  // namespace

std::string timeseries_csv(const ClosedLoopModel& model, const SimulationResult& result) {
  std::string out = "time";
  for (const char* q : {"V", "Q", "Vn", "E", "P"}) {
    for (NodeIndex i : result.recorded) out += std::string(",") + q + "[" + model.graph.id(i) + "]";
  }
  out += '\n';
  out.reserve(out.size() + result.rows.size() * (1 + 5 * result.recorded.size()) * 22);
  for (std::size_t r = 0; r < result.rows.size(); ++r) {
    append_number(out, result.times[r]);
    for (double v : result.rows[r]) {
      out += ',';
      append_number(out, v);
    }
    out += '\n';
  }
  return out;
}

std::string summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                         const SimulationResult& result, const ModelStability& st) {
  using nlohmann::json;
  json j;
  j["scenario"] = scenario.name;
  j["agents"] = model.graph.ids();
  j["reference_voltage"] = scenario.reference_voltage;
  j["spectral_radius"] = model.spectral_radius;
  j["eigenvalue"] = model.voltage_design.eigenvalue;
  json events = json::array();
  for (const auto& e : scenario.events) {
    events.push_back({{"time", e.event.time},
                      {"kind", e.event.kind == EventKind::kLoad ? "load" : "reference"},
                      {"agent", e.agent ? json(*e.agent) : json()}});
  }
  j["events"] = events;
  j["settling_tolerance"] = scenario.settling_tolerance;
  json v = objective(result.voltage, "max_abs_error");
  v["target"] = values(result.voltage_target);
  j["voltage"] = v;
  j["reactive_power"] = objective(result.reactive, "sharing_spread");
  j["soc"] = objective(result.soc, "balance_spread");
  j["active_power"] = objective(result.active, "sharing_spread");
  j["soc_within_limits"] = !result.soc_out_of_range.has_value();
  if (result.soc_out_of_range) {
    const auto& x = *result.soc_out_of_range;
    j["soc_out_of_range"] = {
        {"agent", model.graph.id(x.agent)}, {"time", x.time}, {"value", number_or_null(x.value)}};
  }
  json s;
  s["voltage_decay_rate"] = number_or_null(st.voltage.decay_rate);
  s["reactive_decay_rate"] = number_or_null(st.reactive.decay_rate);
  s["soc_decay_rate"] = number_or_null(st.soc.closed_loop.decay_rate);
  s["gain_bound"] = optional_number(st.soc.gain_bound);
  s["gain_ratio"] = number_or_null(st.soc.gain_ratio);
  s["min_power_gain"] = optional_number(st.soc.min_power_gain);
  s["gain_condition_holds"] = st.soc.condition_holds ? json(*st.soc.condition_holds) : json();
  s["spectrum_complete"] =
      st.voltage.complete && st.reactive.complete && st.soc.closed_loop.complete;
  s["spectra_computed"] = st.spectra_computed;
  // The verdict over the three loops: null when the second-order condition is unverified.
  const std::optional<bool> stable = st.verdict();
  s["stable"] = stable ? json(*stable) : json();
  j["stability"] = s;
  j["run"] = {{"completed", result.completed},
              {"diverged", result.diverged},
              {"failure", result.failure},
              {"end_time", result.end_time},
              {"steps", result.steps},
              {"rhs_evaluations", result.rhs_evaluations},
              {"solver_warnings", result.solver_warnings},
              {"solver", scenario.solver.method},
              {"rtol", scenario.solver.rtol},
              {"atol", scenario.solver.atol}};
  return j.dump(2) + "\n";
}

}  // namespace perron
