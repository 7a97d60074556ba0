#pragma once
// Spectra and gain design of the three closed loops (corrected forms, see docs/theory.md).
// With W the designed weights for eigenvalue lambda = rho(W) and Wt = W / lambda:
//   voltage (pinned, first order):   x' = kV (Wt - I - B) x + ...   Hurwitz iff B != 0 (M-matrix)
//   reactive power (leaderless):     x' = kQ (Wt - I) x             one structural zero mode
//   SoC / active power (2nd order):  Ed' = P / T,  P' = -kP L P - kE L Ed,  L = I - Wt
// For the second-order loop let mu_j (j >= 2) be the non-zero eigenvalues of -L. Each gives the
// closed-loop pair  s^2 - kP mu s - (kE/T) mu = 0, and (Yu, Chen, Cao 2010) all pairs are in the
// open left half plane iff
//     kP^2 T / kE  >  gain_bound = max_j Im(mu_j)^2 / ( -Re(mu_j) |mu_j|^2 ).
// (With T = 1 this is the theory notes' kP^2/kE > bound; the paper swaps the gains.)
#include <complex>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "perron/graph.hpp"

namespace perron {

// Dense eigen-decompositions are used up to this many agents; above it the analysis uses
// Spectra's Arnoldi on the sparse operator for the rightmost eigenvalues and the gain bound
// (which needs every eigenvalue) is not available.
inline constexpr NodeIndex kDenseSpectrumMaxNodes = 2000;

// One first-order loop  x' = gain (W/lambda - I - diag(pinning)) x.
struct FirstOrderLoop {
  const Graph* graph = nullptr;
  std::span<const double> weights;  // aligned with graph->in_neighbours()
  double eigenvalue = 1.0;          // lambda = rho(W)
  std::span<const double> pinning;  // b_i >= 0, size n, or empty for none (leaderless)
  double gain = 1.0;
  // Dense eigen-decomposition up to this many agents, Spectra above (tests lower it to exercise
  // the sparse path on small graphs).
  NodeIndex dense_max_nodes = kDenseSpectrumMaxNodes;
  int rightmost_count = 6;  // sparse path: how many rightmost non-structural eigenvalues
};

struct LoopSpectrum {
  // Eigenvalues of the closed-loop matrix (all of them when dense, else the rightmost few).
  std::vector<std::complex<double>> eigenvalues;
  bool complete = false;           // eigenvalues holds the whole spectrum
  int structural_zero_modes = 0;   // excluded from the abscissa (leaderless: 1; 2nd order: 2)
  double spectral_abscissa = 0.0;  // max Re over non-structural eigenvalues
  double decay_rate = 0.0;         // -spectral_abscissa
  // spectral_abscissa < -margin, margin = 100 dim eps scale (scale = infinity norm of the
  // dim x dim closed-loop matrix; Arnoldi: at least 3e-11 scale, its tolerance): the rounding
  // error of computed eigenvalues is ~ dim eps ||A||, so a numerically zero extra mode (e.g. a
  // graph that is not strongly connected) is not "stable", while a loop whose norm is dominated
  // by one large gain (pinning 1e10, slowest mode -1) is. The dense second-order loop, whose
  // roots are closed-form in the mu, takes the gain condition instead (see analyze_second_order).
  bool stable = false;
  // Sparse path only: false when Arnoldi did not converge; eigenvalues then holds what did
  // converge, and stable is false (unknown).
  bool converged = true;
};

// Throws InputError on bad input (sizes, non-finite or non-positive weights/lambda/gain, negative
// pinning) and, for a leaderless loop, when W/lambda - I has no zero eigenvalue (lambda is not
// the Perron root of W).
LoopSpectrum analyze_first_order(const FirstOrderLoop& loop);

struct SecondOrderLoop {
  const Graph* graph = nullptr;
  std::span<const double> weights;
  double eigenvalue = 1.0;
  double power_gain = 1.0;   // kP (velocity gain; the paper's k1 in eq. Eu)
  double energy_gain = 1.0;  // kE (position gain; the paper's k2 in eq. Eu)
  double time_scale = 1.0;   // T in dE/dt = -(1/T) KP P
  NodeIndex dense_max_nodes = kDenseSpectrumMaxNodes;  // as in FirstOrderLoop
  int rightmost_count = 6;                             // as in FirstOrderLoop
};

struct SecondOrderAnalysis {
  LoopSpectrum closed_loop;              // eigenvalues of the 2n x 2n closed loop
  std::optional<double> gain_bound;      // max_j Im(mu)^2 / (-Re(mu) |mu|^2); empty if unknown
  double gain_ratio = 0.0;               // kP^2 T / kE
  std::optional<bool> condition_holds;   // gain_ratio > gain_bound
  std::optional<double> min_power_gain;  // sqrt(gain_bound kE / T): the smallest stable kP
  // Dense path: the n - 1 non-structural eigenvalues mu of -L (each gives one root pair);
  // empty on the sparse path. The sampled-data and delay certificates are per mode in them.
  std::vector<std::complex<double>> laplacian_eigenvalues;
};

// Dense: closed-form roots from the eigenvalues of -L; stable = condition_holds (the theorem
// above) and abscissa < 0. If -L has a second (numerically) zero eigenvalue (graph not strongly
// connected) gain_bound is +inf and condition_holds false.
// Sparse: Arnoldi on the 2n x 2n operator with the structural double 0 deflated (reported as two
// exact zeros); it does not converge when the rightmost roots crowd near -kE/(T kP) (large kP),
// and then says so (converged = false, stable = false).
SecondOrderAnalysis analyze_second_order(const SecondOrderLoop& loop);

// The bound alone, from the eigenvalues mu of -(I - W/lambda) (zero eigenvalues ignored).
// A non-zero mu with Re(mu) >= 0 (no gain can stabilise it) gives +inf.
double second_order_gain_bound(std::span<const std::complex<double>> laplacian_eigenvalues);

// Gain recommendation for the second-order loop: for a given kE, the kP that maximises the
// decay rate over kP in [min_power_gain * (1 + margin), kP_max] (golden-section on the
// closed-form roots), and the decay rate reached. Requires the full spectrum (dense sizes).
// Whether such a kP exists is a numerical outcome, reported as `feasible`, not an error.
struct GainRecommendation {
  bool feasible = false;  // an admissible kP exists in [min_power_gain (1 + margin), max]
  // When !feasible: why (the smallest admissible kP exceeds max_power_gain, or no kP stabilises
  // the loop because -L has a repeated zero eigenvalue). Empty when feasible.
  std::string reason;
  std::optional<double> power_gain;  // the recommended kP (empty when !feasible)
  std::optional<double> decay_rate;  // decay rate reached with it (empty when !feasible)
  double energy_gain = 0.0;          // kE, as given
  double min_power_gain = 0.0;       // sqrt(bound kE / T); +inf when no kP stabilises
  double max_power_gain = 0.0;       // the cap searched up to, as given
};
// If the bound is 0 (all mu real) the lower end is min(1e-3, 1e-3 max_power_gain). Throws
// InputError on bad arguments: n > loop.dense_max_nodes, margin < 0 or not finite,
// max_power_gain not finite and > 0 (and the loop's own constraints).
GainRecommendation recommend_power_gain(const SecondOrderLoop& loop, double margin = 0.2,
                                        double max_power_gain = 100.0);

}  // namespace perron
