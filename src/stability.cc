// Spectra of the corrected closed loops and the second-order gain condition.
//
// Governing equations (see include/perron/stability.hpp and docs/theory.md), with Wt = W / lambda
// and lambda = rho(W), so that Wt has Perron root exactly 1:
//   first order:   x' = g (Wt - I - B) x
//   second order:  Ed' = P / T,   P' = -kP L P - kE L Ed,   L = I - Wt
// The second-order closed loop is block-diagonalised by the eigenvectors of -L: each eigenvalue
// mu of -L gives the pair s^2 - kP mu s - (kE/T) mu = 0, so the 2n roots follow from the n
// eigenvalues of -L in closed form. The zero eigenvalue of L (right vector v, the designed
// eigenvector) is structural: it carries the multiconsensus value and gives a double root at 0.
#include "perron/stability.hpp"

#include <Spectra/GenEigsSolver.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <string>

#include "perron/error.hpp"

namespace perron {

namespace {

using cd = std::complex<double>;

// A computed structural zero mode must lie within this multiple of the operator scale of 0; the
// error of a simple eigenvalue is ~ eps * ||A|| * condition, far below this. Farther away means
// that `eigenvalue` is not the Perron root of the weights: bad input.
constexpr double kZeroModeTolerance = 1e-8;
// stable <=> abscissa < -kStableMargin * dim * eps * scale (see the header): the computed
// eigenvalues of a dim x dim matrix carry a rounding error of ~ dim * eps * ||A||, so any
// abscissa closer to 0 than a safe multiple of it cannot be told from a zero mode.
constexpr double kStableMargin = 100.0;
// Arnoldi: relative tolerance and restarts.
constexpr double kArnoldiTolerance = 1e-11;
constexpr int kArnoldiMaxIterations = 1000;

// Checks the graph, the per-link weights and lambda shared by both loops.
void validate_weights(const Graph* graph, std::span<const double> weights, double eigenvalue,
                      const char* loop) {
  if (graph == nullptr) throw InputError(std::string(loop) + ": no graph given");
  if (weights.size() != static_cast<std::size_t>(graph->num_links())) {
    throw InputError(std::string(loop) + ": " + std::to_string(weights.size()) +
                     " weights given for " + std::to_string(graph->num_links()) + " links");
  }
  const auto offsets = graph->row_offsets();
  const auto nbrs = graph->in_neighbours();
  for (NodeIndex i = 0; i < graph->num_nodes(); ++i) {
    for (LinkIndex k = offsets[static_cast<std::size_t>(i)];
         k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      const double w = weights[static_cast<std::size_t>(k)];
      if (!std::isfinite(w) || !(w > 0.0)) {
        throw InputError(std::string(loop) + ": weight of link " +
                         graph->id(nbrs[static_cast<std::size_t>(k)]) + " -> " + graph->id(i) +
                         " = " + format_number(w) + " must be finite and > 0");
      }
    }
  }
  require_positive(eigenvalue, std::string(loop) + ": eigenvalue (lambda = rho(W))");
}

void validate_solver_options(NodeIndex dense_max_nodes, int rightmost_count, const char* loop) {
  if (dense_max_nodes < 0) {
    throw InputError(std::string(loop) + ": dense_max_nodes = " + std::to_string(dense_max_nodes) +
                     " must be >= 0");
  }
  if (rightmost_count < 1) {
    throw InputError(std::string(loop) + ": rightmost_count = " + std::to_string(rightmost_count) +
                     " must be >= 1");
  }
}

// y = Wt x over the in-neighbour CSR: y_i = (1/lambda) sum_k w_k x_{j(k)}.
void apply_scaled_weights(const Graph& g, std::span<const double> w, double inv_lambda,
                          const double* x, double* y) {
  const auto offsets = g.row_offsets();
  const auto nbrs = g.in_neighbours();
  const auto n = static_cast<std::size_t>(g.num_nodes());
  for (std::size_t i = 0; i < n; ++i) {
    double acc = 0.0;
    for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) {
      const auto kk = static_cast<std::size_t>(k);
      acc += w[kk] * x[static_cast<std::size_t>(nbrs[kk])];
    }
    y[i] = acc * inv_lambda;
  }
}

Eigen::MatrixXd dense_scaled_weights(const Graph& g, std::span<const double> w, double lambda) {
  const auto n = static_cast<Eigen::Index>(g.num_nodes());
  Eigen::MatrixXd wt = Eigen::MatrixXd::Zero(n, n);
  const auto offsets = g.row_offsets();
  const auto nbrs = g.in_neighbours();
  for (Eigen::Index i = 0; i < n; ++i) {
    for (LinkIndex k = offsets[static_cast<std::size_t>(i)];
         k < offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      const auto kk = static_cast<std::size_t>(k);
      wt(i, nbrs[kk]) += w[kk] / lambda;
    }
  }
  return wt;
}

// max_i sum_j |Wt_ij| (row sums of the non-negative Wt).
double max_row_sum(const Graph& g, std::span<const double> w, double lambda) {
  const auto offsets = g.row_offsets();
  double best = 0.0;
  for (std::size_t i = 0; i < static_cast<std::size_t>(g.num_nodes()); ++i) {
    double s = 0.0;
    for (LinkIndex k = offsets[i]; k < offsets[i + 1]; ++k) s += w[static_cast<std::size_t>(k)];
    best = std::max(best, s / lambda);
  }
  return best;
}

std::size_t index_closest_to_zero(const std::vector<cd>& ev) {
  std::size_t best = 0;
  for (std::size_t k = 1; k < ev.size(); ++k) {
    if (std::abs(ev[k]) < std::abs(ev[best])) best = k;
  }
  return best;
}

[[noreturn]] void throw_not_perron_root(double eigenvalue, cd nearest, const char* loop) {
  throw InputError(std::string(loop) + ": eigenvalue (lambda) = " + format_number(eigenvalue) +
                   " is not the Perron root of the weights: W/lambda - I has no zero eigenvalue "
                   "(nearest " +
                   format_number(nearest.real()) + (nearest.imag() < 0 ? " - " : " + ") +
                   format_number(std::abs(nearest.imag())) + "i)");
}

void sort_rightmost_first(std::vector<cd>& ev) {
  std::sort(ev.begin(), ev.end(), [](cd a, cd b) {
    if (a.real() != b.real()) return a.real() > b.real();
    return a.imag() > b.imag();
  });
}

// The stability threshold of a dim x dim closed loop of infinity norm `scale`: the abscissa must
// lie below -margin to be told from a numerically zero mode. Dense: the rounding error of the
// computed eigenvalues, ~ dim eps ||A||, with a safety factor kStableMargin (an absolute 1e-10
// ||A|| wrongly refused loops whose norm is dominated by a large pinning gain: ||A|| = 1e10
// with a slowest mode at -1). Arnoldi: its residual tolerance on the shifted operator (Ritz
// values up to 3 scale) when that is larger.
double stability_margin(double scale, Eigen::Index dim, bool arnoldi) {
  const double rounding =
      kStableMargin * static_cast<double>(dim) * std::numeric_limits<double>::epsilon() * scale;
  return arnoldi ? std::max(rounding, 3.0 * kArnoldiTolerance * scale) : rounding;
}

// Fills abscissa, decay rate and verdict from the non-structural eigenvalues.
void finish(LoopSpectrum& s, const std::vector<cd>& non_structural, double margin) {
  double abscissa = -std::numeric_limits<double>::infinity();
  for (cd z : non_structural) abscissa = std::max(abscissa, z.real());
  s.spectral_abscissa = abscissa;
  s.decay_rate = -abscissa;
  s.stable = s.converged && abscissa < -margin;
}

// ---- Sparse path (Spectra) -------------------------------------------------------------------

// Any linear operator y = f(x) of dimension `dim`, in the form Spectra's GenEigsSolver expects.
template <class F>
class FunctionOp {
 public:
  using Scalar = double;
  FunctionOp(Eigen::Index dim, F f) : dim_(dim), f_(std::move(f)) {}
  Eigen::Index rows() const { return dim_; }
  Eigen::Index cols() const { return dim_; }
  void perform_op(const double* x, double* y) const { f_(x, y); }

 private:
  Eigen::Index dim_;
  F f_;
};

struct ArnoldiResult {
  std::vector<cd> values;
  Eigen::MatrixXcd vectors;  // only when asked for
  bool converged = false;
};

// The `nev` eigenvalues of largest real part of `op` (implicitly restarted Arnoldi). A restart
// with a larger Krylov space is tried when the first run does not converge. Arnoldi cannot
// resolve wanted eigenvalues that are clustered relative to the width of the spectrum (the
// second-order loop with large kP has ~n roots near -kE / (T kP)); it then reports
// converged = false rather than running on.
template <class Op>
ArnoldiResult rightmost_eigenvalues(Op& op, int nev, bool with_vectors) {
  const auto dim = op.rows();
  ArnoldiResult out;
  Eigen::Index ncv = std::min<Eigen::Index>(dim, std::max<Eigen::Index>(2 * nev + 1, 30));
  for (int attempt = 0; attempt < 2; ++attempt) {
    Spectra::GenEigsSolver<Op> eigs(op, nev, ncv);
    eigs.init();
    eigs.compute(Spectra::SortRule::LargestReal, kArnoldiMaxIterations, kArnoldiTolerance,
                 Spectra::SortRule::LargestReal);
    const Eigen::VectorXcd vals = eigs.eigenvalues();  // converged ones only
    out.values.assign(vals.data(), vals.data() + vals.size());
    if (with_vectors && vals.size() > 0) out.vectors = eigs.eigenvectors();
    out.converged = eigs.info() == Spectra::CompInfo::Successful;
    if (out.converged || ncv == dim) break;
    ncv = std::min<Eigen::Index>(dim, 2 * ncv);
  }
  return out;
}

// Dense when small (or too small for Arnoldi: Spectra needs nev <= dim - 2).
bool use_dense(Eigen::Index dim, NodeIndex dense_max_nodes, NodeIndex n, int nev) {
  return n <= dense_max_nodes || dim < nev + 3;
}

// ---- Second order: closed-form roots ---------------------------------------------------------

// Roots of s^2 - b s - c = 0 with b = kP mu, c = (kE/T) mu. The root of larger modulus is
// q = (b + d)/2 with the sign of d = sqrt(b^2 + 4c) chosen to avoid cancellation; the other is
// -c/q (product of the roots is -c).
std::pair<cd, cd> second_order_roots(cd mu, double kp, double ke_over_t) {
  const cd b = kp * mu;
  const cd c = ke_over_t * mu;
  cd d = std::sqrt(b * b + 4.0 * c);
  if ((std::conj(b) * d).real() < 0.0) d = -d;
  const cd q = 0.5 * (b + d);
  if (q == cd(0.0, 0.0)) return {cd(0.0, 0.0), cd(0.0, 0.0)};
  return {q, -c / q};
}

double rightmost_root(std::span<const cd> mus, double kp, double ke_over_t) {
  double best = -std::numeric_limits<double>::infinity();
  for (cd mu : mus) {
    const auto [s1, s2] = second_order_roots(mu, kp, ke_over_t);
    best = std::max({best, s1.real(), s2.real()});
  }
  return best;
}

// Eigenvalues of -L = Wt - I (dense), split into the structural zero mode and the rest.
struct LaplacianSpectrum {
  std::vector<cd> non_structural;  // n - 1 values
  double scale = 0.0;              // ||Wt - I||_inf
};

LaplacianSpectrum dense_laplacian_spectrum(const SecondOrderLoop& loop, const char* name) {
  const Graph& g = *loop.graph;
  Eigen::MatrixXd m = dense_scaled_weights(g, loop.weights, loop.eigenvalue);
  m.diagonal().array() -= 1.0;
  LaplacianSpectrum out;
  out.scale = m.cwiseAbs().rowwise().sum().maxCoeff();
  Eigen::EigenSolver<Eigen::MatrixXd> es(m, /*computeEigenvectors=*/false);
  std::vector<cd> ev(es.eigenvalues().data(), es.eigenvalues().data() + es.eigenvalues().size());
  const std::size_t z = index_closest_to_zero(ev);
  if (std::abs(ev[z]) > kZeroModeTolerance * std::max(out.scale, 1.0)) {
    throw_not_perron_root(loop.eigenvalue, ev[z], name);
  }
  ev.erase(ev.begin() + static_cast<std::ptrdiff_t>(z));
  out.non_structural = std::move(ev);
  return out;
}

// True if some non-structural mu is numerically zero (|mu| < 1e-9 max|mu|): then L has a
// repeated zero eigenvalue (the graph is not strongly connected / has no spanning tree) and no
// gain reaches multiconsensus.
bool has_extra_zero_mode(std::span<const cd> mus) {
  double max_abs = 0.0;
  for (cd mu : mus) max_abs = std::max(max_abs, std::abs(mu));
  for (cd mu : mus) {
    if (std::abs(mu) < 1e-9 * max_abs) return true;
  }
  return false;
}

void validate_second_order(const SecondOrderLoop& loop) {
  constexpr const char* kName = "second-order loop";
  validate_weights(loop.graph, loop.weights, loop.eigenvalue, kName);
  require_positive(loop.power_gain, "second-order loop: power_gain (kP)");
  require_positive(loop.energy_gain, "second-order loop: energy_gain (kE)");
  require_positive(loop.time_scale, "second-order loop: time_scale (T)");
  validate_solver_options(loop.dense_max_nodes, loop.rightmost_count, kName);
}

}  // namespace

// ---- First order -----------------------------------------------------------------------------

LoopSpectrum analyze_first_order(const FirstOrderLoop& loop) {
  constexpr const char* kName = "first-order loop";
  validate_weights(loop.graph, loop.weights, loop.eigenvalue, kName);
  const Graph& g = *loop.graph;
  const auto n = static_cast<std::size_t>(g.num_nodes());
  bool leaderless = true;
  if (!loop.pinning.empty()) {
    if (loop.pinning.size() != n) {
      throw InputError(std::string(kName) + ": " + std::to_string(loop.pinning.size()) +
                       " pinning gains given for " + std::to_string(n) + " agents");
    }
    for (std::size_t i = 0; i < n; ++i) {
      const double b = loop.pinning[i];
      // b_i < 0 is the paper's sign error (+ k b (V - kappa V^r)): it makes the loop unstable.
      if (!std::isfinite(b) || b < 0.0) {
        throw InputError(std::string(kName) + ": pinning gain of agent " +
                         g.id(static_cast<NodeIndex>(i)) + " = " + format_number(b) +
                         " must be finite and >= 0");
      }
      if (b > 0.0) leaderless = false;
    }
  }
  require_positive(loop.gain, std::string(kName) + ": gain");
  validate_solver_options(loop.dense_max_nodes, loop.rightmost_count, kName);

  const double gain = loop.gain;
  const double inv_lambda = 1.0 / loop.eigenvalue;
  double max_b = 0.0;
  for (double b : loop.pinning) max_b = std::max(max_b, b);
  // ||g (Wt - I - B)||_inf <= g (max row sum of Wt + 1 + max b).
  const double scale = gain * (max_row_sum(g, loop.weights, loop.eigenvalue) + 1.0 + max_b);

  LoopSpectrum out;
  out.structural_zero_modes = leaderless ? 1 : 0;
  const int nev = loop.rightmost_count + (leaderless ? 1 : 0);
  std::vector<cd> ev;
  if (use_dense(static_cast<Eigen::Index>(n), loop.dense_max_nodes, g.num_nodes(), nev)) {
    Eigen::MatrixXd a = dense_scaled_weights(g, loop.weights, loop.eigenvalue);
    a.diagonal().array() -= 1.0;
    for (std::size_t i = 0; i < loop.pinning.size(); ++i) {
      a(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(i)) -= loop.pinning[i];
    }
    a *= gain;
    Eigen::EigenSolver<Eigen::MatrixXd> es(a, /*computeEigenvectors=*/false);
    ev.assign(es.eigenvalues().data(), es.eigenvalues().data() + es.eigenvalues().size());
    out.complete = true;
  } else {
    // Arnoldi on A + c I: the Krylov spaces and the LargestReal selection are shift-invariant,
    // but Spectra's convergence test is relative (tol * |theta|) and could never be met by a
    // Ritz value at the structural 0. Every eigenvalue has |Re| <= scale, so with c = 2 scale
    // the wanted ones sit in [scale, 3 scale] and the test is an absolute ~tol * scale.
    const double shift = 2.0 * scale;
    auto f = [&g, &loop, gain, inv_lambda, shift](const double* x, double* y) {
      apply_scaled_weights(g, loop.weights, inv_lambda, x, y);
      const auto nn = static_cast<std::size_t>(g.num_nodes());
      for (std::size_t i = 0; i < nn; ++i) {
        const double b = loop.pinning.empty() ? 0.0 : loop.pinning[i];
        y[i] = gain * (y[i] - x[i] - b * x[i]) + shift * x[i];
      }
    };
    FunctionOp<decltype(f)> op(static_cast<Eigen::Index>(n), f);
    ArnoldiResult r = rightmost_eigenvalues(op, nev, false);
    for (cd z : r.values) ev.push_back(z - shift);
    out.converged = r.converged;
    out.complete = false;
  }
  sort_rightmost_first(ev);
  std::vector<cd> rest = ev;
  if (leaderless && !rest.empty()) {
    // W/lambda - I has the simple eigenvalue 0 (right vector v) on a strongly connected graph.
    const std::size_t z = index_closest_to_zero(rest);
    if (out.converged && std::abs(rest[z]) > kZeroModeTolerance * scale) {
      throw_not_perron_root(loop.eigenvalue, rest[z] / gain, kName);
    }
    rest.erase(rest.begin() + static_cast<std::ptrdiff_t>(z));
  }
  out.eigenvalues = std::move(ev);
  finish(out, rest, stability_margin(scale, static_cast<Eigen::Index>(n), !out.complete));
  return out;
}

// ---- Second order ----------------------------------------------------------------------------

double second_order_gain_bound(std::span<const cd> laplacian_eigenvalues) {
  double max_abs = 0.0;
  for (cd mu : laplacian_eigenvalues) max_abs = std::max(max_abs, std::abs(mu));
  double bound = 0.0;
  for (cd mu : laplacian_eigenvalues) {
    const double a = std::abs(mu);
    if (a < 1e-9 * max_abs || a == 0.0) continue;  // the structural zero mode
    // A non-zero mu with Re >= 0 cannot be stabilised by any gain (for lambda = rho(W) it does
    // not occur): report an infinite bound.
    if (mu.real() >= 0.0) return std::numeric_limits<double>::infinity();
    if (mu.imag() == 0.0) continue;  // real mu: both roots are in the left half plane
    bound = std::max(bound, mu.imag() * mu.imag() / (-mu.real() * a * a));
  }
  return bound;
}

SecondOrderAnalysis analyze_second_order(const SecondOrderLoop& loop) {
  constexpr const char* kName = "second-order loop";
  validate_second_order(loop);
  const Graph& g = *loop.graph;
  const auto n = static_cast<Eigen::Index>(g.num_nodes());
  const double kp = loop.power_gain, ke = loop.energy_gain, t = loop.time_scale;
  const double ke_over_t = ke / t;
  const double row = max_row_sum(g, loop.weights, loop.eigenvalue);
  // ||A||_inf of the 2n x 2n matrix [[0, I/T], [-kE L, -kP L]], ||L||_inf <= 1 + row.
  const double scale = std::max(1.0 / t, (kp + ke) * (1.0 + row));

  SecondOrderAnalysis out;
  out.gain_ratio = kp * kp * t / ke;
  LoopSpectrum& cl = out.closed_loop;
  cl.structural_zero_modes = 2;

  if (use_dense(2 * n, loop.dense_max_nodes, g.num_nodes(), loop.rightmost_count)) {
    const LaplacianSpectrum lap = dense_laplacian_spectrum(loop, kName);
    std::vector<cd> roots;
    roots.reserve(2 * static_cast<std::size_t>(n));
    for (cd mu : lap.non_structural) {
      const auto [s1, s2] = second_order_roots(mu, kp, ke_over_t);
      roots.push_back(s1);
      roots.push_back(s2);
    }
    std::vector<cd> all = roots;
    all.push_back(cd(0.0, 0.0));  // the structural double root (Jordan block at 0)
    all.push_back(cd(0.0, 0.0));
    sort_rightmost_first(all);
    cl.eigenvalues = std::move(all);
    cl.complete = true;
    finish(cl, roots, 0.0);  // the verdict is set below from the gain condition

    const double bound = has_extra_zero_mode(lap.non_structural)
                             ? std::numeric_limits<double>::infinity()
                             : second_order_gain_bound(lap.non_structural);
    out.gain_bound = bound;
    out.condition_holds = out.gain_ratio > bound;
    out.min_power_gain = std::sqrt(bound * ke_over_t);
    out.laplacian_eigenvalues = lap.non_structural;
    // The roots come in closed form from the mu, not from a 2n x 2n eigensolver, so their
    // error is not ~ eps ||A||: with kP = 1e8, kE = 1 the slowest root -kE/(T kP) = -1e-8 is
    // exact to rounding while ||A|| ~ 1e8. The verdict is the theorem's (Yu, Chen, Cao): every
    // pair is in the open left half plane iff the condition holds, with a numerically zero extra
    // mu (no gain can help) already giving an infinite bound; the computed abscissa must agree.
    cl.stable = *out.condition_holds && cl.spectral_abscissa < 0.0;
    return out;
  }

  // Sparse path. The double zero of the closed loop is a Jordan block, which Arnoldi resolves
  // only to ~sqrt(eps) and never "converges" on; deflate it first. With v the right Perron vector
  // of Wt, X = [(v, 0), (0, T v)] spans the structural invariant subspace, A X = X J with
  // J = [[0, 1], [0, 0]]. By Brauer's theorem (block form), A - X (J + sigma I)(X^T X)^{-1} X^T has
  // the eigenvalues of A with the double 0 moved to -sigma and all others unchanged.
  const double inv_lambda = 1.0 / loop.eigenvalue;
  std::vector<double> v(static_cast<std::size_t>(n));
  {
    auto f = [&g, &loop, inv_lambda](const double* x, double* y) {
      apply_scaled_weights(g, loop.weights, inv_lambda, x, y);
    };
    FunctionOp<decltype(f)> op(n, f);
    ArnoldiResult r = rightmost_eigenvalues(op, 1, true);
    if (r.values.empty()) {
      cl.converged = false;
      finish(cl, {}, stability_margin(scale, 2 * n, true));
      cl.spectral_abscissa = std::numeric_limits<double>::quiet_NaN();
      cl.decay_rate = std::numeric_limits<double>::quiet_NaN();
      return out;
    }
    // Wt has Perron root 1 when lambda = rho(W).
    if (std::abs(r.values[0] - 1.0) > kZeroModeTolerance * std::max(1.0, row)) {
      throw_not_perron_root(loop.eigenvalue, r.values[0] - 1.0, kName);
    }
    double sum = 0.0;
    for (Eigen::Index i = 0; i < n; ++i) sum += r.vectors(i, 0).real();
    for (Eigen::Index i = 0; i < n; ++i) {
      v[static_cast<std::size_t>(i)] = r.vectors(i, 0).real() * (sum < 0 ? -1.0 : 1.0);
    }
  }
  double vv = 0.0;
  for (double x : v) vv += x * x;
  const double sigma = scale;
  const double shift = 2.0 * scale;  // as in the first-order path: keep |theta| away from 0
  auto f = [&g, &loop, &v, vv, inv_lambda, kp, ke, t, sigma, shift](const double* x, double* y) {
    const auto nn = static_cast<std::size_t>(g.num_nodes());
    const double* e = x;
    const double* p = x + nn;
    double* ye = y;
    double* yp = y + nn;
    // yp <- Wt e (scratch in ye), then Wt p.
    apply_scaled_weights(g, loop.weights, inv_lambda, e, ye);
    for (std::size_t i = 0; i < nn; ++i) yp[i] = -ke * (e[i] - ye[i]);  // -kE L e
    std::vector<double> wp(nn);
    apply_scaled_weights(g, loop.weights, inv_lambda, p, wp.data());
    double ve = 0.0, vp = 0.0;
    for (std::size_t i = 0; i < nn; ++i) {
      yp[i] += -kp * (p[i] - wp[i]);  // -kP L p
      ye[i] = p[i] / t;
      ve += v[i] * e[i];
      vp += v[i] * p[i];
    }
    // Deflation: c = (X^T X)^{-1} X^T x = (v.e / |v|^2, v.p / (T |v|^2)), then subtract
    // X (J + sigma I) c = ((sigma c1 + c2) v, sigma c2 T v).
    const double c1 = ve / vv, c2 = vp / (t * vv);
    for (std::size_t i = 0; i < nn; ++i) {
      ye[i] -= (sigma * c1 + c2) * v[i];
      yp[i] -= sigma * c2 * t * v[i];
      ye[i] += shift * e[i];
      yp[i] += shift * p[i];
    }
  };
  FunctionOp<decltype(f)> op(2 * n, f);
  ArnoldiResult r = rightmost_eigenvalues(op, loop.rightmost_count, false);
  std::vector<cd> ev;
  for (cd z : r.values) ev.push_back(z - shift);
  cl.converged = r.converged;
  cl.complete = false;
  finish(cl, ev, stability_margin(scale, 2 * n, true));
  // Report the (deflated) structural double 0 as in the dense path.
  ev.push_back(cd(0.0, 0.0));
  ev.push_back(cd(0.0, 0.0));
  sort_rightmost_first(ev);
  cl.eigenvalues = std::move(ev);
  return out;  // gain bound needs every mu: unknown here
}

// ---- Gain recommendation ---------------------------------------------------------------------

GainRecommendation recommend_power_gain(const SecondOrderLoop& loop, double margin,
                                        double max_power_gain) {
  constexpr const char* kName = "recommend_power_gain";
  validate_second_order(loop);
  if (!std::isfinite(margin) || margin < 0.0) {
    throw InputError(std::string(kName) + ": margin = " + format_number(margin) +
                     " must be finite and >= 0");
  }
  require_positive(max_power_gain, std::string(kName) + ": max_power_gain");
  if (loop.graph->num_nodes() > loop.dense_max_nodes) {
    throw InputError(std::string(kName) + ": needs the full spectrum, but " +
                     std::to_string(loop.graph->num_nodes()) +
                     " agents exceed dense_max_nodes = " + std::to_string(loop.dense_max_nodes));
  }
  const double ke_over_t = loop.energy_gain / loop.time_scale;
  const LaplacianSpectrum lap = dense_laplacian_spectrum(loop, kName);
  GainRecommendation rec;
  rec.energy_gain = loop.energy_gain;
  rec.max_power_gain = max_power_gain;
  if (has_extra_zero_mode(lap.non_structural)) {
    rec.min_power_gain = std::numeric_limits<double>::infinity();
    rec.reason =
        "I - W/lambda has a repeated zero eigenvalue (graph not strongly connected?); no power "
        "gain reaches multiconsensus";
    return rec;
  }
  const double bound = second_order_gain_bound(lap.non_structural);
  const double k_min = std::sqrt(bound * ke_over_t);
  rec.min_power_gain = k_min;
  // kP^2 T / kE > bound  <=>  kP > k_min; the margin keeps the pairs off the imaginary axis.
  double lo = k_min * (1.0 + margin);
  if (!(lo > 0.0)) lo = std::min(1e-3, 1e-3 * max_power_gain);  // all mu real: any kP > 0 works
  const double hi = max_power_gain;
  if (!(lo <= hi)) {
    rec.reason = "the smallest admissible power gain " + format_number(lo) +
                 " (= sqrt(bound kE / T) (1 + margin), bound " + format_number(bound) +
                 ") exceeds max_power_gain = " + format_number(hi);
    return rec;
  }

  // decay(kP) = -max Re over all non-structural roots: a minimum of smooth functions, hence
  // possibly with kinks and more than one local maximum. A log-spaced scan brackets the best
  // point, golden-section (in log kP) refines it inside the bracket.
  auto decay = [&](double log_k) {
    return -rightmost_root(lap.non_structural, std::exp(log_k), ke_over_t);
  };
  const double a0 = std::log(lo), b0 = std::log(hi);
  constexpr int kScan = 64;
  int best = 0;
  double best_val = -std::numeric_limits<double>::infinity();
  std::vector<double> grid(kScan + 1);
  for (int i = 0; i <= kScan; ++i) {
    grid[static_cast<std::size_t>(i)] = (i == kScan) ? b0 : a0 + (b0 - a0) * i / kScan;
    const double d = decay(grid[static_cast<std::size_t>(i)]);
    if (d > best_val) best_val = d, best = i;
  }
  double best_x = grid[static_cast<std::size_t>(best)];
  if (b0 > a0) {
    double a = grid[static_cast<std::size_t>(std::max(best - 1, 0))];
    double b = grid[static_cast<std::size_t>(std::min(best + 1, kScan))];
    const double r = (std::sqrt(5.0) - 1.0) / 2.0;
    double x1 = b - r * (b - a), x2 = a + r * (b - a);
    double f1 = decay(x1), f2 = decay(x2);
    for (int it = 0; it < 100 && (b - a) > 1e-12 * std::max(1.0, std::abs(a)); ++it) {
      if (f1 < f2) {
        a = x1, x1 = x2, f1 = f2;
        x2 = a + r * (b - a), f2 = decay(x2);
      } else {
        b = x2, x2 = x1, f2 = f1;
        x1 = b - r * (b - a), f1 = decay(x1);
      }
    }
    const double xm = f1 > f2 ? x1 : x2;
    const double fm = std::max(f1, f2);
    if (fm > best_val) best_val = fm, best_x = xm;
  }
  rec.feasible = true;
  rec.power_gain = std::clamp(std::exp(best_x), lo, hi);
  rec.decay_rate = -rightmost_root(lap.non_structural, *rec.power_gain, ke_over_t);
  return rec;
}

}  // namespace perron
