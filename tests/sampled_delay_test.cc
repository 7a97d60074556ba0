// Sampled-data and delay certificates (include/perron/analysis/sampled_delay.hpp) against
// simulations that do not use their formulas:
//  - sampled data: every agent evaluates the law (closed_loop_rhs) at t_k = k h and holds its
//    rates; the plant between samples is stepped exactly by the matrix exponential of the plant
//    augmented with the held rates (Eigen's MatrixFunctions);
//  - delays: a method-of-steps RK4 with a history buffer (cubic Hermite at the half steps), the
//    per-agent law of control_law.hpp fed delayed messages (and, when the own state is delayed
//    too, a delayed own measurement), the battery integrating the current power.
// At 0.9x a bound the loop must converge and at 1.1x diverge, on several seeded random fleets
// and every loop. A run that neither converges nor diverges within its budget is undecided (the
// boundary band the margin does not resolve); undecided runs are counted, few are allowed, and
// decided runs of both verdicts are demanded.
#include "perron/analysis/sampled_delay.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <numbers>
#include <random>
#include <unsupported/Eigen/MatrixFunctions>
#include <vector>

#include "model_support.hpp"
#include "perron/control_law.hpp"
#include "perron/model_stability.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

using cd = std::complex<double>;

enum class Loop { voltage, reactive, soc };
constexpr Loop kLoops[] = {Loop::voltage, Loop::reactive, Loop::soc};
const char* name(Loop l) {
  return l == Loop::voltage ? "voltage" : l == Loop::reactive ? "reactive" : "soc";
}
enum class Verdict { converged, diverged, undecided };
const char* name(Verdict v) {
  return v == Verdict::converged ? "converged" : v == Verdict::diverged ? "diverged" : "undecided";
}

const LoopCertificate& certificate(const ModelCertificates& c, Loop l) {
  return l == Loop::voltage ? c.voltage : l == Loop::reactive ? c.reactive : c.soc;
}

// V* solving (I + B - Wt) V = B (kappa o Vr), densely (n <= 8).
Eigen::VectorXd dense_voltage_equilibrium(const ClosedLoopModel& m) {
  const int n = m.num_agents();
  Eigen::MatrixXd a = Eigen::MatrixXd::Identity(n, n);
  Eigen::VectorXd rhs(n);
  const auto off = m.graph.row_offsets();
  const auto nb = m.graph.in_neighbours();
  for (int i = 0; i < n; ++i) {
    const auto& ag = m.agents[static_cast<std::size_t>(i)];
    a(i, i) += ag.pinning_gain;
    rhs(i) = ag.pinning_gain * ag.kappa * ag.reference;
    for (auto k = off[static_cast<std::size_t>(i)]; k < off[static_cast<std::size_t>(i) + 1]; ++k) {
      a(i, nb[static_cast<std::size_t>(k)]) -= m.scaled_voltage[static_cast<std::size_t>(k)];
    }
  }
  return a.partialPivLu().solve(rhs);
}

double spread(const std::vector<double>& v) {
  const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
  return *hi - *lo;
}

// The loop's distance from its objective: |V - V*| (voltage), the spread of KQ_i Q_i (reactive:
// x_i / v_i with v = 1/KQ), the spreads of KP_i P_i and of E_i (SoC: KP_i Ed_i = E0 - E_i).
double loop_error(const ClosedLoopModel& m, Loop loop, std::span<const double> x,
                  const Eigen::VectorXd& vstar) {
  const int n = m.num_agents();
  ConstStateView s(x, static_cast<std::size_t>(n));
  std::vector<double> a(static_cast<std::size_t>(n)), b(static_cast<std::size_t>(n));
  double err = 0.0;
  for (int i = 0; i < n; ++i) {
    const auto u = static_cast<std::size_t>(i);
    const auto& ag = m.agents[u];
    switch (loop) {
      case Loop::voltage:
        err = std::max(err, std::abs(s.vn()[u] - ag.droop_q * s.q()[u] - vstar(i)));
        break;
      case Loop::reactive:
        a[u] = ag.droop_q * s.q()[u];
        break;
      case Loop::soc:
        a[u] = ag.inv_capacity * s.p()[u];
        b[u] = s.e()[u];
        break;
    }
  }
  if (loop == Loop::reactive) err = spread(a);
  if (loop == Loop::soc) err = spread(a) + spread(b);
  return err;
}

// Every loop at its objective (V = V*, Q = 0, P = 0, E = E0: their rates vanish) except `loop`,
// which is perturbed at random; the resting loops cannot then disturb the tested one's metric
// (in particular V = Vn - KQ Q never sees a diverging Q).
std::vector<double> initial_state(const ClosedLoopModel& m, Loop loop, const Eigen::VectorXd& vstar,
                                  std::mt19937_64& rng) {
  const int n = m.num_agents();
  std::uniform_real_distribution<double> u(-0.1, 0.1);
  std::vector<double> x(m.state_size());
  StateView s(x, static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    s.vn()[k] = vstar(i) + (loop == Loop::voltage ? u(rng) : 0.0);
    s.q()[k] = loop == Loop::reactive ? u(rng) : 0.0;
    s.e()[k] = m.gains.soc_reference + (loop == Loop::soc ? u(rng) : 0.0);
    s.p()[k] = loop == Loop::soc ? u(rng) : 0.0;
  }
  return x;
}

// Runs `step` (x -> x one step on) until the error falls below 1e-8 or grows above 1e8 of its
// initial value, or `max_steps` pass.
template <class Step>
Verdict run(const ClosedLoopModel& m, Loop loop, std::vector<double> x, const Eigen::VectorXd& vs,
            long max_steps, Step&& step) {
  const double e0 = loop_error(m, loop, x, vs);
  for (long k = 0; k < max_steps; ++k) {
    step(x);
    const double e = loop_error(m, loop, x, vs);
    if (!(e < 1e8 * e0)) return Verdict::diverged;  // NaN too
    if (e < 1e-8 * e0) return Verdict::converged;
  }
  return Verdict::undecided;
}

// ---- Sampled data: exact plant between samples, rates held -----------------------------------

// x_{k+1} = Phi x_k + Gamma r_k from exp(h G) of the plant augmented with the held rates
// r = (rVn, rQ, rP):  Vn' = rVn, Q' = rQ, P' = rP, E' = -(KP/T) P, r' = 0.
struct SampledStep {
  const ClosedLoopModel& m;
  std::vector<double> refs, dx, work;
  Eigen::MatrixXd phi, gamma;
  SampledStep(const ClosedLoopModel& model, double h)
      : m(model),
        refs(model_references(model)),
        dx(model.state_size()),
        work(rhs_workspace_size(model)) {
    const int n = m.num_agents();
    Eigen::MatrixXd g = Eigen::MatrixXd::Zero(7 * n, 7 * n);
    for (int i = 0; i < n; ++i) {
      g(i, 4 * n + i) = 1.0;          // Vn' = rVn
      g(n + i, 5 * n + i) = 1.0;      // Q'  = rQ
      g(3 * n + i, 6 * n + i) = 1.0;  // P'  = rP
      g(2 * n + i, 3 * n + i) =       // E'  = -(KP/T) P
          -m.agents[static_cast<std::size_t>(i)].inv_capacity / m.gains.time_scale;
    }
    const Eigen::MatrixXd e = (h * g).exp();
    phi = e.topLeftCorner(4 * n, 4 * n);
    gamma = e.topRightCorner(4 * n, 3 * n);
  }
  void operator()(std::vector<double>& x) {
    const int n = m.num_agents();
    closed_loop_rhs(m, refs, x, dx, work);  // the law at the sample: rates of Vn, Q, P
    Eigen::VectorXd r(3 * n);
    for (int i = 0; i < n; ++i) {
      r(i) = dx[static_cast<std::size_t>(i)];
      r(n + i) = dx[static_cast<std::size_t>(n + i)];
      r(2 * n + i) = dx[static_cast<std::size_t>(3 * n + i)];
    }
    Eigen::Map<Eigen::VectorXd> xv(x.data(), 4 * n);
    const Eigen::VectorXd next = phi * xv + gamma * r;
    xv = next;
  }
};

// ---- Delays: method of steps, RK4, history buffer ---------------------------------------------

enum class Delayed { own_and_received, received_only };

// x' = f(x(t), x(t - tau)): agent i's law on messages made from x_j(t - tau) and its own
// measurement of x_i(t - tau) (own delayed) or x_i(t); the plant uses the current state.
void delayed_rhs(const ClosedLoopModel& m, Delayed mode, std::span<const double> now,
                 std::span<const double> past, std::span<double> out) {
  const auto n = static_cast<std::size_t>(m.num_agents());
  ConstStateView xn(now, n), xp(past, n);
  StateView d(out, n);
  const auto off = m.graph.row_offsets();
  const auto nb = m.graph.in_neighbours();
  for (std::size_t i = 0; i < n; ++i) {
    NeighbourAverages avg;
    for (auto k = off[i]; k < off[i + 1]; ++k) {
      const auto kk = static_cast<std::size_t>(k);
      const auto j = static_cast<std::size_t>(nb[kk]);
      const AgentMessage msg = make_message(m.agents[j], m.gains, xp.agent(nb[kk]));
      avg.v += m.scaled_voltage[kk] * msg.v;
      avg.q += m.scaled_reactive[kk] * msg.q;
      avg.p += m.scaled_power[kk] * msg.p;
      avg.ed += m.scaled_power[kk] * msg.ed;
    }
    const auto& a = m.agents[i];
    const AgentState own = mode == Delayed::own_and_received ? xp.agent(static_cast<NodeIndex>(i))
                                                             : xn.agent(static_cast<NodeIndex>(i));
    const SetPointRates r =
        secondary_rates(a, m.gains, AbstractPlant::measure(a.droop_q, own), avg);
    d.set_derivative(i, AbstractPlant::derivative(a.inv_capacity, m.gains.time_scale,
                                                  xn.agent(static_cast<NodeIndex>(i)), r));
  }
}

// Fixed step dt = tau / kSub; constant history x(t) = x(0) for t <= 0. The delayed values at
// t_k and t_k + dt fall on the grid; at t_k + dt/2 they are the cubic Hermite midpoint of the
// stored grid values and derivatives (4th order, like the RK4 step).
struct DelayStep {
  static constexpr int kSub = 24;
  const ClosedLoopModel& m;
  Delayed mode;
  double dt;
  std::size_t dim;
  long k = 0;
  std::vector<std::vector<double>> xs, fs;  // ring buffer of kSub + 1 grid points
  std::vector<double> x0, k1, k2, k3, k4, tmp, mid;
  DelayStep(const ClosedLoopModel& model, Delayed md, double tau, std::span<const double> init)
      : m(model),
        mode(md),
        dt(tau / kSub),
        dim(model.state_size()),
        xs(kSub + 1),
        fs(kSub + 1),
        x0(init.begin(), init.end()),
        k1(dim),
        k2(dim),
        k3(dim),
        k4(dim),
        tmp(dim),
        mid(dim) {}
  // Grid value and derivative at index j (<= 0: the constant history, derivative 0).
  const std::vector<double>& xg(long j) const { return j < 0 ? x0 : xs[j % (kSub + 1)]; }
  bool flat(long j) const { return j < 0; }
  void operator()(std::vector<double>& x) {
    const long jd = k - kSub;  // grid index of t_k - tau
    const auto& xa = xg(jd);
    const auto& xb = xg(jd + 1);
    // Hermite midpoint on [t_jd, t_jd+1]: (xa + xb)/2 + dt (fa - fb)/8.
    for (std::size_t i = 0; i < dim; ++i) {
      const double fa = flat(jd) ? 0.0 : fs[jd % (kSub + 1)][i];
      const double fb = flat(jd + 1) ? 0.0 : fs[(jd + 1) % (kSub + 1)][i];
      mid[i] = 0.5 * (xa[i] + xb[i]) + dt * (fa - fb) / 8.0;
    }
    delayed_rhs(m, mode, x, xa, k1);
    xs[k % (kSub + 1)] = x;
    fs[k % (kSub + 1)] = k1;
    for (std::size_t i = 0; i < dim; ++i) tmp[i] = x[i] + 0.5 * dt * k1[i];
    delayed_rhs(m, mode, tmp, mid, k2);
    for (std::size_t i = 0; i < dim; ++i) tmp[i] = x[i] + 0.5 * dt * k2[i];
    delayed_rhs(m, mode, tmp, mid, k3);
    // At t_k + dt the delayed value is grid point jd + 1; when that is t_k itself (kSub = 1 is
    // not used) it was just stored.
    for (std::size_t i = 0; i < dim; ++i) tmp[i] = x[i] + dt * k3[i];
    delayed_rhs(m, mode, tmp, xg(jd + 1), k4);
    for (std::size_t i = 0; i < dim; ++i)
      x[i] += dt / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
    ++k;
  }
};

// ---- Fleets -----------------------------------------------------------------------------------

struct Fleet {
  ClosedLoopModel model;
  ModelCertificates certs;
  Eigen::VectorXd vstar;
};

// Seeded random fleets (n in 3..8) whose three loops are verified stable.
std::vector<Fleet> fleets(int count, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<Fleet> out;
  while (static_cast<int>(out.size()) < count) {
    const int n = 3 + static_cast<int>(out.size()) % 6;
    ClosedLoopModel m = testing::random_model_on(testing::random_strong_graph(n, n, rng),
                                                 1 + static_cast<int>(out.size()) % 2, rng);
    const ModelStability st = analyze_model(m);
    if (st.verdict() != std::optional<bool>(true)) continue;
    ModelCertificates c = certify_model(m, st);
    Eigen::VectorXd vs = dense_voltage_equilibrium(m);
    out.push_back({std::move(m), std::move(c), std::move(vs)});
  }
  return out;
}

struct Tally {
  int agree = 0, undecided = 0, converged = 0, diverged = 0;
  void add(Verdict expected, Verdict got, const std::string& what) {
    if (got == Verdict::undecided) {
      ++undecided;
      return;
    }
    (got == Verdict::converged ? converged : diverged)++;
    if (got == expected) {
      ++agree;
    } else {
      ADD_FAILURE() << what << ": expected " << name(expected) << ", got " << name(got);
    }
  }
  void check(const char* label) const {
    const int decided = converged + diverged;
    std::cout << "[ info ] " << label << ": " << decided << " decided (" << converged
              << " converged, " << diverged << " diverged), " << undecided << " undecided\n";
    EXPECT_GE(converged, 6) << label;
    EXPECT_GE(diverged, 6) << label;
    EXPECT_LE(undecided * 10, decided) << label;  // the band stays small
  }
};

TEST(SampledData, BoundSeparatesConvergenceFromDivergence) {
  std::mt19937_64 rng(8080);
  Tally tally;
  for (const Fleet& f : fleets(6, 20261215)) {
    for (Loop loop : kLoops) {
      const LoopCertificate& c = certificate(f.certs, loop);
      ASSERT_EQ(c.status, CertificateStatus::verified);
      ASSERT_TRUE(c.max_sampling_period_s && std::isfinite(*c.max_sampling_period_s));
      const double h = *c.max_sampling_period_s;
      ASSERT_GT(h, 0.0);
      const auto x0 = initial_state(f.model, loop, f.vstar, rng);
      for (double factor : {0.9, 1.1}) {
        SampledStep step(f.model, factor * h);
        const Verdict v = run(f.model, loop, x0, f.vstar, 200000, step);
        tally.add(factor < 1 ? Verdict::converged : Verdict::diverged, v,
                  std::string(name(loop)) + " n=" + std::to_string(f.model.num_agents()) +
                      " h=" + std::to_string(factor) + " x " + std::to_string(h));
      }
    }
  }
  tally.check("sampling period 0.9x / 1.1x");
}

TEST(Delay, MarginSeparatesConvergenceFromDivergence) {
  std::mt19937_64 rng(9090);
  Tally tally;
  for (const Fleet& f : fleets(6, 20261216)) {
    for (Loop loop : kLoops) {
      const LoopCertificate& c = certificate(f.certs, loop);
      ASSERT_TRUE(c.delay_margin_s && std::isfinite(*c.delay_margin_s));
      const double tau = *c.delay_margin_s;
      ASSERT_GT(tau, 0.0);
      const auto x0 = initial_state(f.model, loop, f.vstar, rng);
      for (double factor : {0.9, 1.1}) {
        DelayStep step(f.model, Delayed::own_and_received, factor * tau, x0);
        const Verdict v = run(f.model, loop, x0, f.vstar, 300000, step);
        tally.add(factor < 1 ? Verdict::converged : Verdict::diverged, v,
                  std::string(name(loop)) + " n=" + std::to_string(f.model.num_agents()) +
                      " tau=" + std::to_string(factor) + " x " + std::to_string(tau));
      }
    }
  }
  tally.check("delay 0.9x / 1.1x margin");
}

}  // namespace
}  // namespace perron
