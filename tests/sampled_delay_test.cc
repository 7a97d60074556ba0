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
#include <array>
#include <cmath>
#include <cstdio>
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

// How the certificate's reason prints tau* (6 significant digits).
std::string fmt_tau(double tau) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.6g", tau);
  return buf;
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

// Fixed step dt = tau / sub; constant history x(t) = x(0) for t <= 0. The delayed values at
// t_k and t_k + dt fall on the grid; at t_k + dt/2 they are the cubic Hermite midpoint of the
// stored grid values and derivatives (4th order, like the RK4 step). sub >= 24 and dt times the
// largest rate of the law (~ 2 max(kV (1 + b), kQ, kP + kE)) at most 0.2, so that the undelayed
// own terms of a received-only delay are resolved too.
int substeps(const ClosedLoopModel& m, double tau) {
  double bmax = 0.0;
  for (const auto& a : m.agents) bmax = std::max(bmax, a.pinning_gain);
  const auto& g = m.gains;
  const double rate =
      2.0 * std::max({g.k_voltage * (1.0 + bmax), g.k_reactive, g.k_power + g.k_energy});
  return std::max(24, static_cast<int>(std::ceil(tau * rate / 0.2)));
}

struct DelayStep {
  const ClosedLoopModel& m;
  Delayed mode;
  int kSub;
  double dt;
  std::size_t dim;
  long k = 0;
  std::vector<std::vector<double>> xs, fs;  // ring buffer of kSub + 1 grid points
  std::vector<double> x0, k1, k2, k3, k4, tmp, mid;
  DelayStep(const ClosedLoopModel& model, Delayed md, double tau, std::span<const double> init)
      : m(model),
        mode(md),
        kSub(substeps(model, tau)),
        dt(tau / kSub),
        dim(model.state_size()),
        xs(static_cast<std::size_t>(kSub) + 1),
        fs(static_cast<std::size_t>(kSub) + 1),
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

// ---- Received states delayed only ---------------------------------------------------------------

// First-order loops: stable for every delay of the received states (the certificate's theorem).
// Delays far beyond the own-state margin, where an own delay diverges, still converge.
TEST(Delay, FirstOrderLoopsAreDelayIndependent) {
  std::mt19937_64 rng(7070);
  int converged = 0;
  for (const Fleet& f : fleets(4, 20261217)) {
    for (Loop loop : {Loop::voltage, Loop::reactive}) {
      const LoopCertificate& c = certificate(f.certs, loop);
      ASSERT_EQ(c.delay_independent, std::optional<bool>(true)) << name(loop);
      const auto x0 = initial_state(f.model, loop, f.vstar, rng);
      for (double factor : {3.0, 20.0}) {
        const double tau = factor * *c.delay_margin_s;
        DelayStep own(f.model, Delayed::own_and_received, tau, x0);
        EXPECT_EQ(run(f.model, loop, x0, f.vstar, 300000, own), Verdict::diverged)
            << name(loop) << " own delay " << factor << "x";
        DelayStep received(f.model, Delayed::received_only, tau, x0);
        const Verdict v = run(f.model, loop, x0, f.vstar, 300000, received);
        EXPECT_EQ(v, Verdict::converged) << name(loop) << " received delay " << factor << "x";
        converged += v == Verdict::converged;
      }
    }
  }
  EXPECT_EQ(converged, 16);
}

// The second-order loop is not: beyond tau* its consensus mode grows (all P_i together), whatever
// the graph; the refutation's tau* is the certificate's.
TEST(Delay, SecondOrderLoopIsNotDelayIndependent) {
  std::mt19937_64 rng(6060);
  int checked = 0;
  for (Fleet& f : fleets(4, 20261218)) {
    // Gains with a fast consensus-mode crossing (tau* = 1.79 s, growth rate 0.07/s at 1.2 tau*),
    // the undelayed loop stable (kP^2 T / kE = 1 above the gain bound).
    f.model.gains.k_power = 2.0;
    f.model.gains.k_energy = 4.0;
    f.model.gains.time_scale = 1.0;
    const ModelStability st = analyze_model(f.model);
    if (!st.soc.condition_holds.value_or(false)) continue;
    const LoopCertificate c = certify_model(f.model, st).soc;
    ASSERT_EQ(c.delay_independent, std::optional<bool>(false));
    const double tau_star = second_order_received_delay_crossing({2.0, 4.0, 1.0});
    EXPECT_NE(c.delay_independent_reason.find(fmt_tau(tau_star)), std::string::npos)
        << c.delay_independent_reason;
    const auto x0 = initial_state(f.model, Loop::soc, f.vstar, rng);
    // max |P_i|: 0 at every equilibrium (the structural one shifts Ed only).
    const auto pmax = [&](const std::vector<double>& y) {
      ConstStateView s(y, static_cast<std::size_t>(f.model.num_agents()));
      double m = 0.0;
      for (double p : s.p()) m = std::max(m, std::abs(p));
      return m;
    };
    const double p0 = pmax(x0);
    for (double factor : {1.05, 1.2, 2.0}) {
      DelayStep received(f.model, Delayed::received_only, factor * tau_star, x0);
      std::vector<double> x = x0;
      bool grew = false;
      for (long k = 0; k < 200000 && !grew; ++k) {
        received(x);
        grew = !(pmax(x) < 1e6 * p0);
      }
      EXPECT_TRUE(grew) << "n=" << f.model.num_agents() << " tau=" << factor << " tau*";
    }
    ++checked;
  }
  EXPECT_GE(checked, 3);
}

// The consensus mode alone, p' = -kP (p - p(t - tau)) - kE (e - e(t - tau)), e' = p / T, on either
// side of tau*: a 1-agent "fleet" would be refused, so the scalar DDE is integrated here by the
// same scheme (RK4, Hermite midpoints).
TEST(Delay, ConsensusModeCrossesAtTauStar) {
  std::mt19937_64 rng(5050);
  std::uniform_real_distribution<double> u(0.2, 5.0);
  int checked = 0;
  for (int trial = 0; trial < 12; ++trial) {
    const SecondOrderGains g{u(rng), u(rng), u(rng)};
    const double tau_star = second_order_received_delay_crossing(g);
    for (double factor : {0.9, 1.1}) {
      const double tau = factor * tau_star;
      constexpr int kSub = 40;
      const double dt = tau / kSub;
      // state (e, p); history constant (e0, p0) = (0, 1).
      std::vector<std::array<double, 2>> xs, fs;
      auto f = [&](std::array<double, 2> now, std::array<double, 2> past) {
        return std::array<double, 2>{now[1] / g.time_scale, -g.k_power * (now[1] - past[1]) -
                                                                g.k_energy * (now[0] - past[0])};
      };
      const std::array<double, 2> x0{0.0, 1.0};
      auto xg = [&](long j) { return j < 0 ? x0 : xs[static_cast<std::size_t>(j)]; };
      auto fg = [&](long j) {
        return j < 0 ? std::array<double, 2>{0, 0} : fs[static_cast<std::size_t>(j)];
      };
      std::array<double, 2> x = x0;
      double amp_first = 0.0, amp_last = 0.0;
      const long steps = 400L * kSub;
      for (long k = 0; k < steps; ++k) {
        const long jd = k - kSub;
        const auto xa = xg(jd), xb = xg(jd + 1), fa = fg(jd), fb = fg(jd + 1);
        std::array<double, 2> mid;
        for (int i = 0; i < 2; ++i) mid[i] = 0.5 * (xa[i] + xb[i]) + dt * (fa[i] - fb[i]) / 8.0;
        const auto k1 = f(x, xa);
        xs.push_back(x);
        fs.push_back(k1);
        auto add = [](std::array<double, 2> a, std::array<double, 2> b, double c) {
          return std::array<double, 2>{a[0] + c * b[0], a[1] + c * b[1]};
        };
        const auto k2 = f(add(x, k1, dt / 2), mid);
        const auto k3 = f(add(x, k2, dt / 2), mid);
        const auto k4 = f(add(x, k3, dt), xg(jd + 1));
        for (int i = 0; i < 2; ++i) x[i] += dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        const double amp = std::abs(x[1]);
        if (k >= steps / 4 && k < steps / 2) amp_first = std::max(amp_first, amp);
        if (k >= 3 * steps / 4) amp_last = std::max(amp_last, amp);
      }
      // Over the second and the fourth quarter of the run the oscillation of p shrinks below
      // tau* and grows above it.
      if (factor < 1) {
        EXPECT_LT(amp_last, 0.5 * amp_first)
            << "kP=" << g.k_power << " kE=" << g.k_energy << " T=" << g.time_scale;
      } else {
        EXPECT_GT(amp_last, 2.0 * amp_first)
            << "kP=" << g.k_power << " kE=" << g.k_energy << " T=" << g.time_scale;
      }
      ++checked;
    }
  }
  EXPECT_EQ(checked, 24);
}

// ---- Per mode
// ------------------------------------------------------------------------------------

// The one-period map of a second-order mode is the exact discretisation: the spectral radius of
// exp(h [[0, 1/T, 0], [0, 0, 1], [0, 0, 0]]) with the held rate u = -lambda (kE e + kP p) fed
// back equals the library's.
TEST(SecondOrderMode, OnePeriodMapIsTheMatrixExponential) {
  std::mt19937_64 rng(4040);
  std::uniform_real_distribution<double> u(0.05, 3.0), im(-3.0, 3.0), h(0.01, 2.0);
  for (int trial = 0; trial < 200; ++trial) {
    const cd lambda(u(rng), im(rng));
    const SecondOrderGains g{u(rng), u(rng), u(rng)};
    const double period = h(rng);
    Eigen::Matrix3cd a = Eigen::Matrix3cd::Zero();
    a(0, 1) = 1.0 / g.time_scale;
    a(1, 2) = 1.0;
    const Eigen::Matrix3cd e = (period * a).exp();
    Eigen::Matrix2cd m = e.topLeftCorner(2, 2);
    m.col(0) += e.topRightCorner(2, 1) * (-g.k_energy * lambda);
    m.col(1) += e.topRightCorner(2, 1) * (-g.k_power * lambda);
    const double rho = m.eigenvalues().cwiseAbs().maxCoeff();
    EXPECT_NEAR(second_order_spectral_radius(lambda, g, period), rho, 1e-12 * (1 + rho));
  }
}

// A real mode: Jury's conditions for the real quadratic give the period bound in closed form,
// min(2 / (kP lambda), 2 kP T / kE) (the flip z = -1, and the product of the roots reaching 1):
// an independent check of the scan and bisection.
TEST(SecondOrderMode, RealModeBoundIsJurys) {
  std::mt19937_64 rng(3030);
  std::uniform_real_distribution<double> lu(-3.0, 3.0);
  for (int trial = 0; trial < 300; ++trial) {
    const double lambda = std::exp(lu(rng));
    const SecondOrderGains g{std::exp(lu(rng)), std::exp(lu(rng)), std::exp(lu(rng))};
    const double jury =
        std::min(2.0 / (g.k_power * lambda), 2.0 * g.k_power * g.time_scale / g.k_energy);
    EXPECT_NEAR(second_order_sampling_bound(lambda, g), jury, 1e-9 * jury);
  }
}

// The delay margin is positive exactly when the undelayed mode is stable (roots of
// s^2 + kP lambda s + (kE/T) lambda computed here), and at the margin the quasi-polynomial
// s^2 + lambda (kP s + kE/T) e^{-s tau} has a root on the imaginary axis: a scan of its modulus
// over s = i omega (both signs of omega, refined three times) reaches 0 to rounding.
TEST(SecondOrderMode, DelayMarginIsAnImaginaryAxisRoot) {
  std::mt19937_64 rng(2020);
  std::uniform_real_distribution<double> u(0.05, 3.0), im(-3.0, 3.0);
  int stable = 0, unstable = 0;
  for (int trial = 0; trial < 400; ++trial) {
    const cd lambda(u(rng), im(rng));
    const SecondOrderGains g{u(rng), u(rng), u(rng)};
    const double ge = g.k_energy / g.time_scale;
    // Continuous roots of s^2 + kP lambda s + ge lambda = 0.
    const cd d = std::sqrt(g.k_power * g.k_power * lambda * lambda - 4.0 * ge * lambda);
    const cd s1 = 0.5 * (-g.k_power * lambda + d), s2 = 0.5 * (-g.k_power * lambda - d);
    const bool continuous_stable = s1.real() < 0 && s2.real() < 0;
    const double tau = second_order_delay_margin(lambda, g);
    EXPECT_EQ(tau > 0.0, continuous_stable) << lambda;
    if (!continuous_stable) {
      ++unstable;
      continue;
    }
    ++stable;
    // Some s = i omega, omega real, is a root at tau: min over omega of |char(i omega)| / scale.
    double best = 1e300;
    for (double sign : {-1.0, 1.0}) {
      double lo = 0.0, hi = 10.0 * (1.0 + std::abs(lambda) * (1 + g.k_power) + ge);
      for (int it = 0; it < 3; ++it) {  // coarse-to-fine scan of |char(i omega)|
        double arg = lo, val = 1e300;
        for (int j = 0; j <= 4000; ++j) {
          const double w = lo + (hi - lo) * j / 4000.0;
          const cd s(0.0, sign * w);
          const double c = std::abs(s * s + lambda * (g.k_power * s + ge) * std::exp(-s * tau)) /
                           (w * w + std::abs(lambda) * (g.k_power * w + ge));
          if (c < val) val = c, arg = w;
        }
        const double width = (hi - lo) / 2000.0;
        lo = std::max(0.0, arg - width);
        hi = arg + width;
        best = std::min(best, val);
      }
    }
    EXPECT_LT(best, 1e-6) << "lambda=" << lambda << " tau=" << tau;
  }
  EXPECT_GT(stable, 50);
  EXPECT_GT(unstable, 20);
}

// Without a complete spectrum (above the dense limit) the bounds are unknown, never guessed: null
// and "unverified"; delay independence is a theorem and stays decided.
TEST(Certificates, UnverifiedAboveTheDenseLimit) {
  const Fleet f = fleets(1, 20261219).front();
  ModelStabilityOptions small;
  small.dense_max_nodes = 2;
  const ModelCertificates c = certify_model(f.model, analyze_model(f.model, small));
  for (Loop loop : kLoops) {
    const LoopCertificate& l = certificate(c, loop);
    EXPECT_EQ(l.status, CertificateStatus::unverified) << name(loop);
    EXPECT_FALSE(l.max_sampling_period_s.has_value()) << name(loop);
    EXPECT_FALSE(l.delay_margin_s.has_value()) << name(loop);
    EXPECT_FALSE(l.reason.empty()) << name(loop);
    EXPECT_EQ(l.delay_independent, std::optional<bool>(loop != Loop::soc)) << name(loop);
  }
  // Dense, the same model is verified.
  EXPECT_EQ(f.certs.voltage.status, CertificateStatus::verified);
  EXPECT_EQ(f.certs.soc.status, CertificateStatus::verified);
}

}  // namespace
}  // namespace perron
