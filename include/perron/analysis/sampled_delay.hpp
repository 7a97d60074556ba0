#pragma once
// Sampled-data and delay certificates of the three closed loops (docs/theory.md, section 9).
//
// Every loop is analysed per mode, a mode being an eigenvalue `lambda` of its loop matrix M
// (gain included, dx/dt = -M x): the voltage loop M = kV (I + B - Wv/lV) (every mode, pinned),
// the reactive loop M = kQ (I - Wq/lQ) (the structural zero mode excluded), and for the
// second-order loop the eigenvalues lambda of L = I - Wp/lP (zero excluded) with
//   dEd/dt = P / T,   dP/dt = -kP L P - kE L Ed.
//
// Sampling (zero-order hold): every agent samples its own and its neighbours' states at t_k = k h
// and holds its rates over [t_k, t_k + h); the plant runs on continuously. Exactly discretised:
//   first order:   x_{k+1} = (I - h M) x_k              stable iff h < 2 Re(lambda) / |lambda|^2
//   second order:  per mode, z^2 - (2 - b h - c h^2 / 2) z + (1 - b h + c h^2 / 2) = 0,
//                  b = kP lambda, c = (kE / T) lambda; stable iff both roots |z| < 1.
// Delay, own state delayed too (every agent uses x(t - tau) for itself and its neighbours):
//   first order:   s + lambda e^{-s tau} = 0             stable iff tau |lambda| < pi/2 - |arg
//   lambda| second order:  s^2 + lambda (kP s + kE / T) e^{-s tau} = 0, one crossing frequency per
//   mode.
// Delay, received states only (own state current): x' = -g (I + B) x + g Wt x(t - tau) is stable
// for every tau (first order: diagonal dominance in the v-weighted max norm); the second-order loop
// is not (its consensus mode crosses the imaginary axis at omega = sqrt(2 kE / T)).
#include <complex>
#include <optional>
#include <span>
#include <string>

#include "perron/closed_loop.hpp"
#include "perron/model_stability.hpp"
#include "perron/stability.hpp"

namespace perron {

enum class CertificateStatus {
  verified,    // computed from the complete spectrum
  unverified,  // no complete spectrum (sparse path, or above the dense limit): bounds unknown
};
const char* to_string(CertificateStatus status);

struct LoopCertificate {
  // sup { H : every sampling period h in (0, H) gives a stable sampled loop }. 0 when the
  // continuous loop is not stable (no period is safe); empty when unverified.
  std::optional<double> max_sampling_period_s;
  // sup { D : every common delay tau in [0, D) of all used states, the agent's own included, gives
  // a stable loop }. 0 when the undelayed loop is not stable; empty when unverified.
  std::optional<double> delay_margin_s;
  // Whether the loop is stable for every delay of the received states alone (own state current).
  // Decided by theorem (no spectrum needed); the reason states the argument or the counterexample.
  std::optional<bool> delay_independent;
  std::string delay_independent_reason;
  // First-order loops, sampled with zero-order hold AND received states delayed (the agent-level
  // simulator and the runtime): delay-independent for every period h <= this bound,
  // 1 / (g (1 + b_max)) with g the loop's gain and b_max the largest pinning gain. Then every
  // agent's one-period update x_i+ = (1 - h g (1 + b_i)) x_i + h g (sum_j P_ij x_j(delayed) +
  // b_i x*) has non-negative coefficients summing to at most 1 (the weights' rows P sum to 1),
  // a max-norm non-expansion for any delays (docs/theory.md 9.3). A sufficient condition:
  // periods between it and max_sampling_period_s are stable without delay but may not be with
  // a received delay of one sample (tests/agent_certificates_test.cc shows such cases). Empty
  // for the second-order loop and when the loop is not stable.
  std::optional<double> delay_independent_max_period_s;
  CertificateStatus status = CertificateStatus::unverified;
  std::string reason;  // why unverified (empty when verified)
};

// Gains of the second-order loop.
struct SecondOrderGains {
  double k_power = 1.0;     // kP
  double k_energy = 1.0;    // kE
  double time_scale = 1.0;  // T
};

// ---- Per mode ---------------------------------------------------------------------------------

// First order, mode lambda of M: 2 Re(lambda) / |lambda|^2 (0 when Re(lambda) <= 0).
double first_order_sampling_bound(std::complex<double> lambda);
// First order: (pi/2 - |arg lambda|) / |lambda| (0 when Re(lambda) <= 0).
double first_order_delay_margin(std::complex<double> lambda);

// Second order, mode lambda of L: the spectral radius of the exact one-period transition matrix
// of the mode at period h (h >= 0).
double second_order_spectral_radius(std::complex<double> lambda, const SecondOrderGains& gains,
                                    double h);
// The first period at which that spectral radius reaches 1 (0 when the continuous mode
// s^2 + kP lambda s + (kE/T) lambda = 0 is not stable).
double second_order_sampling_bound(std::complex<double> lambda, const SecondOrderGains& gains);
// The smallest delay tau > 0 (own state delayed too) at which a root of
// s^2 + lambda (kP s + kE/T) e^{-s tau} = 0 reaches the imaginary axis (0 when unstable at tau =
// 0).
double second_order_delay_margin(std::complex<double> lambda, const SecondOrderGains& gains);
// Received states delayed only: the smallest tau at which the consensus mode
// s^2 + (kP s + kE/T)(1 - e^{-s tau}) = 0 has the roots +-i sqrt(2 kE / T); unstable for every
// larger tau (the crossing is one-way).
double second_order_received_delay_crossing(const SecondOrderGains& gains);

// ---- Per loop ---------------------------------------------------------------------------------

// From the closed-loop spectrum of a first-order loop (eigenvalues of -M, structural zero modes
// included as LoopSpectrum reports them). Verified when the spectrum is complete.
// `gain` is the loop's g (kV or kQ) and `max_pinning` the largest b_i (0 without a leader),
// for delay_independent_max_period_s.
LoopCertificate certify_first_order(const LoopSpectrum& spectrum, double gain, double max_pinning);
// From the second-order analysis (its laplacian_eigenvalues); verified when they are present.
LoopCertificate certify_second_order(const SecondOrderAnalysis& analysis,
                                     const SecondOrderGains& gains);

struct ModelCertificates {
  LoopCertificate voltage, reactive, soc;
};
// The three loops of a model, from its stability analysis (no further eigen-decomposition).
ModelCertificates certify_model(const ClosedLoopModel& model, const ModelStability& stability);

struct GraphCertificates {
  LoopCertificate leaderless, pinned, second_order;
};
GraphCertificates certify_graph(const GraphAnalysis& analysis, const GraphAnalysisOptions& options);

}  // namespace perron
