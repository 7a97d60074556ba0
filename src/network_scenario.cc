// `perron simulate` on the network plant (network/scenario_run.hpp).
#include <charconv>
#include <cmath>
#include <nlohmann/json.hpp>

#include "perron/error.hpp"
#include "perron/network/scenario_run.hpp"
#include "perron/report.hpp"

namespace perron::network {

namespace {

void append_number(std::string& out, double v) {
  char buf[32];
  auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  out.append(buf, end);
}

nlohmann::json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

nlohmann::json numbers(const std::vector<double>& v) {
  nlohmann::json a = nlohmann::json::array();
  for (const double x : v) a.push_back(number_or_null(x));
  return a;
}

}  // namespace

NetworkSimulationResult run_network_scenario(const Scenario& scenario, const ClosedLoopModel& model,
                                             const SimulationOptions& options) {
  if (scenario.plant != PlantModel::kNetwork || !scenario.network) {
    throw InputError("the scenario has no network ([plant] model = \"network\")", scenario.file);
  }
  const Network net(*scenario.network);
  NetworkPlantOptions plant = scenario.network->plant;
  plant.secondary = scenario.secondary;
  const NetworkPlantEquations eqs(net, model, plant);
  std::vector<double> soc(static_cast<std::size_t>(model.num_agents()));
  for (NodeIndex i = 0; i < model.num_agents(); ++i) {
    const auto& id = model.graph.id(i);
    for (const AgentSpec& a : scenario.agents)
      if (a.id == id) soc[static_cast<std::size_t>(i)] = a.soc0;
  }
  bool from_power_flow = false;
  const std::vector<double> y0 = eqs.initial_state(soc, &from_power_flow);
  NetworkSimulationOptions o;
  o.simulation = options;
  return simulate_network(eqs, y0, o);
}

std::string network_timeseries_csv(const ClosedLoopModel& model,
                                   const NetworkSimulationResult& result) {
  const SimulationResult& base = result.base;
  std::string abstract = timeseries_csv(model, base);
  // Append the network's columns to every line of the abstract plant's table.
  std::string out;
  out.reserve(abstract.size() + base.times.size() * (base.recorded.size() + 2) * 22);
  std::size_t row = 0, begin = 0;
  while (begin < abstract.size()) {
    const std::size_t end = abstract.find('\n', begin);
    out.append(abstract, begin, end - begin);
    if (row == 0) {
      for (const NodeIndex i : base.recorded) out += ",f[" + model.graph.id(i) + "]";
      out += ",losses,power_balance_error";
    } else {
      const std::size_t r = row - 1;
      for (const double f : result.frequency_hz[r]) {
        out += ',';
        append_number(out, f);
      }
      out += ',';
      append_number(out, result.losses_w[r]);
      out += ',';
      append_number(out, result.balance_error_w[r]);
    }
    out += '\n';
    ++row;
    begin = end + 1;
  }
  return out;
}

std::string network_summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                                 const NetworkSimulationResult& result,
                                 const ModelStability& stability) {
  using nlohmann::json;
  json j = json::parse(summary_json(scenario, model, result.base, stability));
  const network::NetworkSpec& spec = *scenario.network;
  j["plant"] = "network";
  j["secondary"] = scenario.secondary;
  j["frequency"] = {
      {"nominal_hz", spec.frequency_hz},
      {"final_hz", numbers(result.frequency.final_hz)},
      {"max_deviation_hz", numbers(result.frequency.max_deviation_hz)},
      {"final_max_deviation_hz", number_or_null(result.frequency.final_max_deviation_hz)},
      {"settling_time",
       result.frequency.settling_time ? json(*result.frequency.settling_time) : json()}};
  j["power_balance_max_error"] = number_or_null(result.power_balance_max_error_w);
  // The set points at the end: every rate tends to 0 (theory 10.4), limits applied.
  j["setpoints"] = {{"priority_voltage", spec.plant.priority_voltage},
                    {"final_max_rate", number_or_null(result.final_setpoint_rate)},
                    {"final_max_restoration_rate", number_or_null(result.final_restoration_rate)}};
  j["losses"] = {{"p", number_or_null(result.final_losses_w)},
                 {"q", number_or_null(result.final_losses_var)}};
  if (spec.mode == NetworkMode::kGridConnected) {
    j["slack"] = {{"p", number_or_null(result.final_slack_w)},
                  {"q", number_or_null(result.final_slack_var)}};
  }
  // Which of the paper's objectives hold at the end, and by how much.
  const double tol = scenario.settling_tolerance;
  const SimulationResult& b = result.base;
  const auto holds = [&](double measure) { return std::isfinite(measure) && measure <= tol; };
  double ratio_error = 0.0;
  for (const double r : result.voltage_ratio)
    ratio_error = std::max(ratio_error, std::abs(r - 1.0));
  json objectives;
  objectives["voltage"] = {{"holds", holds(b.voltage.final_error)},
                           {"max_abs_error", number_or_null(b.voltage.final_error)},
                           {"ratio", numbers(result.voltage_ratio)},
                           {"max_ratio_error", number_or_null(ratio_error)}};
  objectives["reactive_sharing"] = {{"holds", holds(b.reactive.final_error)},
                                    {"spread", number_or_null(b.reactive.final_error)}};
  objectives["active_sharing"] = {{"holds", holds(b.active.final_error)},
                                  {"spread", number_or_null(b.active.final_error)}};
  objectives["soc_balance"] = {{"holds", holds(b.soc.final_error)},
                               {"spread", number_or_null(b.soc.final_error)}};
  objectives["frequency"] = {
      {"holds", holds(result.frequency.final_max_deviation_hz / spec.frequency_hz)},
      {"max_deviation_pu",
       number_or_null(result.frequency.final_max_deviation_hz / spec.frequency_hz)}};
  objectives["tolerance"] = tol;
  j["objectives"] = objectives;
  j["run"]["solver"] = "ida-bdf-klu";
  j["run"]["jacobian_evaluations"] = result.jacobian_evaluations;
  return j.dump(2) + "\n";
}

}  // namespace perron::network
