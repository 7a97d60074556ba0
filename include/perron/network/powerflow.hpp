#pragma once
// AC power flow in polar form, grid-connected or islanded with droop inverters, solved by
// SUNDIALS KINSOL (Newton with a line search) with the sparse KLU direct solver on the analytic
// Jacobian.
//
// Unknowns: for every bus i except the slack, the angle theta_i and magnitude V_i (p.u.); the
// slack holds its set point V_s e^{j theta_s}. With the bus admittance matrix Y = G + jB, the
// power injected into the network at bus i is
//     P_i = V_i sum_k V_k (G_ik cos theta_ik + B_ik sin theta_ik),
//     Q_i = V_i sum_k V_k (G_ik sin theta_ik - B_ik cos theta_ik),    theta_ik = theta_i - theta_k,
// and the equations are the balances at every non-slack bus (loads are the only devices there)
//     F_P,i = P_i + P_load,i(V_i) = 0,    F_Q,i = Q_i + Q_load,i(V_i) = 0,
// with the ZIP load P_load(V) = p (z V^2 + i V + c) (network.hpp). The slack bus supplies
// S_slack = P_s + jQ_s, and the losses are the sum over lines of the power entering at both
// ends, S_loss = sum_l (S_from,l + S_to,l) = S_slack - sum_loads S_load(V).
//
// Inverters (network.hpp) add one node each, the EMF E_j e^{j delta_j} behind the coupling
// impedance (a line to the inverter's bus), with the unknowns delta_j, E_j and the equations of
// the droops in steady state (all inverters at the one frequency omega, p.u.):
//     F_P,j = P_j - p_set,j - (1 - omega) / m_j = 0,    F_Q,j = E_j - v_set,j + n_j (Q_j - q_set,j)
//     = 0,
// P_j + jQ_j the power the EMF delivers. Grid-connected, omega = 1 (the grid's). Islanded, there
// is no slack: omega is an unknown and the first inverter's angle is the reference (delta = 0),
// so the unknown count is unchanged, and the loads plus losses are shared by the droops
// (m_j (P_j - p_set,j) equal for all j). Reactances stay at their nominal-frequency values
// (X = omega_0 L): the frequency deviations of droop control are a fraction of a percent.
//
// Numerical failure (no convergence, a singular Jacobian, a voltage collapse) is a value:
// converged = false with the reason, and no voltages (never a wrong number). SUNDIALS'
// messages go into `reason`, nothing is printed.
#include <string>
#include <vector>

#include "perron/network/network.hpp"

namespace perron::network {

struct PowerFlowOptions {
  double tolerance = 1e-10;  // max |F| at the solution, p.u. of power
  long max_iterations = 50;  // Newton iterations
  bool line_search = true;   // KIN_LINESEARCH (globalised) or KIN_NONE (plain Newton)
  void validate() const;     // InputError naming the violated constraint
};

struct BusVoltage {
  std::string id;
  double vm_pu = 0.0;   // |V|, p.u.
  double vm = 0.0;      // |V|, volts (line-to-line, on the bus's base_kv)
  double va_deg = 0.0;  // angle, degrees
};

struct PowerPQ {
  double p = 0.0, q = 0.0;
};

struct InverterOutput {
  std::string agent, bus;
  double p = 0.0, q = 0.0;           // W, var delivered by the EMF
  double internal_voltage = 0.0;     // |E|, volts (line-to-line, on the bus's base)
  double internal_voltage_pu = 0.0;  // |E|, p.u.
  double internal_angle_deg = 0.0;
  double p_pu = 0.0, q_pu = 0.0;
};

struct PowerFlowResult {
  bool converged = false;
  double frequency_hz = 0.0;  // the network's frequency (nominal when grid-connected)
  double frequency_pu = 1.0;
  std::vector<InverterOutput> inverters;  // empty unless converged
  long iterations = 0;                    // Newton iterations taken
  std::string reason;                     // why it did not converge (empty when converged)
  double max_mismatch = 0.0;              // max |F| at the returned point, p.u.
  std::vector<BusVoltage> buses;          // empty unless converged
  PowerPQ losses;                         // W, var
  PowerPQ slack;                          // W, var, supplied by the slack bus
  PowerPQ load;                           // W, var, consumed by all loads at their solved voltages
  PowerPQ losses_pu, slack_pu, load_pu;
};

PowerFlowResult solve_power_flow(const Network& net, const PowerFlowOptions& options = {});

// The equations themselves, for tests and for the network plant. Nodes are the buses, then one
// internal (EMF) node per inverter; every node but the slack has two unknowns x[2u], x[2u+1]:
// (theta, V) for a bus, (delta, E) for an inverter, (omega, E) for the islanded reference
// inverter. `net` must outlive the equations.
class PowerFlowEquations {
 public:
  explicit PowerFlowEquations(const Network& net);
  int size() const { return 2 * static_cast<int>(node_of_slot_.size()); }
  int num_nodes() const { return static_cast<int>(slot_.size()); }
  // Flat start: buses at the slack's voltage (or 1 p.u.), EMFs at v_set, omega = 1.
  std::vector<double> initial_guess() const;
  void residual(const double* x, double* f) const;
  // The Jacobian dF/dx in compressed sparse rows (fixed pattern, built once).
  const std::vector<long>& row_offsets() const { return row_ptr_; }
  const std::vector<long>& columns() const { return col_; }
  void jacobian_values(const double* x, double* values) const;
  // Magnitude and angle (rad) of every node, and the frequency (p.u.), for a given x.
  void voltages(const double* x, std::vector<double>& vm, std::vector<double>& va) const;
  double frequency_pu(const double* x) const;
  // Power injected into the network at every node for given voltages.
  void injections(const std::vector<double>& vm, const std::vector<double>& va,
                  std::vector<double>& p, std::vector<double>& q) const;

 private:
  enum class Kind { kSlack, kLoad, kDroop, kDroopReference };
  struct Entry {
    int col;
    double g, b;
  };
  const Network* net_;
  std::vector<Kind> kind_;  // per node
  std::vector<int> slot_;   // per node, -1 for the slack
  std::vector<int> node_of_slot_;
  int omega_slot_ = -1;                // slot whose first unknown is omega (islanded), or -1
  std::vector<std::vector<Entry>> y_;  // Y row of each node (sorted by column)
  std::vector<long> row_ptr_, col_;
  // Per slot u and position in Y's row: the index in the values of (theta_k or delta_k) in the
  // P row and in the Q row (the V_k / E_k column follows it), or -1 where there is no column.
  std::vector<std::vector<long>> pos_p_, pos_q_;
  std::vector<long> omega_pos_p_;                   // index of the omega column in the P row, or -1
  std::vector<std::vector<std::size_t>> loads_at_;  // load indices per node
};

}  // namespace perron::network
