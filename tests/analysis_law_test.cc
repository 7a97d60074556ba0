// Seam 8: the spectra the analysis reports are the spectrum of the law that is simulated.
//
// analyze_model (model_stability.hpp) linearises the three loops by hand (stability.cc); the
// simulator integrates closed_loop_rhs (closed_loop.hpp), the per-agent law of control_law.hpp.
// Nothing else ties the two. The law is affine in the state x = [Vn, Q, E, P], so with zero
// references its Jacobian is exact column by column: J e_k = f(e_k) - f(0).
//
// Why the spectra must match. Change coordinates to y = (V, Q, Ed, P) with V = Vn - KQ Q and
// Ed = (E0 - E) / KP: y = S x + c with S = [[I, -KQ, 0, 0], [0, I, 0, 0], [0, 0, -KP^-1, 0],
// [0, 0, 0, I]] invertible (KQ, KP diagonal), so J and S J S^-1 have the same eigenvalues with
// multiplicities. In y the law reads (control_law.hpp: dV/dt = dVn/dt - KQ dQ/dt = uV)
//   V'  = kV (Wv/lV - I - B) V + kV B (kappa o Vr)
//   Q'  = kQ (Wq/lQ - I) Q
//   Ed' = -(1/KP) E' = P / T
//   P'  = -kP L P - kE L Ed,   L = I - Wp/lP
// and no block reads another: S J S^-1 = diag(A_V, A_Q, A_soc), whose spectrum is the union of
// the voltage loop's n eigenvalues, the reactive loop's n (one structural zero) and the
// second-order loop's 2n (a structural double zero) -- exactly what analyze_model reports. A
// hand linearisation that dropped the droop term, a sign, 1/T or a 1/l would break it.
//
// Oracle: Eigen's dense eigenvalues of J (4n x 4n), matched to the reported ones as multisets.
// The double zero of the second-order loop is a Jordan block, which a dense solver splits into
// a pair at +-O(sqrt(eps ||J||)): the tolerance allows for it.
#include <gtest/gtest.h>
#include <rapidcheck.h>
#include <rapidcheck/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdint>
#include <random>
#include <sstream>
#include <vector>

#include "perron/closed_loop.hpp"
#include "perron/model_stability.hpp"
#include "rapidcheck_support.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

using cd = std::complex<double>;

// The Jacobian of closed_loop_rhs with zero references: columns f(e_k) - f(0).
Eigen::MatrixXd law_jacobian(const ClosedLoopModel& m) {
  const std::size_t dim = m.state_size();
  const std::vector<double> refs(static_cast<std::size_t>(m.num_agents()), 0.0);
  std::vector<double> work(rhs_workspace_size(m)), x(dim, 0.0), f0(dim), fk(dim);
  closed_loop_rhs(m, refs, x, f0, work);
  Eigen::MatrixXd j(dim, dim);
  for (std::size_t k = 0; k < dim; ++k) {
    x[k] = 1.0;
    closed_loop_rhs(m, refs, x, fk, work);
    x[k] = 0.0;
    for (std::size_t r = 0; r < dim; ++r) {
      j(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(k)) = fk[r] - f0[r];
    }
  }
  return j;
}

// Greedy nearest matching of two multisets of equal size; returns the largest distance of a
// matched pair (the rightmost values first, so that clusters are consumed in order).
double multiset_distance(std::vector<cd> a, std::vector<cd> b) {
  std::sort(a.begin(), a.end(), [](cd x, cd y) {
    return x.real() != y.real() ? x.real() > y.real() : x.imag() > y.imag();
  });
  double worst = 0.0;
  for (cd z : a) {
    auto it = std::min_element(b.begin(), b.end(),
                               [z](cd x, cd y) { return std::abs(x - z) < std::abs(y - z); });
    worst = std::max(worst, std::abs(*it - z));
    b.erase(it);
  }
  return worst;
}

double log_uniform(double lo, double hi) {
  const double u = *rc::gen::inRange(0, 1000000) / 1e6;
  return std::exp(std::log(lo) + u * (std::log(hi) - std::log(lo)));
}

// The property, over random strongly connected graphs, agent parameters, pinning and gains.
void reported_spectra_equal_jacobian_spectrum() {
  const auto seed = *rc::gen::arbitrary<std::uint64_t>();
  const int n = *rc::gen::inRange(2, 9);
  const int extra = *rc::gen::inRange(0, 2 * n);
  std::mt19937_64 rng(seed);
  Graph g = testing::random_strong_graph(n, extra, rng);
  std::vector<AgentParameters> agents(static_cast<std::size_t>(n));
  bool pinned = false;
  for (auto& a : agents) {
    a.kappa = log_uniform(0.8, 1.25);
    a.droop_q = log_uniform(0.1, 2.0);
    a.inv_capacity = log_uniform(0.2, 2.0);
    a.pinning_gain = *rc::gen::inRange(0, 3) == 0 ? log_uniform(0.1, 10.0) : 0.0;
    a.reference = log_uniform(0.9, 1.1);
    pinned = pinned || a.pinning_gain > 0.0;
  }
  if (!pinned) agents[static_cast<std::size_t>(*rc::gen::inRange(0, n))].pinning_gain = 1.0;
  ControlGains gains;
  gains.k_voltage = log_uniform(0.1, 10.0);
  gains.k_reactive = log_uniform(0.1, 10.0);
  gains.k_power = log_uniform(0.1, 10.0);
  gains.k_energy = log_uniform(0.1, 10.0);
  gains.time_scale = log_uniform(0.5, 5.0);
  gains.soc_reference = log_uniform(0.5, 1.0);
  const ClosedLoopModel m = build_closed_loop(std::move(g), agents, gains);

  const ModelStability st = analyze_model(m);
  RC_ASSERT(st.spectra_computed);
  RC_ASSERT(st.voltage.complete && st.reactive.complete && st.soc.closed_loop.complete);
  RC_ASSERT(st.voltage.structural_zero_modes == 0);
  RC_ASSERT(st.reactive.structural_zero_modes == 1);
  RC_ASSERT(st.soc.closed_loop.structural_zero_modes == 2);
  std::vector<cd> reported;
  for (const auto* l : {&st.voltage, &st.reactive, &st.soc.closed_loop}) {
    reported.insert(reported.end(), l->eigenvalues.begin(), l->eigenvalues.end());
  }
  const Eigen::MatrixXd j = law_jacobian(m);
  RC_ASSERT(reported.size() == static_cast<std::size_t>(j.rows()));
  Eigen::EigenSolver<Eigen::MatrixXd> es(j, false);
  const std::vector<cd> law(es.eigenvalues().data(),
                            es.eigenvalues().data() + es.eigenvalues().size());
  // Simple eigenvalues: ~ eps ||J|| times their condition; the split Jordan pair at 0:
  // ~ sqrt(eps ||J||^2). 1e-6 ||J|| covers both with room for moderately non-normal loops.
  const double scale = j.cwiseAbs().rowwise().sum().maxCoeff();
  const double distance = multiset_distance(reported, law);
  RC_LOG() << "n=" << n << " seed=" << seed << " ||J||=" << scale << " distance=" << distance;
  RC_ASSERT(distance < 1e-6 * scale);
}

TEST(AnalysisLaw, ReportedSpectraAreTheJacobianSpectrumOfTheSimulatedLaw) {
  // Seeded: a failure shrinks, prints the smallest counterexample and reproduces on every run.
  testing::check_property(&reported_spectra_equal_jacobian_spectrum, 0x5eed8ULL, 200);
}

}  // namespace
}  // namespace perron
