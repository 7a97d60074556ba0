#pragma once
// Grid-connected AC power flow in polar form, solved by SUNDIALS KINSOL (Newton with a line
// search) with the sparse KLU direct solver on the analytic Jacobian.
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

struct PowerFlowResult {
  bool converged = false;
  long iterations = 0;            // Newton iterations taken
  std::string reason;             // why it did not converge (empty when converged)
  double max_mismatch = 0.0;      // max |F| at the returned point, p.u.
  std::vector<BusVoltage> buses;  // empty unless converged
  PowerPQ losses;                 // W, var
  PowerPQ slack;                  // W, var, supplied by the slack bus
  PowerPQ load;                   // W, var, consumed by all loads at their solved voltages
  PowerPQ losses_pu, slack_pu, load_pu;
};

PowerFlowResult solve_power_flow(const Network& net, const PowerFlowOptions& options = {});

// The equations themselves, for tests and for the network plant: x = [theta_u, V_u] for the
// non-slack buses u in bus order, interleaved (x[2u] = theta, x[2u+1] = V).
class PowerFlowEquations {
 public:
  explicit PowerFlowEquations(const Network& net);
  int size() const { return 2 * static_cast<int>(unknown_bus_.size()); }
  // Flat start: every unknown bus at the slack voltage.
  std::vector<double> initial_guess() const;
  void residual(const double* x, double* f) const;
  // The Jacobian dF/dx in compressed sparse rows (fixed pattern, built once).
  const std::vector<long>& row_offsets() const { return row_ptr_; }
  const std::vector<long>& columns() const { return col_; }
  void jacobian_values(const double* x, double* values) const;
  // Complex bus voltages (magnitude, angle rad) of every bus for a given x.
  void voltages(const double* x, std::vector<double>& vm, std::vector<double>& va) const;
  // Injections P_i, Q_i at every bus for given voltages.
  void injections(const std::vector<double>& vm, const std::vector<double>& va,
                  std::vector<double>& p, std::vector<double>& q) const;
  int num_buses() const { return static_cast<int>(unknown_of_bus_.size()); }

 private:
  struct Entry {
    int col;
    double g, b;
  };
  const Network* net_;
  std::vector<int> unknown_bus_;       // bus of unknown u
  std::vector<int> unknown_of_bus_;    // u of bus i, or -1 for the slack
  std::vector<std::vector<Entry>> y_;  // Y row i (off-diagonal and diagonal entries)
  std::vector<long> row_ptr_, col_;
  // For each row pair u and each position of its Y row: where the 2x2 block goes (or -1).
  std::vector<std::vector<long>> block_pos_;
  std::vector<std::vector<std::size_t>> loads_at_;  // load indices per bus
};

}  // namespace perron::network
