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
//    not converged after kProbeApplications, the spectral gap is small (clusters, bottlenecks,
//    near-bipartite graphs); we then run Spectra's restarted Arnoldi (GenEigsSolver,
//    LargestMagn, which is unique for the primitive B) on a matrix-free operator, start power
//    iteration again from |x| of the Ritz vector (Arnoldi controls the 2-norm residual, while
//    the CW certificate needs every component to relative accuracy, which the following power
//    steps give), and fall back to plain power iteration if Arnoldi fails.
//  * Stops on CW gap <= tolerance / 4 (headroom for the final recomputation), on stagnation at
//    the rounding floor, or on max_iterations. Non-convergence is reported (converged = false),
//    never thrown. Nothing on this path is dense n x n.
#include "perron/perron_root.hpp"

#include <Spectra/GenEigsSolver.h>
#include <fmt/format.h>

#include <Eigen/Core>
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

// B = A^p restricted to C_0, applied matrix-free (for p = 1, B = A). Also the operator type for
// Spectra (rows, cols, perform_op), which applies (A / scale)^p.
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

// Restarted Arnoldi on B / rho_est^p, starting from the current power vector. Returns false
// when Spectra does not deliver a usable real Ritz vector.
bool arnoldi(ReducedOperator& op, PowerState& s, long long budget) {
  const auto n0 = op.rows();
  if (n0 < 3 || budget < 20) return false;
  op.scale = std::exp(s.best_log_rho);
  const Eigen::Index ncv = std::min<Eigen::Index>(n0, 30);
  try {
    Spectra::GenEigsSolver<ReducedOperator> eigs(op, 1, ncv);
    eigs.init(s.best.data());
    const auto maxit = static_cast<Eigen::Index>(std::max<long long>(1, budget / (ncv - 1)));
    eigs.compute(Spectra::SortRule::LargestMagn, maxit, 1e-13);
    if (eigs.info() != Spectra::CompInfo::Successful) return false;
    const Eigen::VectorXcd z = eigs.eigenvectors().col(0);
    const std::complex<double> lambda = eigs.eigenvalues()(0);
    if (!(lambda.real() > 0.0) || std::abs(lambda.imag()) > 1e-8 * lambda.real()) return false;
    // Remove the arbitrary complex phase, then take |x| (the Perron vector is positive).
    Eigen::Index big = 0;
    z.cwiseAbs().maxCoeff(&big);
    const std::complex<double> phase = std::conj(z(big)) / std::abs(z(big));
    double mx = 0.0;
    std::vector<double> x(static_cast<std::size_t>(n0));
    for (Eigen::Index l = 0; l < n0; ++l) {
      x[static_cast<std::size_t>(l)] = std::abs((z(l) * phase).real());
      mx = std::max(mx, x[static_cast<std::size_t>(l)]);
    }
    if (!(mx > 0.0) || !std::isfinite(mx)) return false;
    for (double& e : x) e /= mx;
    s.u = std::move(x);
    return true;
  } catch (const std::exception&) {
    return false;  // Spectra throws on numerical breakdown; fall back to power iteration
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
    const double r =
        x[i] > 0.0 ? a.row(x.data(), i) / x[i] : std::numeric_limits<double>::infinity();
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
// ratio is 1 - O(1/n^2) or worse). Needs a sparse LU of sigma I - A, so it is used only for
// n <= kNodaMaxNodes, after the power probe has shown slow convergence.
constexpr std::size_t kNodaMaxNodes = 10000;
constexpr int kNodaSteps = 40;

void noda(const Csr& a, Certified& best, double target, long long& applications, long long budget) {
  const auto n = static_cast<Eigen::Index>(a.n);
  std::vector<Eigen::Triplet<double>> trip;
  trip.reserve(a.cols.size() + static_cast<std::size_t>(n));
  for (Eigen::Index i = 0; i < n; ++i) {
    trip.emplace_back(i, i, 1.0);
    for (auto k = a.offsets[static_cast<std::size_t>(i)];
         k < a.offsets[static_cast<std::size_t>(i) + 1]; ++k) {
      const auto ku = static_cast<std::size_t>(k);
      trip.emplace_back(i, a.cols[ku], a.vals.empty() ? -1.0 : -a.vals[ku]);
    }
  }
  Eigen::SparseMatrix<double> m(n, n);
  m.setFromTriplets(trip.begin(), trip.end());
  m.makeCompressed();
  std::vector<double*> diag(static_cast<std::size_t>(n));
  for (Eigen::Index i = 0; i < n; ++i) diag[static_cast<std::size_t>(i)] = &m.coeffRef(i, i);
  Eigen::SparseLU<Eigen::SparseMatrix<double>, Eigen::COLAMDOrdering<int>> lu;
  lu.analyzePattern(m);
  Certified cur = best;
  for (int step = 0; step < kNodaSteps && budget-- > 0; ++step) {
    if (best.gap() <= target) return;
    // A hair above the bound keeps sigma I - A non-singular when the bound is already tight.
    const double sigma = cur.hi * (1.0 + 4.0 * std::numeric_limits<double>::epsilon());
    for (double* d : diag) *d = sigma;
    lu.factorize(m);
    if (lu.info() != Eigen::Success) return;
    const Eigen::Map<const Eigen::VectorXd> xk(cur.x.data(), n);
    const Eigen::VectorXd y = lu.solve(xk);
    ++applications;
    std::vector<double> next(static_cast<std::size_t>(n));
    for (Eigen::Index i = 0; i < n; ++i) next[static_cast<std::size_t>(i)] = std::abs(y(i));
    if (!std::all_of(next.begin(), next.end(), [](double e) { return std::isfinite(e); })) return;
    cur = certify(a, std::move(next));
    if (!std::isfinite(cur.hi)) return;
    if (cur.gap() < best.gap()) best = cur;
  }
}

PerronResult solve(const Csr& a, NodeIndex period, const PerronOptions& options) {
  PerronResult result;
  result.primitive = period == 1;
  const auto n = static_cast<std::size_t>(a.n);
  if (n == 1) {  // A = [0]: rho = 0, x = (1)
    result.vector = {1.0};
    result.converged = true;
    return result;
  }
  const Classes classes = cyclic_classes(a, period);
  ReducedOperator op(a, classes);
  PowerState s;
  s.u.assign(classes.size0(), 1.0);
  s.best = s.u;
  const double target = options.tolerance / 4.0;
  const long long max_it = options.max_iterations;
  long long extra_applications = 0;  // Noda steps

  // Full vector from the best C_0 vector, x_r = (A / rho)^r x_0. For p > 1 the certificate on
  // C_0 carries rho^(1-p) times B's ratios, so an error in rho shows amplified by p; re-centre
  // rho on the C_0 ratios (log rho += (log g - log rho) / p, g their geometric midpoint).
  auto reconstruct = [&]() {
    double rho = std::exp(s.best_log_rho);
    Certified best;
    for (int pass = 0; pass < 3; ++pass) {
      Certified c = certify(a, op.expand(s.best, rho));
      const bool better = c.gap() < best.gap();
      if (better) best = c;
      if (period == 1 || best.gap() <= target || !better) break;
      double qmin = std::numeric_limits<double>::infinity(), qmax = 0.0;
      for (std::size_t l = 0; l < classes.size0(); ++l) {
        const auto i = static_cast<std::size_t>(classes.order[l]);
        const double q = a.row(c.x.data(), i) / c.x[i];
        qmin = std::min(qmin, q);
        qmax = std::max(qmax, q);
      }
      rho *= std::exp((0.5 * (std::log(qmin) + std::log(qmax)) - std::log(rho)) / period);
    }
    return best;
  };

  power_iterate(op, period, s, target, std::min<long long>(kProbeApplications, max_it));
  // Keep going with power iteration when its observed contraction (over the second half of the
  // probe) predicts convergence within kPowerExtension more sweeps: that is cheaper than a sparse
  // LU on a well-mixing graph, whose fill is large.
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
  if (best.gap() > target && n <= kNodaMaxNodes && op.applications < max_it) {
    noda(a, best, target, extra_applications, max_it - op.applications);
  }
  if (best.gap() > target && op.applications + extra_applications < max_it) {
    const bool ok = arnoldi(op, s, max_it - op.applications - extra_applications);
    if (!ok) s.u = s.best;  // fall back: continue power iteration from the best vector
    s.best_at = op.applications;
    const long long left = max_it - op.applications - extra_applications;
    if (left > 0) power_iterate(op, period, s, target, left);
    Certified c = reconstruct();
    if (c.gap() < best.gap()) best = std::move(c);
  }

  result.vector = std::move(best.x);
  result.lower_bound = best.lo;
  result.upper_bound = best.hi;
  // The bracket's midpoint: within (hi - lo) / 2 of rho.
  result.root = std::isfinite(best.hi) ? 0.5 * (best.lo + best.hi) : std::exp(s.best_log_rho);
  result.iterations = static_cast<int>(
      std::min<long long>(op.applications + extra_applications, std::numeric_limits<int>::max()));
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
