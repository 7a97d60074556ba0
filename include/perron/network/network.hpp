#pragma once
// The AC network model (quasi-stationary phasors): buses, lines R + jX with an optional total
// shunt susceptance B (pi model, B/2 at each end), loads, and a slack bus (the stiff source at
// the point of common coupling) for grid-connected mode.
//
// Everything is stored in per unit on one power base (base_mva) and each bus's voltage base
// (base_kv, line-to-line), so that the power flow works in p.u. and the front ends convert to
// volts and watts at the edge:
//     V[V] = vm_pu * 1e3 * base_kv,   S[W, var] = S_pu * 1e6 * base_mva.
//
// Loads follow the ZIP model on the load's nominal power S0 = p + jq (p.u. at |V| = 1):
//     P(V) = p (z_p V^2 + i_p V + c_p),    Q(V) = q (z_q V^2 + i_q V + c_q),
// with z + i + c = 1 for each of P and Q; constant power is (0, 0, 1), constant impedance
// (1, 0, 0). A shunt admittance G + jB at a bus is the constant-impedance load p = G, q = -B.
//
// A Network is built from a NetworkSpec and validated once, then never changes: every
// consumer (the power flow, the network plant) can rely on its invariants (ids unique, lines
// between distinct known buses with positive impedance, every bus reached from the slack, or in
// islanded mode one island with at least one inverter).
// Errors name the offending bus or line and, where the data came from a file, FILE:LINE.
#include <string>
#include <unordered_map>
#include <vector>

namespace perron::network {

// Where an item came from: file and 1-based line (empty/0 when built in code).
struct SourceLocation {
  std::string file;
  int line = 0;
};

struct Bus {
  std::string id;
  double base_kv = 0.0;  // line-to-line voltage base, kV
  SourceLocation where;
};

// A line between buses `from` and `to` (indices into the bus list), series impedance r + jx and
// total shunt susceptance b (split b/2 at each end), all p.u. on the network's bases.
struct Line {
  int from = -1, to = -1;
  double r = 0.0, x = 0.0, b = 0.0;
  SourceLocation where;
};

enum class LoadModel { kPower, kImpedance, kZip };

// Fractions of the ZIP model (constant impedance, constant current, constant power).
struct ZipFractions {
  double z = 0.0, i = 0.0, p = 1.0;
};

struct Load {
  int bus = -1;
  double p = 0.0, q = 0.0;  // nominal consumption at |V| = 1 p.u., p.u.
  LoadModel model = LoadModel::kPower;
  ZipFractions zip_p, zip_q;  // used for kZip; set by the model otherwise
  SourceLocation where;
};

// A grid-forming inverter (BESS) at `bus`: an EMF E e^{j delta} behind the coupling impedance
// r + jx (p.u.), with the droops, in per unit of the network's bases and of the nominal
// frequency (omega in p.u. of omega_0):
//     omega = 1 - droop_p (P - p_set),     E = v_set - droop_q (Q - q_set),
// where P + jQ is the power the EMF delivers into the coupling impedance. From SI droops
// m [rad/s/W] and n [V/var]: droop_p = m S_base / omega_0, droop_q = n S_base / V_base.
struct Inverter {
  std::string agent;
  int bus = -1;
  double r = 0.0, x = 0.0;          // coupling impedance, p.u.
  double droop_p = 0.0;             // p.u. frequency per p.u. power, > 0
  double droop_q = 0.0;             // p.u. voltage per p.u. reactive power, >= 0
  double p_set = 0.0, q_set = 0.0;  // set points, p.u.
  double v_set = 1.0;               // no-load EMF magnitude, p.u.
  // Dynamics of the network plant (the power flow ignores them):
  double filter_cutoff = 0.0;  // omega_c of the low-pass on the measured P and Q, rad/s (> 0)
  double capacity_kwh = 0.0;   // battery capacity C, kWh: dSoC/dt = -P / (3600 C) (P in kW)
  double rating_va = 0.0;      // apparent-power rating, VA (0: unrated)
  double efficiency = 1.0;     // one-way charge/discharge efficiency, in (0, 1]
  SourceLocation where;
};

// Grid-connected: the slack bus is a stiff source at nominal frequency. Islanded: no slack; the
// inverters' droops share the load and the frequency is an unknown of the power flow.
enum class NetworkMode { kGridConnected, kIslanded };

// How the network plant maps the secondary loops onto the inverters' knobs (theory 10.4).
struct NetworkPlantOptions {
  bool secondary = true;  // false: set points and rho constant (primary droop only)
  // w in [0, 1]: u' = 2 [w u_V + (1 - w) (KQ + n) u_Q] (theory 10.4, alpha of 11); 0.5 weighs
  // the two loops as the old two-integrator mapping did (the same compromise equilibrium).
  double priority_voltage = 0.5;
  // Set-point limits with conditional integration: u in [v_min, v_max] p.u., |p_set| within
  // the inverter's rating (when rating_va > 0).
  bool setpoint_limits = true;
  double v_min = 0.8, v_max = 1.2;
  bool frequency_restoration = true;   // DAPI offsets rho (only with secondary control)
  double k_frequency = 1.0;            // k_f, 1/s: the rate at which the frequency error decays
  double k_frequency_consensus = 1.0;  // k_c, 1/s: averaging of rho over the graph's links
  void validate() const;               // InputError naming the violated constraint
};

// The plain data a Network is built from (readers fill it in).
struct NetworkSpec {
  std::vector<Bus> buses;
  std::vector<Line> lines;
  std::vector<Load> loads;
  std::vector<Inverter> inverters;
  NetworkMode mode = NetworkMode::kGridConnected;
  int slack = -1;             // index of the slack bus (grid-connected mode)
  double slack_vm = 1.0;      // slack voltage magnitude, p.u.
  double slack_va_deg = 0.0;  // slack voltage angle, degrees
  double base_mva = 1.0;      // power base, MVA
  double frequency_hz = 60.0;
  // Line and coupling reactances X = omega L: follow the frequency (true) or stay at their
  // nominal-frequency values (false, the usual quasi-stationary assumption).
  bool frequency_dependent_reactance = false;
  NetworkPlantOptions plant;  // [control] / [network] keys of the set-point mapping
  std::string source;         // file the network was read from (for messages), may be empty
};

class Network {
 public:
  // Validates `spec` (InputError naming the bus/line and its FILE:LINE otherwise).
  explicit Network(NetworkSpec spec);

  const std::vector<Bus>& buses() const { return spec_.buses; }
  const std::vector<Line>& lines() const { return spec_.lines; }
  const std::vector<Load>& loads() const { return spec_.loads; }
  const std::vector<Inverter>& inverters() const { return spec_.inverters; }
  int num_buses() const { return static_cast<int>(spec_.buses.size()); }
  NetworkMode mode() const { return spec_.mode; }
  int slack() const { return spec_.slack; }
  double slack_vm() const { return spec_.slack_vm; }
  double slack_va_deg() const { return spec_.slack_va_deg; }
  double base_mva() const { return spec_.base_mva; }
  double frequency_hz() const { return spec_.frequency_hz; }
  bool frequency_dependent_reactance() const { return spec_.frequency_dependent_reactance; }
  const std::string& source() const { return spec_.source; }
  // Index of bus `id`, or -1.
  int find_bus(const std::string& id) const;
  // The ZIP fractions a load actually uses (its model's, or its own for kZip).
  static ZipFractions p_fractions(const Load& load);
  static ZipFractions q_fractions(const Load& load);

 private:
  NetworkSpec spec_;
  std::unordered_map<std::string, int> index_;
};

}  // namespace perron::network
