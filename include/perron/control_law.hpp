#pragma once
// The per-agent secondary control law, written once. The vectorised simulator, any agent-level
// simulator and any networked runtime evaluate exactly these functions (see closed_loop.hpp).
//
// The controller reads a Measurement of its own device (plant.hpp) and its neighbours'
// messages, and moves its set points (Vn_i, Q_i, P_i). The secondary loops (corrected forms of
// the paper's eqs. Vu, Q and Eu; see docs/theory.md):
//   uQ_i = kQ ( (1/lQ) sum_j wQ_ij Q_j  - Q_i )
//   uV_i = kV ( (1/lV) sum_j wV_ij V_j  - V_i  + b_i (kappa_i Vr_i - V_i) )   (pinning sign fixed)
//   dQ_i/dt = uQ_i,   dVn_i/dt = uV_i + KQ_i uQ_i      (with the droop V = Vn - KQ Q,
//                                                       hence dV_i/dt = uV_i)
//   Ed_i = (E0 - E_i) / KP_i                             (common reference E0, not E_i(0))
//   dP_i/dt = kP ( (1/lP) sum_j wP_ij P_j - P_i ) + kE ( (1/lP) sum_j wP_ij Ed_j - Ed_i )
// where lV, lQ, lP are the eigenvalues the weights were designed for (= rho(W), the paper's
// rho for the default design; the paper omits it in eq. Eu). The battery's dE_i/dt =
// -(1/T) KP_i P_i belongs to the plant (plant.hpp).
#include <cstdint>
#include <span>

#include "perron/plant.hpp"
#include "perron/types.hpp"

namespace perron {

// What one agent knows about itself. Never transmitted.
struct AgentParameters {
  double kappa = 1.0;         // preset voltage ratio: target V_i = kappa_i Vr_i
  double droop_q = 0.0;       // KQ_i, Q-V droop coefficient
  double inv_capacity = 1.0;  // KP_i, P droop coefficient / inverse capacity
  double pinning_gain = 0.0;  // b_i > 0 for a leader (receives Vr), 0 otherwise
  double reference = 1.0;     // Vr_i, the voltage reference a leader receives
};

// Gains shared by all agents.
struct ControlGains {
  double k_voltage = 1.0;      // kV (the paper's k1 in eq. Vu)
  double k_reactive = 1.0;     // kQ (k1 in eq. Q)
  double k_power = 1.0;        // kP, power (velocity) gain (the paper's k1 in eq. Eu)
  double k_energy = 1.0;       // kE, energy (position) gain (the paper's k2 in eq. Eu)
  double time_scale = 1.0;     // T in dE/dt = -(1/T) KP P
  double soc_reference = 1.0;  // E0, common to all agents
};

// Who sent a message, which one it is and when: what a receiver needs to keep the latest
// message per sender, to reject replays and reordering, and to know the age of what it uses.
struct MessageStamp {
  NodeIndex sender = -1;       // the sending agent's index in the fleet
  std::uint64_t sequence = 0;  // per sender, strictly increasing
  double send_time = 0.0;      // sender's clock, s
};

// What agent j sends to its out-neighbours each time: the payload the law needs, plus its
// stamp (left default by make_message; the simulators and runtimes that need it set it).
struct AgentMessage {
  double v = 0.0;   // V_j
  double q = 0.0;   // Q_j
  double p = 0.0;   // P_j
  double ed = 0.0;  // Ed_j = (E0 - E_j) / KP_j
  MessageStamp stamp;
};

// The receiving side's weighted neighbour averages, (1/l) sum_j w_ij m_j, one per loop.
struct NeighbourAverages {
  double v = 0.0, q = 0.0, p = 0.0, ed = 0.0;
};

inline double energy_deviation(const AgentParameters& a, const ControlGains& g, double soc) {
  return (g.soc_reference - soc) / a.inv_capacity;
}

// What the agent transmits, from its own measurement.
inline AgentMessage make_message(const AgentParameters& a, const ControlGains& g,
                                 const Measurement& m) {
  return {m.v, m.q, m.p, energy_deviation(a, g, m.soc), MessageStamp{}};
}

// The secondary loops: the rates of the set points from the agent's measurement and the
// weighted neighbour averages (the equations at the top of this file).
inline SetPointRates secondary_rates(const AgentParameters& a, const ControlGains& g,
                                     const Measurement& m, const NeighbourAverages& avg) {
  const double ed = energy_deviation(a, g, m.soc);
  const double u_q = g.k_reactive * (avg.q - m.q);
  const double u_v = g.k_voltage * (avg.v - m.v + a.pinning_gain * (a.kappa * a.reference - m.v));
  SetPointRates r;
  r.q = u_q;
  r.vn = u_v + a.droop_q * u_q;
  r.p = g.k_power * (avg.p - m.p) + g.k_energy * (avg.ed - ed);
  return r;
}

// The law on the abstract plant (plant.hpp), agent by agent: what the vectorised right-hand
// sides evaluate. Composition only: measure, then the secondary loops, then the plant.
inline AgentMessage make_message(const AgentParameters& a, const ControlGains& g,
                                 const AgentState& s) {
  return make_message(a, g, AbstractPlant::measure(a.droop_q, s));
}
inline AgentDerivative agent_derivative(const AgentParameters& a, const ControlGains& g,
                                        const AgentState& s, const NeighbourAverages& avg) {
  const SetPointRates r = secondary_rates(a, g, AbstractPlant::measure(a.droop_q, s), avg);
  return AbstractPlant::derivative(a.inv_capacity, g.time_scale, s, r);
}

// Agent-level accumulation of received messages: avg = sum_k (w_k / l) m_k per loop.
// `scaled_weights_*[k]` are w_k / l for the k-th received message.
inline NeighbourAverages accumulate_messages(std::span<const AgentMessage> received,
                                             std::span<const double> scaled_weights_v,
                                             std::span<const double> scaled_weights_q,
                                             std::span<const double> scaled_weights_p) {
  NeighbourAverages avg;
  for (std::size_t k = 0; k < received.size(); ++k) {
    avg.v += scaled_weights_v[k] * received[k].v;
    avg.q += scaled_weights_q[k] * received[k].q;
    avg.p += scaled_weights_p[k] * received[k].p;
    avg.ed += scaled_weights_p[k] * received[k].ed;
  }
  return avg;
}

}  // namespace perron
