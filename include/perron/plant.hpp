#pragma once
// The plant seam: where a BESS's secondary controller meets the physics it controls.
//
// Drake's discipline: the controller and the plant meet only through explicit values.
//   * The controller (control_law.hpp) reads a Measurement of its own device and the neighbour
//     averages, and returns the rates of its SetPoints (the secondary loops are integrators).
//   * The plant turns set points (and disturbances such as load steps) into measurements.
// The per-agent law never knows which plant it runs on, so the vectorised simulator, an
// agent-level simulator and a networked runtime (where the "plant" is a real inverter read
// over Modbus) can all be tested equal to it.
//
// Where a new plant goes: implement FleetPlant below (a network plant couples the agents
// through the grid, so measurement is a fleet-level function of every set point, e.g. an
// islanded power flow); a per-agent plant with no coupling can follow AbstractPlant.
//
// The abstract plant (the paper's model, perron's default): the primary Q-V droop gives the
// output voltage
//     V_i = Vn_i - KQ_i Q_i,
// the reactive and active powers follow their set points at once (the plant is the identity on
// Q and P; a load step is picked up by the primary droop as a jump dQ, dP), and the battery
// integrates
//     dE_i/dt = -(1/T) KP_i P_i        (KP is an inverse capacity, T a time scale).
// In the fleet state x = [Vn, Q, E, P] (closed_loop.hpp) the set points are (Vn, Q, P) and the
// plant's own state is E.
#include <cstddef>
#include <span>

#include "perron/types.hpp"

namespace perron {

struct AgentParameters;
struct ControlGains;

// What agent i reads from its own device.
struct Measurement {
  double v = 1.0;    // output voltage V_i
  double q = 0.0;    // reactive power Q_i
  double p = 0.0;    // active power P_i
  double soc = 0.5;  // state of charge E_i
};

// What the secondary controller commands, and how fast it moves them.
struct SetPoints {
  double vn = 1.0;  // no-load voltage set point of the Q-V droop
  double q = 0.0;   // reactive-power set point
  double p = 0.0;   // active-power set point
};
struct SetPointRates {
  double vn = 0.0, q = 0.0, p = 0.0;
};

// One agent's state in the abstract plant: its set points and its battery.
struct AgentState {
  double vn = 1.0;  // Vn_i, no-load voltage set point
  double q = 0.0;   // Q_i
  double e = 0.5;   // E_i, state of charge
  double p = 0.0;   // P_i
};

struct AgentDerivative {
  double vn = 0.0, q = 0.0, e = 0.0, p = 0.0;
};

// The abstract plant, agent by agent (it has no coupling between agents). Header-only and
// inline: the vectorised right-hand side calls it in its hot loop.
struct AbstractPlant {
  // The primary Q-V droop: V = Vn - KQ Q.
  static double output_voltage(double droop_q, const AgentState& s) { return s.vn - droop_q * s.q; }
  // The set point that gives output voltage v at reactive power q (the droop inverted).
  static double voltage_setpoint(double droop_q, double v, double q) { return v + droop_q * q; }

  static Measurement measure(double droop_q, const AgentState& s) {
    return {output_voltage(droop_q, s), s.q, s.p, s.e};
  }
  // dx/dt: the set points move at the controller's rates; Q and P follow them exactly; the
  // battery integrates dE/dt = -(1/T) KP P.
  static AgentDerivative derivative(double inv_capacity, double time_scale, const AgentState& s,
                                    const SetPointRates& r) {
    AgentDerivative d;
    d.q = r.q;
    d.vn = r.vn;
    d.e = -inv_capacity * s.p / time_scale;
    d.p = r.p;
    return d;
  }
  // A load step at the agent's bus: its primary droop picks up dP and dQ at once, so Q and P
  // jump and V drops by KQ dQ while Vn (the secondary set point) is continuous.
  static void pick_up_load(AgentState& s, double dP, double dQ) {
    s.q += dQ;
    s.p += dP;
  }
};

// A fleet-level plant, for simulators and runtimes that drive the plant through explicit
// inputs and outputs. Its state is its own (the controller's set points are passed in).
// Implementations: AbstractFleetPlant (closed_loop.hpp); a network plant (buses, lines, droop
// inverters) implements the same calls with a power flow inside measure().
class FleetPlant {
 public:
  virtual ~FleetPlant() = default;
  virtual NodeIndex num_agents() const = 0;
  virtual std::size_t state_size() const = 0;
  // y = h(x_plant, set points): every agent's measurement.
  virtual void measure(std::span<const double> plant_state, std::span<const SetPoints> set_points,
                       std::span<Measurement> out) const = 0;
  // dx_plant/dt = f(x_plant, set points).
  virtual void derivative(std::span<const double> plant_state,
                          std::span<const SetPoints> set_points, std::span<double> out) const = 0;
};

}  // namespace perron
