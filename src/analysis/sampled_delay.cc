// Sampled-data and delay certificates of the closed loops, per mode (include/perron/analysis/
// sampled_delay.hpp; derivations in docs/theory.md, section 9).
#include "perron/analysis/sampled_delay.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <vector>

namespace perron {

namespace {

using cd = std::complex<double>;
constexpr double kInf = std::numeric_limits<double>::infinity();

// Roots of w^2 + p w + q = 0 without cancellation: the larger r1 = -(p + d)/2 with the sign of
// d = sqrt(p^2 - 4q) chosen along p, the other q / r1 (product of the roots).
std::pair<cd, cd> quadratic_roots(cd p, cd q) {
  cd d = std::sqrt(p * p - 4.0 * q);
  if ((std::conj(p) * d).real() < 0.0) d = -d;
  const cd r1 = -0.5 * (p + d);
  if (r1 == cd(0.0, 0.0)) return {cd(0.0, 0.0), cd(0.0, 0.0)};
  return {r1, q / r1};
}

// One period of the second-order mode. With the rate u_k = -lambda (kP p_k + kE e_k) held and
// e' = p / T, p' = u (e: Ed, p: P in the mode's coordinates), exactly
//   e_{k+1} = (1 - c h^2/2) e_k + (h/T - b h^2/(2T)) p_k,   p_{k+1} = -c T h e_k + (1 - b h) p_k,
// b = kP lambda, c = (kE/T) lambda, whose characteristic polynomial is
//   z^2 - (2 - b h - c h^2/2) z + (1 - b h + c h^2/2).
// With z = 1 + w:  w^2 + (b h + c h^2/2) w + c h^2 = 0, and |z|^2 - 1 = 2 Re w + |w|^2, which
// keeps full relative accuracy for small h (where |z| - 1 ~ h Re s is tiny).
double second_order_excess(cd lambda, const SecondOrderGains& g, double h) {
  const cd b = g.k_power * lambda;
  const cd c = (g.k_energy / g.time_scale) * lambda;
  const auto [w1, w2] = quadratic_roots(b * h + 0.5 * c * h * h, c * h * h);
  const auto excess = [](cd w) { return 2.0 * w.real() + std::norm(w); };
  return std::max(excess(w1), excess(w2));
}

// Continuous mode s^2 + b s + c = 0 in the open left half plane.
bool second_order_mode_stable(cd lambda, const SecondOrderGains& g) {
  const cd b = g.k_power * lambda;
  const cd c = (g.k_energy / g.time_scale) * lambda;
  const auto [s1, s2] = quadratic_roots(b, c);
  return s1.real() < 0.0 && s2.real() < 0.0;
}

// The eigenvalues of M from a first-order LoopSpectrum (eigenvalues of -M), without the
// structural zero modes (those closest to 0).
std::vector<cd> loop_modes(const LoopSpectrum& s) {
  std::vector<cd> ev = s.eigenvalues;
  for (int k = 0; k < s.structural_zero_modes && !ev.empty(); ++k) {
    auto it = std::min_element(ev.begin(), ev.end(),
                               [](cd a, cd b) { return std::abs(a) < std::abs(b); });
    ev.erase(it);
  }
  for (cd& z : ev) z = -z;
  return ev;
}

constexpr const char* kFirstOrderIndependent =
    "proved: x' = -g (I + B) x + g Wt x(t - tau) with D^-1 Wt D row-stochastic (D = diag(v)); a "
    "root with Re s >= 0 needs |s + g (1 + b_i)| <= g at the agent of largest |x_i / v_i|, so only "
    "s = 0 with x ~ v remains: the consensus mode without a leader, none with one";

}  // namespace

const char* to_string(CertificateStatus status) {
  return status == CertificateStatus::verified ? "verified" : "unverified";
}

// ---- Per mode ---------------------------------------------------------------------------------

// |1 - h lambda|^2 = 1 - 2 h Re(lambda) + h^2 |lambda|^2 < 1  <=>  0 < h < 2 Re(lambda)/|lambda|^2.
double first_order_sampling_bound(cd lambda) {
  if (!(lambda.real() > 0.0)) return 0.0;
  return 2.0 * lambda.real() / std::norm(lambda);
}

// s + lambda e^{-s tau} = 0 at s = i omega needs |omega| = |lambda|; the first crossing is at
// tau = (pi/2 - |arg lambda|) / |lambda|, and every crossing is to the right.
double first_order_delay_margin(cd lambda) {
  if (!(lambda.real() > 0.0)) return 0.0;
  return (0.5 * std::numbers::pi - std::abs(std::arg(lambda))) / std::abs(lambda);
}

double second_order_spectral_radius(cd lambda, const SecondOrderGains& gains, double h) {
  return std::sqrt(std::max(0.0, 1.0 + second_order_excess(lambda, gains, h)));
}

// The first h at which |z| reaches 1. Beyond h_u = (|b| + sqrt(|b|^2 + 4|c|)) / |c| the product of
// the roots, |1 - b h + c h^2/2| >= |c| h^2/2 - |b| h - 1, is >= 1, so the crossing lies in
// (0, h_u]. A log-spaced scan of (1e-9 h_u, h_u] finds the first unstable period and bisection
// the crossing before it. (On 12160 random stable modes the stable periods formed one interval
// (0, h*) every time; the scan guards against missing an early crossing all the same.)
double second_order_sampling_bound(cd lambda, const SecondOrderGains& gains) {
  if (!second_order_mode_stable(lambda, gains)) return 0.0;
  const double b = gains.k_power * std::abs(lambda);
  const double c = gains.k_energy / gains.time_scale * std::abs(lambda);
  const double hu = (b + std::sqrt(b * b + 4.0 * c)) / c;
  constexpr int kScan = 720;
  constexpr double kRange = 1e-9;
  double lo = 0.0, hi = hu;
  for (int j = 0; j <= kScan; ++j) {
    const double h = hu * std::pow(kRange, 1.0 - static_cast<double>(j) / kScan);
    if (second_order_excess(lambda, gains, h) >= 0.0) {
      hi = h;
      break;
    }
    lo = h;
  }
  for (int it = 0; it < 200 && hi - lo > 1e-15 * hi; ++it) {
    const double mid = 0.5 * (lo + hi);
    (second_order_excess(lambda, gains, mid) < 0.0 ? lo : hi) = mid;
  }
  return lo;
}

// s = i omega solves s^2 + lambda (kP s + g) e^{-s tau} = 0 (g = kE/T) only if
//   omega^4 = |lambda|^2 (g^2 + kP^2 omega^2),
// one positive omega_c^2 = (a + sqrt(a^2 + 4 |lambda|^2 g^2)) / 2, a = kP^2 |lambda|^2. The phase
// condition e^{-i omega tau} = omega^2 / (lambda (g + i kP omega)) at omega = +-omega_c gives
// tau = (atan2(kP omega_c, g) -+ arg lambda + 2 pi k) / omega_c; the smallest positive one is
// (atan2(kP omega_c, g) - |arg lambda|) / omega_c when that is positive (exactly when the
// undelayed mode is stable). d/domega (|P|^2 - |Q|^2) / omega = 4 omega_c^2 - 2 a > 0 there, so
// every crossing is to the right: stable below, unstable above.
double second_order_delay_margin(cd lambda, const SecondOrderGains& gains) {
  if (!second_order_mode_stable(lambda, gains)) return 0.0;
  const double m = std::abs(lambda);
  const double g = gains.k_energy / gains.time_scale;
  const double a = gains.k_power * gains.k_power * m * m;
  const double omega = std::sqrt(0.5 * (a + std::sqrt(a * a + 4.0 * m * m * g * g)));
  const double tau = (std::atan2(gains.k_power * omega, g) - std::abs(std::arg(lambda))) / omega;
  return std::max(tau, 0.0);
}

// Consensus mode (mu = 1 of Wt) with received states delayed only:
//   s^2 + (kP s + g)(1 - e^{-s tau}) = 0.
// |P(i omega)|^2 - |Q(i omega)|^2 = (g - omega^2)^2 + kP^2 omega^2 - (g^2 + kP^2 omega^2)
// = omega^4 - 2 g omega^2 vanishes at omega^2 = 2 g; there e^{-i omega tau} =
// (-g + i kP omega) / (g + i kP omega) = e^{i (pi - 2 phi)}, phi = atan2(kP omega, g), so the first
// crossing is tau* = (pi + 2 phi) / omega, and it is to the right (4 omega^2 - 4 g > 0).
double second_order_received_delay_crossing(const SecondOrderGains& gains) {
  const double g = gains.k_energy / gains.time_scale;
  const double omega = std::sqrt(2.0 * g);
  return (std::numbers::pi + 2.0 * std::atan2(gains.k_power * omega, g)) / omega;
}

// ---- Per loop ---------------------------------------------------------------------------------

LoopCertificate certify_first_order(const LoopSpectrum& spectrum, double gain, double max_pinning) {
  LoopCertificate c;
  if (spectrum.stable) {
    c.delay_independent = true;
    c.delay_independent_reason = kFirstOrderIndependent;
    if (gain > 0.0 && max_pinning >= 0.0) {
      c.delay_independent_max_period_s = 1.0 / (gain * (1.0 + max_pinning));
    }
  } else if (spectrum.complete) {
    c.delay_independent = false;
    c.delay_independent_reason = "not stable without delay";
  }
  if (!spectrum.complete) {
    c.reason = "spectrum not complete (sparse path or above the dense limit)";
    return c;
  }
  c.status = CertificateStatus::verified;
  if (!spectrum.stable) {
    c.max_sampling_period_s = 0.0;
    c.delay_margin_s = 0.0;
    return c;
  }
  double h = kInf, tau = kInf;
  for (cd lambda : loop_modes(spectrum)) {
    h = std::min(h, first_order_sampling_bound(lambda));
    tau = std::min(tau, first_order_delay_margin(lambda));
  }
  c.max_sampling_period_s = h;
  c.delay_margin_s = tau;
  return c;
}

LoopCertificate certify_second_order(const SecondOrderAnalysis& a, const SecondOrderGains& gains) {
  LoopCertificate c;
  c.delay_independent = false;
  c.delay_independent_reason = fmt::format(
      "refuted: with received states delayed by tau = {:.6g} s the consensus mode has the roots "
      "+-i sqrt(2 kE / T) = +-{:.6g}i, and it is unstable for every larger delay",
      second_order_received_delay_crossing(gains),
      std::sqrt(2.0 * gains.k_energy / gains.time_scale));
  if (!a.condition_holds.has_value()) {
    c.reason = "eigenvalues of L not computed (sparse path or above the dense limit)";
    return c;
  }
  c.status = CertificateStatus::verified;
  if (!*a.condition_holds || !a.closed_loop.stable) {
    c.max_sampling_period_s = 0.0;
    c.delay_margin_s = 0.0;
    return c;
  }
  double h = kInf, tau = kInf;
  for (cd mu : a.laplacian_eigenvalues) {
    const cd lambda = -mu;  // eigenvalue of L
    h = std::min(h, second_order_sampling_bound(lambda, gains));
    tau = std::min(tau, second_order_delay_margin(lambda, gains));
  }
  c.max_sampling_period_s = h;
  c.delay_margin_s = tau;
  return c;
}

ModelCertificates certify_model(const ClosedLoopModel& model, const ModelStability& stability) {
  const SecondOrderGains g{model.gains.k_power, model.gains.k_energy, model.gains.time_scale};
  double max_pinning = 0.0;
  for (const AgentParameters& a : model.agents) max_pinning = std::max(max_pinning, a.pinning_gain);
  return {certify_first_order(stability.voltage, model.gains.k_voltage, max_pinning),
          certify_first_order(stability.reactive, model.gains.k_reactive, 0.0),
          certify_second_order(stability.soc, g)};
}

GraphCertificates certify_graph(const GraphAnalysis& analysis,
                                const GraphAnalysisOptions& options) {
  const SecondOrderGains g{options.k_power, options.k_energy, options.time_scale};
  // The pinned loop pins one leader with b = 1 (analyze_graph).
  return {certify_first_order(analysis.leaderless, options.gain, 0.0),
          certify_first_order(analysis.pinned, options.gain, 1.0),
          certify_second_order(analysis.second_order, g)};
}

}  // namespace perron
