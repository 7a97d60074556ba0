#pragma once
// `perron simulate` on a scenario with [plant] model = "network": the scenario's network spec,
// fleet and events run on the network plant (plant.hpp, simulator.hpp), and the files it writes.
// This header belongs to the perron layer (it reads Scenario), implemented in
// src/network_scenario.cc.
#include <string>

#include "perron/model_stability.hpp"
#include "perron/network/simulator.hpp"
#include "perron/scenario.hpp"

namespace perron::network {

// Runs `scenario` (plant == kNetwork, network set) with `model` = scenario_model(scenario) and
// `options` = scenario_options(...) (record may be changed by the caller). The plant starts at
// the primary-droop power flow of the inverters' set points with SoC_i = soc0 of agent i
// (a flat start when that power flow does not converge); [control] secondary switches the
// secondary loops and DAPI frequency restoration. InputError for a fleet and network that do
// not match (an agent without inverter, ...).
NetworkSimulationResult run_network_scenario(const Scenario& scenario, const ClosedLoopModel& model,
                                             const SimulationOptions& options);

// timeseries.csv: the abstract plant's columns (V, Q, Vn, E, P per recorded agent), then
// f[id] (Hz) per recorded agent, losses (W) and power_balance_error (W).
std::string network_timeseries_csv(const ClosedLoopModel& model,
                                   const NetworkSimulationResult& result);

// summary.json: every key of the abstract plant's summary, plus "plant": "network",
// "frequency" {final_hz, max_deviation_hz, final_max_deviation_hz, settling_time, nominal_hz},
// "power_balance_max_error" (W), "losses" {p (W), q (var)}, "slack" (grid-connected), and
// "objectives": per objective whether it holds at the end (measure <= settling tolerance) and
// by how much (voltage: ratios V_i / (kappa_i V^r_i); reactive/active: the K^Q Q and K^P P
// spreads; soc: the SoC spread).
std::string network_summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                                 const NetworkSimulationResult& result,
                                 const ModelStability& stability);

}  // namespace perron::network
