// Perron root and vector of a non-negative irreducible matrix A on a graph's pattern.
//
// Governing equation: A x = rho x with x > 0 (Perron-Frobenius: for irreducible A >= 0 the
// spectral radius rho is a simple eigenvalue with a positive eigenvector, and any positive
// eigenvector belongs to rho). Certificate: for every positive x the Collatz-Wielandt bounds
//     min_i (Ax)_i / x_i  <=  rho  <=  max_i (Ax)_i / x_i
// hold, and they meet exactly at the Perron vector; we report them for the returned vector.
//
// Method, and why.
//  * Imprimitive graphs (period p > 1, e.g. the directed ring, p = n) have p eigenvalues
//    rho e^{2 pi i k / p} on the spectral circle. Power iteration on A oscillates; on A + I it
//    converges at the rate |1 + e^{2 pi i / p}| / 2 = cos(pi / p) = 1 - O(1/p^2), i.e. ~10^9
//    sweeps for a 10^4-ring. Krylov methods (Arnoldi) do not rescue this either: separating rho
//    from n points spread evenly on a circle needs a polynomial of degree ~n, i.e. a Krylov space
//    of dimension ~n (dense n x n Hessenberg work).
//    Instead we use the cyclic structure exactly: the nodes split into p cyclic classes
//    C_0..C_{p-1} (BFS depth mod p) and every link goes from C_r to C_{r+1 mod p}. Hence
//    B = A^p restricted to C_0 is primitive with Perron root rho^p, and its Perron vector is the
//    restriction of A's. One application of B is p sparse sweeps, each touching only the links
//    into the next class: m multiply-adds in total, the cost of one ordinary SpMV. Power
//    iteration on B converges at the rate of the non-peripheral spectrum (a ring converges in
//    one application, whatever its weights); the vector on C_r is then recovered as
//    (A/rho)^r x_0. For p = 1 this is plain power iteration on A (no shift: for random digraphs
//    the non-Perron eigenvalues fill a disc around 0, so any shift s > 0 only worsens the ratio
//    (|lambda_2| + s) / (rho + s)).
//  * Primitive graphs that mix well (random digraphs: |lambda_2| / rho ~ 1/sqrt(mean degree))
//    reach a relative Collatz-Wielandt gap of 1e-12 in a few tens of sweeps, which is cheaper
//    than any Krylov method at 10^6 nodes (Arnoldi adds O(n ncv) orthogonalisation per step and
//    O(n ncv) memory).
//  * Power iteration is monitored through its CW gap (monotone in exact arithmetic). If it has
//    not converged after kProbeApplications (or the probe's observed rate predicts more than
//    kPowerExtension sweeps), the spectrum is hard for powers: eigenvalues near the circle
//    |z| = rho (a long ring with one chord: ratio 1 - O(1/n^2)), near -rho (feeders: a
//    bipartite tree plus a few one-way chords, whose Perron vector is localised on a hub and
//    spans 20 decades), or a small real gap (weakly joined clusters). Then, in order:
//      1. Noda iteration (shifted inverse iteration on the M-matrix sigma I - A, sigma >= rho)
//         with a sparse LU, when a symbolic count shows the LU is cheap (rings with chords,
//         stars, trees). It converges quadratically whatever the spectrum, and the M-matrix
//         solve gives every component to relative accuracy, which the certificate needs.
//      2. Otherwise (dense factors: random graphs, feeders with many random chords) an
//         explicitly restarted Arnoldi (Eigen only) on B, selecting the largest real part
//         (rho is the only eigenvalue with Re = rho, so -rho cannot be picked), and then power
//         steps on B + c I from |Ritz vector|, with the shift c >= 0 that minimises the
//         contraction over the Ritz values: Arnoldi fixes rho and the large components, the
//         non-negative power steps make the small ones accurate to the relative level the CW
//         bracket needs.
//  * Stops on CW gap <= tolerance / 4 (headroom for the final recomputation), on stagnation at
//    the rounding floor, or when the shared budget max_iterations (operator applications and
//    linear solves of all stages together) is spent. Non-convergence is reported
//    (converged = false), never thrown.
#include "perron/perron_root.hpp"

#include <fmt/format.h>

#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <Eigen/OrderingMethods>
#include <Eigen/SparseCore>
#include <Eigen/SparseLU>
#include <algorithm>
#include <cmath>
#include <complex>
#include <limits>
#include <numeric>
#include <string>

#include "perron/connectivity.hpp"
#include "perron/error.hpp"

namespace perron {

void PerronOptions::validate() const {
  if (!std::isfinite(tolerance) || tolerance <= 0.0 || tolerance >= 1.0) {
    throw InputError(
        fmt::format("perron tolerance must be finite and in (0, 1), got {}", tolerance));
  }
  if (max_iterations < 1) {
    throw InputError(fmt::format("perron max_iterations must be >= 1, got {}", max_iterations));
  }
}

namespace {

constexpr int kProbeApplications = 100;   // power steps before trying Arnoldi
constexpr double kPowerExtension = 5000;  // predicted power steps still preferred over LU
constexpr int kStagnationWindow = 500;    // stop when the best gap has not improved for this long

// A on a CSR: (A x)_i = sum_{k in row i} vals[k] x[cols[k]]; vals empty means all ones.
// Below this many rows a sweep is too short for threads to pay.
constexpr std::size_t kParallelMinRows = 20000;

struct Csr {
  NodeIndex n = 0;
  std::span<const LinkIndex> offsets;
  std::span<const NodeIndex> cols;
  std::span<const double> vals;

  double row(const double* x, std::size_t i) const {
    const auto b = static_cast<std::size_t>(offsets[i]);
    const auto e = static_cast<std::size_t>(offsets[i + 1]);
    double s = 0.0;
    if (vals.empty()) {
      for (std::size_t k = b; k < e; ++k) s += x[cols[k]];
    } else {
      for (std::size_t k = b; k < e; ++k) s += vals[k] * x[cols[k]];
    }
    return s;
  }

  // The same row sum, compensated (Neumaier): for the certificate, whose bracket must not be
  // widened by the rounding of a long row (a star's centre sums 10^5 terms, where the naive
  // sum's relative error ~1e-11 exceeds the 1e-12 tolerance).
  double row_compensated(const double* x, std::size_t i) const {
    const auto b = static_cast<std::size_t>(offsets[i]);
    const auto e = static_cast<std::size_t>(offsets[i + 1]);
    double s = 0.0, c = 0.0;
    for (std::size_t k = b; k < e; ++k) {
      const double t = vals.empty() ? x[cols[k]] : vals[k] * x[cols[k]];
      const double u = s + t;
      c += std::abs(s) >= std::abs(t) ? (s - u) + t : (t - u) + s;
      s = u;
    }
    return s + c;
  }
};

// Cyclic classes: every link j -> i (j in row i) satisfies class(i) = class(j) + 1 mod p.
struct Classes {
  NodeIndex period = 1;
  std::vector<NodeIndex> order;    // nodes grouped by class, ascending inside a class
  std::vector<std::size_t> start;  // size period + 1: class r is order[start[r], start[r+1])
  std::size_t size0() const { return start[1]; }
};

Classes cyclic_classes(const Csr& a, NodeIndex period) {
  const auto n = static_cast<std::size_t>(a.n);
  Classes c;
  c.period = period;
  std::vector<NodeIndex> cls(n, -1);
  if (period == 1) {
    cls.assign(n, 0);
  } else {
    // BFS from node 0 backwards along links (row i lists the sources j of links j -> i).
    std::vector<NodeIndex> queue;
    queue.reserve(n);
    queue.push_back(0);
    cls[0] = 0;
    for (std::size_t h = 0; h < queue.size(); ++h) {
      const auto i = static_cast<std::size_t>(queue[h]);
      for (auto k = a.offsets[i]; k < a.offsets[i + 1]; ++k) {
        const auto j = static_cast<std::size_t>(a.cols[static_cast<std::size_t>(k)]);
        if (cls[j] < 0) {
          cls[j] = (cls[i] + period - 1) % period;
          queue.push_back(static_cast<NodeIndex>(j));
        }
      }
    }
  }
  if (std::find(cls.begin(), cls.end(), -1) != cls.end()) {
    throw InputError(
        "graph is not strongly connected (some agent cannot reach agent 0; the connectivity "
        "check was skipped by the caller)");
  }
  c.start.assign(static_cast<std::size_t>(period) + 1, 0);
  for (NodeIndex r : cls) ++c.start[static_cast<std::size_t>(r) + 1];
  for (std::size_t r = 0; r < static_cast<std::size_t>(period); ++r) c.start[r + 1] += c.start[r];
  std::vector<std::size_t> fill(c.start.begin(), c.start.end() - 1);
  c.order.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    c.order[fill[static_cast<std::size_t>(cls[i])]++] = static_cast<NodeIndex>(i);
  }
  return c;
}

// B = A^p restricted to C_0, applied matrix-free (for p = 1, B = A). perform_op applies
// (A / scale)^p (for Arnoldi and the shifted power steps).
class ReducedOperator {
 public:
  using Scalar = double;

  ReducedOperator(const Csr& a, const Classes& c)
      : a_(a), c_(c), work_(c.period > 1 ? static_cast<std::size_t>(a.n) : 0) {}

  Eigen::Index rows() const { return static_cast<Eigen::Index>(c_.size0()); }
  Eigen::Index cols() const { return rows(); }

  void perform_op(const double* x_in, double* y_out) const { sweep(x_in, y_out, false, scale); }

  // y = B x / s with s the product of the per-class maxima (each class is normalised to max 1
  // after it is computed, so nothing overflows however large p is); returns log s.
  double apply_normalised(const double* x_in, double* y_out) const {
    return sweep(x_in, y_out, true, 1.0);
  }

  // The full-length vector x_r = (A / rho)^r x_0 on class r, for a C_0 vector x0.
  std::vector<double> expand(const std::vector<double>& x0, double rho) const {
    const auto n = static_cast<std::size_t>(a_.n);
    std::vector<double> full(n);
    if (c_.period == 1) return x0;
    const double inv = 1.0 / rho;
    for (std::size_t l = 0; l < c_.size0(); ++l)
      full[static_cast<std::size_t>(c_.order[l])] = x0[l];
    for (std::size_t r = 1; r < static_cast<std::size_t>(c_.period); ++r) {
      for (std::size_t q = c_.start[r]; q < c_.start[r + 1]; ++q) {
        const auto i = static_cast<std::size_t>(c_.order[q]);
        full[i] = a_.row(full.data(), i) * inv;
      }
    }
    return full;
  }

  double scale = 1.0;  // for perform_op
  mutable long long applications = 0;

 private:
  double sweep(const double* x_in, double* y_out, bool normalise, double fixed_scale) const {
    ++applications;
    const std::size_t n0 = c_.size0();
    // log s = sum of up to p logs: compensated (Neumaier) summation, because a naive sum over a
    // 10^4-ring loses ~1e-11 in rho^p, which would show directly in the CW gap.
    double log_scale = 0.0, log_comp = 0.0;
    auto add_log = [&](double v) {
      const double t = log_scale + v;
      log_comp += std::abs(log_scale) >= std::abs(v) ? (log_scale - t) + v : (v - t) + log_scale;
      log_scale = t;
    };
    const double inv_fixed = 1.0 / fixed_scale;
    const double* src = x_in;  // for p = 1, C_0 is every node in index order
    if (c_.period > 1) {
      double* w = work_.data();
      for (std::size_t l = 0; l < n0; ++l) w[static_cast<std::size_t>(c_.order[l])] = x_in[l];
      for (std::size_t r = 1; r < static_cast<std::size_t>(c_.period); ++r) {
        double mx = 0.0;
        for (std::size_t q = c_.start[r]; q < c_.start[r + 1]; ++q) {
          const auto i = static_cast<std::size_t>(c_.order[q]);
          const double v = a_.row(w, i) * inv_fixed;
          w[i] = v;
          mx = std::max(mx, v);
        }
        if (normalise && mx > 0.0) {
          const double inv = 1.0 / mx;
          for (std::size_t q = c_.start[r]; q < c_.start[r + 1]; ++q) {
            w[static_cast<std::size_t>(c_.order[q])] *= inv;
          }
          add_log(std::log(mx));
        }
      }
      src = w;
    }
    // The sweep over C_0 is the whole cost on primitive graphs: rows are independent, and a max
    // reduction is exact, so threads change nothing in the result.
    double mx = 0.0;
    const bool identity = c_.period == 1;  // then order[l] == l
    [[maybe_unused]] const bool parallel = n0 >= kParallelMinRows;
    const auto count = static_cast<std::ptrdiff_t>(n0);
#ifdef _OPENMP
#pragma omp parallel for schedule(static) reduction(max : mx) if (parallel)
#endif
    for (std::ptrdiff_t ll = 0; ll < count; ++ll) {
      const auto l = static_cast<std::size_t>(ll);
      const auto i = identity ? l : static_cast<std::size_t>(c_.order[l]);
      const double v = a_.row(src, i) * inv_fixed;
      y_out[l] = v;
      mx = std::max(mx, v);
    }
    if (normalise && mx > 0.0) {
      const double inv = 1.0 / mx;
#ifdef _OPENMP
#pragma omp parallel for schedule(static) if (parallel)
#endif
      for (std::ptrdiff_t l = 0; l < count; ++l) y_out[l] *= inv;
      add_log(std::log(mx));
    }
    return log_scale + log_comp;
  }

  const Csr& a_;
  const Classes& c_;
  mutable std::vector<double> work_;
};

// State of the power iteration on B: the current C_0 vector (max 1) and, for the best vector
// seen so far, its CW gap on B and the estimate log(rho).
struct PowerState {
  std::vector<double> u;
  std::vector<double> best;
  double best_gap = std::numeric_limits<double>::infinity();
  double best_log_rho = 0.0;
  long long best_at = 0;
  std::vector<double> history;  // CW gap of B after each application
};

// Runs power steps on B until gap <= target, stagnation, or `budget` applications.
void power_iterate(const ReducedOperator& op, NodeIndex period, PowerState& s, double target,
                   long long budget) {
  std::vector<double> v(s.u.size());
  const long long stop_at = op.applications + budget;
  while (op.applications < stop_at) {
    const double log_s = op.apply_normalised(s.u.data(), v.data());
    // CW bounds of B at u: (B u)_i / u_i = exp(log_s) v_i / u_i.
    double rmin = std::numeric_limits<double>::infinity(), rmax = 0.0;
    const auto count = static_cast<std::ptrdiff_t>(v.size());
    [[maybe_unused]] const bool parallel = v.size() >= kParallelMinRows;
#ifdef _OPENMP
#pragma omp parallel for schedule(static) reduction(min : rmin) reduction(max : rmax) if (parallel)
#endif
    for (std::ptrdiff_t ll = 0; ll < count; ++ll) {
      const auto l = static_cast<std::size_t>(ll);
      const double r = s.u[l] > 0.0 ? v[l] / s.u[l] : std::numeric_limits<double>::infinity();
      rmin = std::min(rmin, r);
      rmax = std::max(rmax, r);
    }
    const bool finite = rmin > 0.0 && std::isfinite(rmax) && std::isfinite(log_s);
    const double gap = finite ? 1.0 - rmin / rmax : 1.0;
    s.history.push_back(gap);
    if (finite && gap < s.best_gap) {
      s.best = s.u;
      s.best_gap = gap;
      // Centre the estimate in the bracket: log rho^p = log_s + (log rmin + log rmax) / 2.
      s.best_log_rho = (log_s + 0.5 * (std::log(rmin) + std::log(rmax))) / period;
      s.best_at = op.applications;
    }
    s.u.swap(v);
    if (s.best_gap <= target) return;
    if (op.applications - s.best_at > kStagnationWindow) return;
  }
}

// Explicitly restarted Arnoldi on B / scale^p (scale = the current estimate of rho), started
// from the best power vector. Krylov polynomials of degree k separate rho from a cluster near it
// (two weakly joined clusters: lambda_2 close to rho) and from -rho (near-bipartite graphs such
// as a feeder, whose Perron vector is localised on a hub) far better than powers. Selection is
// by largest real part: for A >= 0 every eigenvalue satisfies Re(mu) <= |mu| <= rho with
// equality only at mu = rho, so this picks rho even when -rho (nearly) ties it in modulus.
// On return s.u holds |Ritz vector| (max 1) and `ritz` the Ritz values of the last cycle (in
// units of scale^p), which steer the shift of the following power steps. Returns false when no
// usable real Ritz pair appeared.
constexpr Eigen::Index kArnoldiDimension = 30;
constexpr int kArnoldiCycles = 60;

bool arnoldi(ReducedOperator& op, PowerState& s, long long budget,
             std::vector<std::complex<double>>& ritz) {
  const auto n0 = op.rows();
  if (n0 < 3) return false;
  // The basis costs n0 (k + 1) doubles: keep it below ~256 MB.
  const Eigen::Index k = std::min<Eigen::Index>(
      {n0 - 1, kArnoldiDimension, std::max<Eigen::Index>(5, Eigen::Index(32'000'000) / n0 - 1)});
  if (budget < k) return false;
  op.scale = std::exp(s.best_log_rho);
  Eigen::MatrixXd v(n0, k + 1);
  Eigen::MatrixXd h = Eigen::MatrixXd::Zero(k + 1, k);
  Eigen::VectorXd x = Eigen::Map<const Eigen::VectorXd>(s.best.data(), n0);
  Eigen::VectorXd w(n0);
  bool found = false;
  for (int cycle = 0; cycle < kArnoldiCycles && budget >= k; ++cycle) {
    const double xn = x.norm();
    if (!(xn > 0.0) || !std::isfinite(xn)) return found;
    v.col(0) = x / xn;
    h.setZero();
    Eigen::Index m = k;  // dimension actually built (smaller on an invariant subspace)
    for (Eigen::Index j = 0; j < k; ++j) {
      op.perform_op(v.col(j).data(), w.data());
      --budget;
      // Modified Gram-Schmidt, twice ("twice is enough" for orthogonality to rounding).
      for (int pass = 0; pass < 2; ++pass) {
        for (Eigen::Index i = 0; i <= j; ++i) {
          const double c = v.col(i).dot(w);
          h(i, j) += c;
          w -= c * v.col(i);
        }
      }
      const double hn = w.norm();
      h(j + 1, j) = hn;
      if (!(hn > 1e-14 * h.col(j).head(j + 1).norm())) {
        m = j + 1;
        break;
      }
      v.col(j + 1) = w / hn;
    }
    Eigen::EigenSolver<Eigen::MatrixXd> es(h.topLeftCorner(m, m));
    if (es.info() != Eigen::Success) return found;
    Eigen::Index best = 0;
    es.eigenvalues().real().maxCoeff(&best);
    const std::complex<double> theta = es.eigenvalues()(best);
    if (!(theta.real() > 0.0) || std::abs(theta.imag()) > 1e-8 * theta.real()) return found;
    // The eigenvector of a real eigenvalue comes with an arbitrary complex phase: remove it.
    Eigen::VectorXcd z = es.eigenvectors().col(best);
    Eigen::Index big = 0;
    z.cwiseAbs().maxCoeff(&big);
    z *= std::conj(z(big)) / std::abs(z(big));
    const Eigen::VectorXd y = z.real();
    x = (v.leftCols(m) * y).cwiseAbs();
    ritz.assign(es.eigenvalues().data(), es.eigenvalues().data() + m);
    found = true;
    // Residual of the Ritz pair: ||B V y - theta V y|| = h(k, k-1) |y_(k-1)| / ||y|| (zero on an
    // invariant subspace, m < k).
    const double res = m < k ? 0.0 : h(k, k - 1) * std::abs(y(k - 1)) / y.norm();
    if (res <= 1e-14 * theta.real()) break;
  }
  const double mx = x.maxCoeff();
  if (!(mx > 0.0) || !std::isfinite(mx)) return false;
  x /= mx;
  s.u.assign(x.data(), x.data() + n0);
  return found;
}

// The shift c >= 0 that minimises the power iteration's contraction on B + c I,
//     max over Ritz values mu != theta of |mu + c| / (theta + c),
// found on a grid (the function is cheap and the minimiser need not be exact). c = 0 when no
// shift helps. Every shift c >= 0 keeps B + c I non-negative, so positivity is kept.
double best_shift(const std::vector<std::complex<double>>& ritz) {
  if (ritz.size() < 2) return 0.0;
  std::size_t top = 0;
  for (std::size_t i = 1; i < ritz.size(); ++i) {
    if (ritz[i].real() > ritz[top].real()) top = i;
  }
  const double theta = ritz[top].real();
  double best_c = 0.0, best_rate = std::numeric_limits<double>::infinity();
  for (int g = 0; g <= 400; ++g) {
    const double c = theta * g / 200.0;  // c in [0, 2 theta]
    double rate = 0.0;
    for (std::size_t i = 0; i < ritz.size(); ++i) {
      if (i != top) rate = std::max(rate, std::abs(ritz[i] + c) / (theta + c));
    }
    if (rate < best_rate) {
      best_rate = rate;
      best_c = c;
    }
  }
  return best_c;
}

// Power steps on B + c I (B scaled by op.scale^p, so that its Perron root is ~1): the CW bounds
// are those of B at u, u_next = B u + c u. Same stopping rules as power_iterate.
void shifted_power(ReducedOperator& op, NodeIndex period, PowerState& s, double c, double target,
                   long long budget) {
  std::vector<double> w(s.u.size());
  const double log_scale = std::log(op.scale);
  const long long stop_at = op.applications + budget;
  s.best_at = op.applications;
  while (op.applications < stop_at) {
    op.perform_op(s.u.data(), w.data());
    double rmin = std::numeric_limits<double>::infinity(), rmax = 0.0, mx = 0.0;
    for (std::size_t l = 0; l < w.size(); ++l) {
      const double r = s.u[l] > 0.0 ? w[l] / s.u[l] : std::numeric_limits<double>::infinity();
      rmin = std::min(rmin, r);
      rmax = std::max(rmax, r);
    }
    const bool finite = rmin > 0.0 && std::isfinite(rmax);
    const double gap = finite ? 1.0 - rmin / rmax : 1.0;
    if (finite && gap < s.best_gap) {
      s.best = s.u;
      s.best_gap = gap;
      s.best_log_rho = log_scale + 0.5 * (std::log(rmin) + std::log(rmax)) / period;
      s.best_at = op.applications;
    }
    for (std::size_t l = 0; l < w.size(); ++l) {
      w[l] += c * s.u[l];
      mx = std::max(mx, w[l]);
    }
    if (!(mx > 0.0) || !std::isfinite(mx)) return;
    for (double& e : w) e /= mx;
    s.u.swap(w);
    if (s.best_gap <= target) return;
    if (op.applications - s.best_at > kStagnationWindow) return;
  }
}

struct Certified {
  std::vector<double> x;  // positive, unit 2-norm
  double lo = 0.0, hi = std::numeric_limits<double>::infinity();
  double gap() const { return std::isfinite(hi) && hi > 0.0 ? (hi - lo) / hi : 1.0; }
};

// Normalises x to unit 2-norm and computes its CW bounds with one SpMV.
Certified certify(const Csr& a, std::vector<double> x) {
  Certified c;
  double norm = 0.0;
  for (double e : x) norm += e * e;
  norm = std::sqrt(norm);
  for (double& e : x) e /= norm;
  double lo = std::numeric_limits<double>::infinity(), hi = 0.0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double r = x[i] > 0.0 ? a.row_compensated(x.data(), i) / x[i]
                                : std::numeric_limits<double>::infinity();
    lo = std::min(lo, r);
    hi = std::max(hi, r);
  }
  c.x = std::move(x);
  c.lo = std::isfinite(hi) ? lo : 0.0;
  c.hi = hi;
  return c;
}

// Noda iteration (inverse iteration with the CW upper bound as shift):
//     (sigma_k I - A) x_{k+1} = x_k,   sigma_k = max_i (A x_k)_i / x_{k,i} >= rho.
// For sigma > rho, sigma I - A is a non-singular M-matrix, so its inverse is entrywise positive
// and the iterates stay positive; the shift tracks rho and convergence is superlinear
// (quadratic asymptotically), independent of how close the rest of the spectrum is to the
// circle |z| = rho (near-imprimitive graphs such as a long ring with one chord, where the power
// ratio is 1 - O(1/n^2)). An M-matrix needs no pivoting (every pivot of its LU is positive, and
// |L||U| = |LU| has no cancellation), so the factorisation pivots on the diagonal after a
// fill-reducing symmetric ordering (AMD on A + A^T), and the solve gives every component, even
// one 1e-20 times the largest, to a few ulps: that is what the componentwise CW certificate
// needs. Used when the symbolic Cholesky factor of the ordered A + A^T (an upper bound on the LU
// fill with diagonal pivots) is cheap: rings with chords, stars, trees; not random graphs, whose
// factors are dense.
constexpr int kNodaSteps = 40;
constexpr double kNodaMaxFlopsPerEntry = 200.0;  // factorisation flops per (n + m) allowed
constexpr double kNodaMinFlops = 2e7;

using SparseMatrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;

// sigma I - A with sigma = 1 (the diagonal is overwritten per step), column-major.
SparseMatrix shifted_matrix(const Csr& a) {
  const auto n = static_cast<Eigen::Index>(a.n);
  std::vector<Eigen::Triplet<double, int>> trip;
  trip.reserve(a.cols.size() + static_cast<std::size_t>(n));
  for (Eigen::Index i = 0; i < n; ++i) {
    trip.emplace_back(static_cast<int>(i), static_cast<int>(i), 1.0);
    for (auto k = a.offsets[static_cast<std::size_t>(i)];
         k < a.offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      const auto ku = static_cast<std::size_t>(k);
      trip.emplace_back(static_cast<int>(i), static_cast<int>(a.cols[ku]),
                        a.vals.empty() ? -1.0 : -a.vals[ku]);
    }
  }
  SparseMatrix m(n, n);
  m.setFromTriplets(trip.begin(), trip.end());
  m.makeCompressed();
  return m;
}

// Flops of the Cholesky factorisation of P (pattern of M + M^T) P^T, sum_j c_j^2 with c_j the
// column counts of L, by the row-subtree walk on the elimination tree (Liu); stops and returns
// +inf once the count passes `budget`, so that a dense factor costs only ~budget work.
double cholesky_flops(const SparseMatrix& m, const Eigen::PermutationMatrix<Eigen::Dynamic>& perm,
                      double budget) {
  const auto n = static_cast<std::size_t>(m.cols());
  const auto& p = perm.indices();  // new index of old j
  // Symmetric adjacency in the new numbering, without the diagonal.
  std::vector<std::vector<int>> adj(n);
  for (Eigen::Index j = 0; j < m.outerSize(); ++j) {
    for (SparseMatrix::InnerIterator it(m, j); it; ++it) {
      const int a = p(it.row()), b = p(j);
      if (a == b) continue;
      adj[static_cast<std::size_t>(a)].push_back(b);
      adj[static_cast<std::size_t>(b)].push_back(a);
    }
  }
  // Elimination tree with path compression (ancestor array).
  std::vector<int> parent(n, -1), ancestor(n, -1);
  for (std::size_t k = 0; k < n; ++k) {
    for (int i0 : adj[k]) {
      if (static_cast<std::size_t>(i0) >= k) continue;
      for (int i = i0; i != -1 && static_cast<std::size_t>(i) < k;) {
        const int next = ancestor[static_cast<std::size_t>(i)];
        ancestor[static_cast<std::size_t>(i)] = static_cast<int>(k);
        if (next == -1) parent[static_cast<std::size_t>(i)] = static_cast<int>(k);
        i = next;
      }
    }
  }
  // Row k of L is the union of the etree paths from each i < k adjacent to k up to k.
  std::vector<double> count(n, 1.0);
  std::vector<int> mark(n, -1);
  double entries = 0.0;
  for (std::size_t k = 0; k < n; ++k) {
    mark[k] = static_cast<int>(k);
    for (int i : adj[k]) {
      if (static_cast<std::size_t>(i) >= k) continue;
      for (; i != -1 && mark[static_cast<std::size_t>(i)] != static_cast<int>(k);
           i = parent[static_cast<std::size_t>(i)]) {
        mark[static_cast<std::size_t>(i)] = static_cast<int>(k);
        count[static_cast<std::size_t>(i)] += 1.0;
        if (++entries > budget) return std::numeric_limits<double>::infinity();
      }
    }
  }
  double flops = 0.0;
  for (double c : count) flops += c * c;
  return flops;
}

// A sparse LU of sigma I - A for the Noda steps, or nothing when its fill would be too large.
class ShiftedSolver {
 public:
  explicit ShiftedSolver(const Csr& a) : m_(shifted_matrix(a)) {
    const double size = static_cast<double>(a.n) + static_cast<double>(a.cols.size());
    const double budget = std::max(kNodaMinFlops, kNodaMaxFlopsPerEntry * size);
    Eigen::AMDOrdering<int> amd;
    Eigen::PermutationMatrix<Eigen::Dynamic, Eigen::Dynamic, int> perm;
    amd(m_, perm);
    // The walk visits every entry of L once: stop it at budget entries (entries <= flops).
    usable_ = cholesky_flops(m_, perm, budget) <= budget;
    if (!usable_) return;
    for (Eigen::Index i = 0; i < m_.cols(); ++i) diag_.push_back(&m_.coeffRef(i, i));
    lu_.isSymmetric(true);       // symmetric ordering, pivots on the diagonal ...
    lu_.setPivotThreshold(0.0);  // ... whenever it is non-zero (always, for an M-matrix)
    lu_.analyzePattern(m_);
  }
  bool usable() const { return usable_; }
  // x = (sigma I - A)^{-1} b; false on a failed factorisation.
  bool solve(double sigma, const std::vector<double>& b, std::vector<double>& x) {
    for (double* d : diag_) *d = sigma;
    lu_.factorize(m_);
    if (lu_.info() != Eigen::Success) return false;
    const Eigen::Map<const Eigen::VectorXd> bb(b.data(), static_cast<Eigen::Index>(b.size()));
    const Eigen::VectorXd y = lu_.solve(bb);
    if (lu_.info() != Eigen::Success) return false;
    x.assign(y.data(), y.data() + y.size());
    return true;
  }

 private:
  SparseMatrix m_;
  std::vector<double*> diag_;
  bool usable_ = false;
  Eigen::SparseLU<SparseMatrix, Eigen::AMDOrdering<int>> lu_;
};

// Noda steps from `best`; `sigma0` (if > 0) is a first shift from an outside estimate of rho
// (it may fall below rho: the step is then plain inverse iteration, whose result is checked by
// its own CW bounds like every other). Keeps the best certified vector.
void noda(const Csr& a, ShiftedSolver& solver, Certified& best, double target, double sigma0,
          long long& applications, long long budget) {
  Certified cur = best;
  std::vector<double> y;
  for (int step = 0; step < kNodaSteps && budget-- > 0; ++step) {
    if (best.gap() <= target) return;
    // A hair above the bound keeps sigma I - A non-singular when the bound is already tight.
    double sigma = cur.hi * (1.0 + 4.0 * std::numeric_limits<double>::epsilon());
    if (step == 0 && sigma0 > 0.0 && sigma0 < sigma) sigma = sigma0;
    if (!std::isfinite(sigma)) return;
    if (!solver.solve(sigma, cur.x, y)) return;
    ++applications;
    double big = 0.0;
    for (double e : y) big = std::abs(e) > std::abs(big) ? e : big;
    if (!(std::abs(big) > 0.0) || !std::isfinite(big)) return;
    for (double& e : y) e = std::abs(e / big);
    Certified next = certify(a, std::move(y));
    y = {};
    if (!std::isfinite(next.hi) || !(next.lo > 0.0)) return;
    const bool stalled = next.gap() >= cur.gap() && step > 0;
    cur = std::move(next);
    if (cur.gap() < best.gap()) best = cur;
    if (stalled) return;  // at the rounding floor
  }
}

PerronResult solve(const Csr& a, NodeIndex period, const PerronOptions& options) {
  PerronResult result;
  const auto n = static_cast<std::size_t>(a.n);
  if (n == 1) {  // A = [0]: rho = 0, x = (1); nilpotent, hence not primitive
    result.vector = {1.0};
    result.converged = true;
    return result;
  }
  if (period < 1) {
    throw InputError(
        "graph has no cycle through agent 0, so it is not strongly connected (the connectivity "
        "check was skipped by the caller)");
  }
  result.primitive = period == 1;
  const Classes classes = cyclic_classes(a, period);
  ReducedOperator op(a, classes);
  PowerState s;
  s.u.assign(classes.size0(), 1.0);
  s.best = s.u;
  const double target = options.tolerance / 4.0;
  const long long max_it = options.max_iterations;
  long long extra_applications = 0;  // Noda solves
  auto used = [&] { return op.applications + extra_applications; };

  // Full vector from the best C_0 vector, x_r = (A / rho)^r x_0. For p > 1 the certificate on
  // C_0 carries rho^(1-p) times B's ratios, so an error in rho shows amplified by p; re-centre
  // rho on the C_0 ratios (log rho += (log g - log rho) / p, g their geometric midpoint).
  auto reconstruct = [&]() {
    double rho = std::exp(s.best_log_rho);
    Certified best;
    for (int pass = 0; pass < 3; ++pass) {
      Certified c = certify(a, op.expand(s.best, rho));
      const bool better = c.gap() < best.gap();
      if (better || best.x.empty()) best = c;  // always a full-length vector
      if (period == 1 || best.gap() <= target || !better) break;
      double qmin = std::numeric_limits<double>::infinity(), qmax = 0.0;
      for (std::size_t l = 0; l < classes.size0(); ++l) {
        const auto i = static_cast<std::size_t>(classes.order[l]);
        const double q = a.row_compensated(c.x.data(), i) / c.x[i];
        qmin = std::min(qmin, q);
        qmax = std::max(qmax, q);
      }
      rho *= std::exp((0.5 * (std::log(qmin) + std::log(qmax)) - std::log(rho)) / period);
    }
    return best;
  };

  power_iterate(op, period, s, target, std::min<long long>(kProbeApplications, max_it));
  // Keep going with power iteration when its observed contraction (over the second half of the
  // probe) predicts convergence within kPowerExtension more sweeps: that is cheaper than any
  // factorisation or Krylov space on a well-mixing graph.
  if (s.best_gap > target && s.history.size() >= 20) {
    const std::size_t h = s.history.size();
    const double g1 = s.history[h / 2], g2 = s.history[h - 1];
    if (g2 > 0.0 && g2 < g1) {
      const double rate = std::pow(g2 / g1, 1.0 / static_cast<double>(h - 1 - h / 2));
      const double needed = std::log(target / g2) / std::log(rate);
      if (needed <= kPowerExtension && op.applications < max_it) {
        power_iterate(op, period, s, target,
                      std::min<long long>(static_cast<long long>(needed * 1.5) + 20,
                                          max_it - op.applications));
      }
    }
  }
  Certified best = reconstruct();
  // Slow power convergence: a small spectral gap, or eigenvalues near the circle |z| = rho.
  // Noda when a sparse LU is cheap: it converges whatever the spectrum looks like.
  // Each later stage runs only while the contract (gap <= tolerance) is not met; inside a stage
  // the stopping target keeps headroom (tolerance / 4).
  const double tol = options.tolerance;
  if (best.gap() > tol && used() < max_it) {
    ShiftedSolver solver(a);
    if (solver.usable()) {
      noda(a, solver, best, target, 0.0, extra_applications, max_it - used());
    }
  }
  // Otherwise (dense factors): Arnoldi for rho and the vector, then shifted power steps on B
  // to make every component of the vector accurate to the relative level the CW bracket needs.
  if (best.gap() > tol && used() < max_it) {
    std::vector<std::complex<double>> ritz;
    const bool ok = arnoldi(op, s, max_it - used(), ritz);
    const double shift = ok ? best_shift(ritz) : 0.0;
    if (!ok) s.u = s.best;  // fall back: continue power iteration from the best vector
    if (used() < max_it) {
      if (!ok) op.scale = std::exp(s.best_log_rho);
      s.best_gap = std::numeric_limits<double>::infinity();  // re-baseline on the new vector
      shifted_power(op, period, s, shift, target, max_it - used());
    }
    Certified c = reconstruct();
    if (c.gap() < best.gap()) best = std::move(c);
  }

  result.vector = std::move(best.x);
  result.lower_bound = best.lo;
  result.upper_bound = best.hi;
  // The bracket's midpoint: within (hi - lo) / 2 of rho.
  result.root = std::isfinite(best.hi) ? 0.5 * (best.lo + best.hi) : std::exp(s.best_log_rho);
  result.iterations =
      static_cast<int>(std::min<long long>(used(), std::numeric_limits<int>::max()));
  result.converged =
      std::isfinite(best.hi) && best.lo > 0.0 && result.relative_gap() <= options.tolerance;
  return result;
}

std::string link_name(const Graph& g, std::size_t k) {
  const auto offsets = g.row_offsets();
  const auto it = std::upper_bound(offsets.begin(), offsets.end(), static_cast<LinkIndex>(k));
  const auto i = static_cast<NodeIndex>(it - offsets.begin() - 1);
  const NodeIndex j = g.in_neighbours()[k];
  return "'" + g.id(j) + "' -> '" + g.id(i) + "'";
}

void validate_input(const Graph& graph, std::span<const double> weights,
                    const PerronOptions& options) {
  options.validate();
  if (graph.num_nodes() < 1) throw InputError("graph has no agents");
  if (!weights.empty() && weights.size() != static_cast<std::size_t>(graph.num_links())) {
    throw InputError(fmt::format("weights has {} values but the graph has {} links", weights.size(),
                                 graph.num_links()));
  }
  for (std::size_t k = 0; k < weights.size(); ++k) {
    if (!std::isfinite(weights[k]) || weights[k] <= 0.0) {
      throw InputError(fmt::format("weight of link {} must be finite and > 0, got {}",
                                   link_name(graph, k), weights[k]));
    }
  }
  if (options.check_strong_connectivity) require_strongly_connected(graph);
}

}  // namespace

PerronResult perron_root(const Graph& graph, std::span<const double> weights,
                         const PerronOptions& options) {
  validate_input(graph, weights, options);
  const Csr a{graph.num_nodes(), graph.row_offsets(), graph.in_neighbours(), weights};
  return solve(a, graph_period(graph), options);
}

double converged_root(const PerronResult& result, const std::string& what) {
  if (!result.converged) {
    throw RunFailure(fmt::format(
        "{} did not converge: Collatz-Wielandt bounds [{}, {}] (relative gap {:.3g} after {} "
        "iterations); refusing to use an uncertified value",
        what, result.lower_bound, result.upper_bound, result.relative_gap(), result.iterations));
  }
  return result.root;
}

PerronResult left_perron_vector(const Graph& graph, std::span<const double> weights,
                                std::span<const double> right, const PerronOptions& options) {
  validate_input(graph, weights, options);
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (right.size() != n) {
    throw InputError(
        fmt::format("right vector has {} values but the graph has {} agents", right.size(), n));
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!std::isfinite(right[i]) || right[i] <= 0.0) {
      throw InputError(
          fmt::format("right vector value for agent '{}' must be finite and > 0, got {}",
                      graph.id(static_cast<NodeIndex>(i)), right[i]));
    }
  }
  // y^T A = rho y^T  <=>  A^T y = rho y. Row j of A^T lists the targets i of links j -> i, with
  // the weight of that link; A^T has the same cycles (reversed), hence the same period.
  const TransposedPattern t = transpose(graph);
  std::vector<double> tw;
  if (!weights.empty()) {
    tw.resize(weights.size());
    for (std::size_t k = 0; k < tw.size(); ++k)
      tw[k] = weights[static_cast<std::size_t>(t.link_position[k])];
  }
  const Csr at{graph.num_nodes(), t.row_offsets, t.out_neighbours, tw};
  PerronResult result = solve(at, graph_period(graph), options);
  double dot = 0.0;
  for (std::size_t i = 0; i < n; ++i) dot += result.vector[i] * right[i];
  for (double& e : result.vector) e /= dot;
  return result;
}

}  // namespace perron
