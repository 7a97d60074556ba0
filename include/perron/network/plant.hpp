#pragma once
// The network plant: the secondary controllers of closed_loop.hpp on an AC microgrid with droop
// inverters (docs/theory.md section 10 states every equation implemented here).
//
// The plant is a semi-explicit index-1 DAE F(y', y) = 0 in the unknowns
//     y = [ per agent i: delta, Pf, Qf, SoC, Vn, q_set, p_set, rho ;  per non-slack bus k: e, f ]
// (agents in the model's graph order, each with the inverter whose `agent` is its id):
//     differential rows  F = y_d' - f(y_d, y_a),
//     algebraic rows     F = KCL at every non-slack bus (Re, Im), V_k = e_k + j f_k:
//                        0 = sum_j Y_kj V_j - sum_{i at k} y_i E_i + I_load,k(V_k),
//     omega_i = 1 - m_i (Pf_i - p_set_i - rho_i),   |E_i| = u_i - n_i (Qf_i - q_set_i),
//     delta_i' = omega_0 (omega_i - omega_ref),  Pf_i' = omega_c (P_i - Pf_i),  (Qf likewise)
//     SoC_i'   = -1000 S_b P_i / (3600 C_i) * (1/eta if P_i > 0 else eta),
//     with r = secondary_rates(...) of control_law.hpp on the measurement
//     {|V_b(i)|, Qf_i, Pf_i, SoC_i} and the neighbours' messages (theory 10.4):
//     u_i'     = 2 [w u_V + (1 - w) (KQ_i + n_i) u_Q],  u_V = r_vn - KQ_i r_q, u_Q = r_q
//                (one integrator per knob: the EMF offset u_i, w = priority_voltage;
//                q_set_i stays constant)
//     p_set_i' = r_p,
//     each held at its limit while the rate points outward (conditional integration),
//     rho_i'   = k_f (1 - omega_i) / m_i - k_c sum_{j in N_i} (rho_i - rho_j)   (DAPI).
// The Jacobian dF/dy + c_j dF/dy' is analytic and sparse (CSR, fixed pattern) for KLU.
#include <complex>
#include <span>
#include <string>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/network/network.hpp"

namespace perron::network {

// Position of an agent's differential states in y.
// kU holds the EMF offset u_i (the one integrator of the Q-V side); kQset is the inverter's
// constant q_set (kept in the layout so |E| = u - n (Qf - q_set) reads as the droop law).
enum InverterSlot : int { kDelta = 0, kPf, kQf, kSoc, kU, kQset, kPset, kRho, kInverterStates };
inline constexpr InverterSlot kVn = kU;  // the name before the u mapping (same slot)

// What one agent's inverter does at a state (p.u., frequency p.u. of omega_0).
struct InverterSample {
  double v = 0.0;      // |V| at the inverter's bus (the law's measurement)
  double p = 0.0;      // P_i delivered by the EMF (instantaneous)
  double q = 0.0;      // Q_i
  double omega = 1.0;  // omega_i
  double e = 0.0;      // |E_i|
};

// Fleet-level quantities at a state (p.u. of the network's base power).
struct NetworkSample {
  std::vector<InverterSample> agents;     // by agent index
  double losses_p = 0.0, losses_q = 0.0;  // power entering every line and coupling at both ends
  double load_p = 0.0, load_q = 0.0;      // consumed by every load at its voltage
  double slack_p = 0.0, slack_q = 0.0;    // supplied by the stiff source (grid-connected)
  // sum_i P_i + P_slack - P_load - P_loss: zero to the tolerance of the algebraic equations.
  double balance_error = 0.0;
  double max_kcl_residual = 0.0;  // max |algebraic row| at the state
};

class NetworkPlantEquations {
 public:
  // `net` and `model` must outlive the equations. InputError when an agent has no inverter, an
  // inverter no agent, a parameter the plant needs is missing (filter_cutoff > 0,
  // capacity_kwh > 0, efficiency in (0, 1]). With frequency_dependent_reactance (islanded), the
  // line and coupling reactances and the line charging follow omega_ref: X = omega X_0,
  // B = omega B_0 (grid-connected the grid holds omega = 1, so the option has no effect).
  NetworkPlantEquations(const Network& net, const ClosedLoopModel& model,
                        const NetworkPlantOptions& options);

  int num_agents() const { return n_; }
  int size() const { return n_ * kInverterStates + 2 * num_unknown_buses_; }
  int num_differential() const { return n_ * kInverterStates; }
  int state_index(int agent, InverterSlot slot) const { return agent * kInverterStates + slot; }
  // Index of e_k in y (f_k follows), or -1 for the slack bus.
  int bus_index(int bus) const;
  // The inverter (index into net.inverters()) of agent i, and agent i's bus.
  int inverter_of(int agent) const { return inverter_of_[agent]; }
  const Network& network() const { return *net_; }
  const ClosedLoopModel& model() const { return *model_; }
  const NetworkPlantOptions& options() const { return options_; }

  // A state with the given SoCs: the primary-droop steady state of the inverters' own set points
  // (v_set, q_set, p_set; rho = 0) from solve_power_flow when it converges, else a flat start
  // (delta = 0, Pf = Qf = 0, buses at the slack voltage or 1 p.u.). Sets *from_power_flow.
  std::vector<double> initial_state(std::span<const double> soc, bool* from_power_flow) const;
  // The same set points and SoCs, always the flat start (tests start away from equilibrium).
  std::vector<double> flat_state(std::span<const double> soc) const;

  // F(y', y) (the residual IDA solves) and the rates f(y) of the differential states alone.
  void residual(const double* y, const double* yp, double* F) const;
  void rates(const double* y, double* f) const;
  // KCL rows at the state (size 2 * non-slack buses).
  void kcl(const double* y, double* g) const;
  // Jacobian dF/dy + cj dF/dy' in CSR, fixed pattern.
  const std::vector<long>& row_offsets() const { return row_ptr_; }
  const std::vector<long>& columns() const { return col_; }
  void jacobian_values(const double* y, double cj, double* values) const;
  // Which unknowns are differential (1) or algebraic (0), IDA's id vector.
  std::vector<double> differential_ids() const;

  NetworkSample sample(const double* y) const;
  // Frequency of the rotating frame (p.u.): 1 grid-connected, the reference agent's islanded.
  double reference_frequency(const double* y) const;

  // Inputs that events change. A load step adds a constant-power load dp + j dq (p.u.) at the
  // agent's inverter bus; a reference event sets a leader's V^r.
  void add_load(int agent, double dp, double dq);
  void set_reference(int agent, double reference);
  const std::vector<double>& references() const { return references_; }

 private:
  struct Coupling {
    int bus;
    std::complex<double> y;  // 1 / (r + jx)
  };
  struct Entry {
    int col;
    std::complex<double> y;
  };
  // Affine law: rates = base + own * [v, q, p, soc] + avg * [v, q, p, ed] (control_law.hpp is
  // affine in its inputs; the coefficients are read off it once, for the Jacobian only).
  struct LawCoefficients {
    double own[4][3];
    double avg[4][3];
  };
  // The knobs' rates before the limits (u, p_set) per agent, into raw (size 2 n), and f with
  // conditional integration applied; raw may be null.
  void rates_impl(const double* y, double* f, double* raw) const;
  double rating_pu(int agent) const;  // |p_set| bound (infinity when unrated or no limits)
  struct Evaluation;
  void evaluate(const double* y, Evaluation& ev) const;
  template <class Sink>
  void assemble(const double* y, double cj, Sink& sink) const;
  std::complex<double> bus_voltage(const double* y, int bus) const;

  const Network* net_;
  const ClosedLoopModel* model_;
  NetworkPlantOptions options_;
  int n_ = 0;
  int num_unknown_buses_ = 0;
  int reference_agent_ = -1;  // islanded: agent of the first inverter
  double omega_0_ = 0.0;
  double s_base_kw_ = 0.0;
  std::vector<int> inverter_of_;
  std::vector<int> unknown_of_bus_;         // per bus: index among the unknown buses, or -1
  std::vector<Coupling> coupling_;          // per agent
  std::vector<std::vector<Entry>> y_rows_;  // per bus, lines + couplings on the diagonal
  std::vector<std::complex<double>> load_a_, load_b_, load_c_;  // per bus, ZIP current coefs
  std::vector<std::vector<int>> agents_at_bus_;
  std::vector<double> references_;
  std::vector<LawCoefficients> law_;
  struct Branch {
    int from, to;
    double r, x, b;
    int ff, tt, ft, tf;  // positions in y_rows_[from] / y_rows_[to]
  };
  std::vector<Branch> branches_;      // the lines
  std::vector<int> coupling_diag_;    // per agent: position of its bus's diagonal in y_rows_
  bool frequency_dependent_ = false;  // X = omega L, B = omega C at omega_ref (islanded)
  std::complex<double> slack_voltage_;
  std::vector<long> row_ptr_, col_;
  std::vector<long> triplet_position_;  // value index in CSR of each assemble() push, in order
};

// The network plant behind the FleetPlant seam (plant.hpp), for simulators and runtimes that
// drive the plant through explicit set points (the agent-level simulator): the plant's own
// state per agent is [delta, Pf, Qf, SoC, rho] (kFleetPlantStates, in that order); the set
// points (Vn, q_set, p_set) come from the controllers. measure() solves the algebraic network
// (KCL, theory 10.2) for the bus voltages with SUNDIALS KINSOL + KLU on the KCL block of the
// analytic Jacobian, warm-started from the previous solution; derivative() returns
// d[delta, Pf, Qf, SoC, rho]/dt (rho: DAPI, which reads the neighbours' rho through the
// model's graph). A network that cannot be solved gives NaN measurements (the caller's
// divergence guard stops). Not thread-safe (the warm start is shared).
inline constexpr int kFleetPlantStates = 5;

class NetworkFleetPlant final : public FleetPlant {
 public:
  explicit NetworkFleetPlant(const NetworkPlantEquations& eqs);
  NodeIndex num_agents() const override { return eqs_.num_agents(); }
  std::size_t state_size() const override {
    return static_cast<std::size_t>(kFleetPlantStates * eqs_.num_agents());
  }
  void measure(std::span<const double> plant_state, std::span<const SetPoints> set_points,
               std::span<Measurement> out) const override;
  void derivative(std::span<const double> plant_state, std::span<const SetPoints> set_points,
                  std::span<double> out) const override;
  // The plant state and set points of a full DAE state y (plant.hpp layout).
  std::vector<double> plant_state(std::span<const double> y) const;
  std::vector<SetPoints> set_points(std::span<const double> y) const;
  // The full y with the network solved (what measure() and derivative() evaluate); empty when
  // KINSOL fails.
  std::vector<double> solve(std::span<const double> plant_state,
                            std::span<const SetPoints> set_points) const;

 private:
  const NetworkPlantEquations& eqs_;
  mutable std::vector<double> warm_;  // last y (bus voltages reused as the initial guess)
  std::vector<long> sub_row_ptr_, sub_col_;
  std::vector<long> sub_from_;  // index into the full Jacobian's values per sub entry
};

}  // namespace perron::network
