// perron powerflow: the steady state of a network on its own, from a MATPOWER case file (.m) or
// the network tables of a scenario file (.toml). Grid-connected: the slack bus is the stiff
// source at the point of common coupling. Islanded: the droop equilibrium with secondary
// control off (the inverters at their own set points, the frequency an unknown). Prints the
// JSON contract of issue 7 in SI units (V, W, var, Hz). A power flow that does not converge is
// a result ("converged": false with the reason, exit 0); bad input is an InputError (exit 2).
#include "perron/network/powerflow.hpp"

#include <fmt/core.h>

#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "cli.hpp"
#include "perron/error.hpp"
#include "perron/network/matpower.hpp"
#include "perron/scenario.hpp"

namespace perron::cli {

namespace {

using nlohmann::json;

struct PowerFlowArgs {
  std::string input;
  std::string units;  // empty: not declared
  std::string format = "json";
  double frequency_hz = 60.0;
  bool frequency_given = false;
};

int run_powerflow(const PowerFlowArgs& args) {
  const auto ends_with = [&](std::string_view suffix) {
    return args.input.size() >= suffix.size() &&
           args.input.compare(args.input.size() - suffix.size(), suffix.size(), suffix) == 0;
  };
  std::optional<network::Network> parsed;
  if (ends_with(".m")) {
    network::MatpowerOptions options;
    if (!args.units.empty()) options.units = network::parse_matpower_units(args.units);
    options.frequency_hz = args.frequency_hz;
    parsed.emplace(network::read_matpower(args.input, options));
  } else if (ends_with(".toml")) {
    // The scenario states its own units and frequency.
    if (!args.units.empty() || args.frequency_given)
      throw InputError(
          "--units and --frequency are for .m case files; a scenario sets "
          "[network] units and frequency",
          args.input);
    const Scenario scenario = load_scenario(args.input);
    if (!scenario.network)
      throw InputError("the scenario has no [network] table: nothing to solve", args.input);
    parsed.emplace(*scenario.network);
  } else {
    throw InputError("powerflow reads a MATPOWER case file (.m) or a scenario file (.toml)",
                     args.input);
  }
  const network::Network& net = *parsed;
  const network::PowerFlowResult r = network::solve_power_flow(net);
  json buses = json::array();
  for (const auto& b : r.buses) {
    buses.push_back({{"id", b.id},
                     {"vm", finite_or_null(b.vm)},
                     {"vm_pu", finite_or_null(b.vm_pu)},
                     {"va_deg", finite_or_null(b.va_deg)}});
  }
  json inverters = json::array();
  for (const auto& v : r.inverters) {
    inverters.push_back({{"agent", v.agent},
                         {"bus", v.bus},
                         {"p", finite_or_null(v.p)},
                         {"q", finite_or_null(v.q)},
                         {"internal_voltage", finite_or_null(v.internal_voltage)}});
  }
  const auto pq = [&](const network::PowerPQ& s) {
    return r.converged ? json{{"p", finite_or_null(s.p)}, {"q", finite_or_null(s.q)}} : json();
  };
  const bool grid = net.mode() == network::NetworkMode::kGridConnected;
  json j = {{"converged", r.converged},
            {"iterations", r.iterations},
            {"mode", grid ? "grid-connected" : "islanded"},
            {"frequency_hz", r.converged ? finite_or_null(r.frequency_hz) : json()},
            {"buses", buses},
            {"inverters", inverters},
            {"losses", pq(r.losses)},
            {"max_mismatch_pu", r.converged ? finite_or_null(r.max_mismatch) : json()}};
  if (grid) j["slack"] = pq(r.slack);
  if (!r.converged) j["reason"] = r.reason;
  write_stdout(j.dump(2) + "\n");
  return 0;
}

}  // namespace

Runner add_powerflow(CLI::App& app) {
  auto args = std::make_shared<PowerFlowArgs>();
  auto* cmd = app.add_subcommand(
      "powerflow",
      "Steady state (AC power flow) of a network: MATPOWER case file (.m) or scenario (.toml)");
  cmd->add_option("input", args->input,
                  "MATPOWER case file (.m) or scenario file with a [network] table (.toml)")
      ->required();
  cmd->add_option("--units", args->units,
                  "Units of the case file's data: pu (MATPOWER's) or ohm-kw (r, x in ohm, "
                  "loads in kW/kvar, as case33bw.m); required if the file converts units in code")
      ->check(CLI::IsMember({"pu", "ohm-kw"}));
  cmd->add_option("--format", args->format, "Output format")->check(CLI::IsMember({"json"}));
  cmd->add_option("--frequency", args->frequency_hz,
                  "Nominal frequency, Hz (MATPOWER files carry none; default 60)")
      ->each([args](const std::string&) { args->frequency_given = true; });
  return [cmd, args]() { return *cmd ? run_powerflow(*args) : -1; };
}

}  // namespace perron::cli
