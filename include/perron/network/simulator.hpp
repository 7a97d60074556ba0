#pragma once
// Simulation of the network plant (plant.hpp) under perron's secondary control: SUNDIALS IDA
// (variable-order BDF for the stiff index-1 DAE: SoC moves in hours, voltages settle in
// seconds) with the sparse KLU direct solver on the analytic Jacobian, integrated between
// events and sampled on the simulator's output grid (simulator.hpp: output_grid, events,
// SimulationResult and its objectives). docs/theory.md section 10.
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "perron/network/plant.hpp"
#include "perron/simulator.hpp"

namespace perron::network {

struct NetworkSimulationOptions {
  // duration, output_interval, settling_tolerance, solver.rtol/atol/max_steps, events (load:
  // a constant-power step dP + j dQ, p.u. of the base power, at the agent's inverter bus;
  // reference: leaders' V^r), record, record_none, on_sample, divergence_limit. The solver's
  // method/controller/error_bias are ARKODE's and are not used here.
  SimulationOptions simulation;
  void validate(NodeIndex num_agents) const { simulation.validate(num_agents); }
};

struct FrequencySummary {
  std::vector<double> final_hz;          // per agent
  std::vector<double> max_deviation_hz;  // per agent, max_t |f_i - f_0| over the samples
  double final_max_deviation_hz = 0.0;   // max_i |f_i - f_0| at the end
  // First grid time after the last event from which max_i |omega_i - 1| <= settling tolerance
  // (p.u.) holds to the end; empty if never.
  std::optional<double> settling_time;
};

struct NetworkSimulationResult {
  // Traces on the output grid, columns V, Q, Vn (the EMF offset u), E, P of the recorded agents as
  // for the abstract plant: V = |V| at the inverter's bus, Q and P the filtered measurements the
  // law reads, Vn the no-load set point, E the SoC. Objectives as there: max_i |V_i - V*_i|,
  // spreads of KQ_i Q_i, SoC_i and KP_i P_i.
  SimulationResult base;
  std::vector<std::vector<double>> frequency_hz;  // per sample, per recorded agent
  std::vector<double> losses_w;                   // per sample, active losses
  std::vector<double> balance_error_w;  // per sample: sum P_inv + P_slack - P_load - P_loss
  FrequencySummary frequency;
  double power_balance_max_error_w = 0.0;  // max over samples of |balance_error_w|
  double max_kcl_residual_pu = 0.0;        // max over samples of the algebraic rows
  double final_losses_w = 0.0, final_losses_var = 0.0;
  double final_slack_w = 0.0, final_slack_var = 0.0;
  // At the end: V_i / (kappa_i V^r_i) per agent.
  std::vector<double> voltage_ratio;
  std::vector<double> final_state;  // y at the end (plant.hpp layout)
  // max_i |u_i'|, |p_set_i'| and |rho_i'| at the end (p.u./s; limits applied).
  double final_setpoint_rate = 0.0, final_restoration_rate = 0.0;
  long jacobian_evaluations = 0;
};

// Runs from y0 (size eqs.size(); the algebraic part is a guess, made consistent by IDACalcIC).
// `eqs` is copied: events change the copy's loads and references. Numerical failure is in
// result.base.failure; input errors throw InputError.
NetworkSimulationResult simulate_network(NetworkPlantEquations eqs, std::span<const double> y0,
                                         const NetworkSimulationOptions& options);

}  // namespace perron::network
