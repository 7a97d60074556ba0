// The agent-level simulator (sim/agent_simulator.hpp) against `perron analyze`'s certificates
// (analysis/sampled_delay.hpp, docs/theory.md section 9): the certificates are computed by
// analyze_model + certify_model, exactly what `perron analyze` reports, and the verdicts come from
// simulate_agents, what `perron simulate` runs with a [communication] table. Neither side uses
// the other's formulas.
//
//  - Sampling (9.1): at 0.9x (and 0.99x) a loop's max_sampling_period_s the loop converges, at
//    1.1x (and 1.01x) it diverges, on seeded random fleets (n = 3..8) and every loop. All agents
//    share one period, so the other loops' gains are scaled down until their own bounds are 4x the
//    tested period (first order: the bound is 1/k times a graph constant; second order: kP -> a kP,
//    kE -> a^2 kE divides it by a), they start at rest, and only the tested loop's own error
//    is judged. A run that neither converges nor diverges within its budget is undecided (the
//    band the 10 % does not resolve); few are allowed and both verdicts are demanded.
//  - Delays. The simulator delays the RECEIVED messages only: an agent's own measurement is
//    its current state at its sample instant (agent_simulator.cc, agent_publish/agent_update),
//    which the first test checks against an oracle. So delay_margin_s (own state delayed too,
//    9.2) cannot be exercised here (tests/sampled_delay_test.cc does, with its own DDE
//    integrator); what can is the delay_independent verdict (9.3): the first-order loops
//    converge at received delays of 1.1, 3 and 10 times their delay_margin_s, and the SoC loop,
//    refuted, diverges for a constant received delay above the tau* its reason states. The
//    period is small enough that sampling does not decide (see the comments there).
//  - The gap between the two: the sampled first-order loop is delay-independent for periods with
//    h g (1 + b_max) <= 1 (proved below), and a period inside max_sampling_period_s but above that
//    can diverge with a received delay of 1.5 periods although analyze reports the loop
//    delay-independent.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <random>
#include <string>
#include <vector>

#include "model_support.hpp"
#include "perron/analysis/sampled_delay.hpp"
#include "perron/closed_loop.hpp"
#include "perron/model_stability.hpp"
#include "perron/sim/agent_simulator.hpp"
#include "test_support.hpp"

namespace perron::sim {
namespace {

enum class Loop { voltage, reactive, soc };
constexpr Loop kLoops[] = {Loop::voltage, Loop::reactive, Loop::soc};
const char* name(Loop l) {
  return l == Loop::voltage ? "voltage" : l == Loop::reactive ? "reactive" : "soc";
}
enum class Verdict { converged, diverged, undecided };
const char* name(Verdict v) {
  return v == Verdict::converged ? "converged" : v == Verdict::diverged ? "diverged" : "undecided";
}

ModelCertificates certify(const ClosedLoopModel& m) { return certify_model(m, analyze_model(m)); }
const LoopCertificate& certificate(const ModelCertificates& c, Loop l) {
  return l == Loop::voltage ? c.voltage : l == Loop::reactive ? c.reactive : c.soc;
}

// Seeded random fleets (n = 3..8, one or two leaders) whose three loops are verified stable.
std::vector<ClosedLoopModel> fleets(int count, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<ClosedLoopModel> out;
  while (static_cast<int>(out.size()) < count) {
    const int n = 3 + static_cast<int>(out.size()) % 6;
    ClosedLoopModel m = testing::random_model_on(testing::random_strong_graph(n, n, rng),
                                                 1 + static_cast<int>(out.size()) % 2, rng);
    if (analyze_model(m).verdict() != std::optional<bool>(true)) continue;
    out.push_back(std::move(m));
  }
  return out;
}

// Every loop at its objective (V = V*, Q = 0, P = 0, E = E0, where the rates vanish) except
// `loop`, perturbed at random by up to 0.1.
std::vector<double> initial_state(const ClosedLoopModel& m, Loop loop, std::mt19937_64& rng) {
  const auto n = static_cast<std::size_t>(m.num_agents());
  const std::vector<double> vstar = voltage_equilibrium(m, model_references(m));
  std::uniform_real_distribution<double> u(-0.1, 0.1);
  std::vector<double> x(m.state_size());
  StateView s(x, n);
  for (std::size_t i = 0; i < n; ++i) {
    s.vn()[i] = vstar[i] + (loop == Loop::voltage ? u(rng) : 0.0);
    s.q()[i] = loop == Loop::reactive ? u(rng) : 0.0;
    s.e()[i] = m.gains.soc_reference + (loop == Loop::soc ? u(rng) : 0.0);
    s.p()[i] = loop == Loop::soc ? u(rng) : 0.0;
  }
  return x;
}

double spread(const std::vector<double>& v) {
  const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
  return *hi - *lo;
}

// One output row's distance of `loop` from its objective, from the simulator's trace (columns
// V, Q, Vn, E, P per agent; every agent recorded): max |V - V*| (voltage), the spread of KQ_i Q_i
// (reactive), the spreads of KP_i P_i and of E_i (SoC; the common power is the structural mode).
double loop_error(const ClosedLoopModel& m, const SimulationResult& r, std::size_t row, Loop loop) {
  const auto n = static_cast<std::size_t>(m.num_agents());
  const std::vector<double>& x = r.rows[row];
  std::vector<double> a(n), b(n);
  double err = 0.0;
  for (std::size_t i = 0; i < n; ++i) {
    const AgentParameters& ag = m.agents[i];
    err = std::max(err, std::abs(x[i] - r.voltage_target[i]));
    a[i] = loop == Loop::reactive ? ag.droop_q * x[n + i] : ag.inv_capacity * x[4 * n + i];
    b[i] = x[3 * n + i];
  }
  if (loop == Loop::reactive) return spread(a);
  if (loop == Loop::soc) return spread(a) + spread(b);
  return err;
}

// Runs the fleet with ideal links (or a constant received delay) for `steps` periods and judges
// `loop` by its error at the end relative to the start: below 1e-6 converged, above 1e4 (or the
// simulator's divergence guard, |x| > 1e4) diverged. Undecided runs are repeated on an 8x longer
// horizon, up to `max_steps` periods.
// `max_age` (if given) receives the largest age of data a controller used in the last run.
Verdict run(const ClosedLoopModel& m, Loop loop, std::span<const double> x0, double h, double delay,
            long steps, long max_steps, double* max_age = nullptr) {
  for (;; steps *= 8) {
    AgentSimulationOptions o;
    o.communication.period = h;
    o.communication.channel.delay = delay;
    o.base.duration = static_cast<double>(steps) * h;
    o.base.output_interval = o.base.duration / 64;
    o.base.divergence_limit = 1e4;
    const AgentSimulationResult ar = simulate_agents(m, x0, o);
    const SimulationResult& r = ar.base;
    if (max_age) *max_age = ar.stats.max_age_used;
    const double e0 = loop_error(m, r, 0, loop);
    const double e = loop_error(m, r, r.rows.size() - 1, loop);
    if (r.diverged || !(e < 1e4 * e0)) return Verdict::diverged;
    if (e < 1e-6 * e0) return Verdict::converged;
    if (steps * 8 > max_steps) return Verdict::undecided;
  }
}

struct Tally {
  int undecided = 0, converged = 0, diverged = 0;
  void add(Verdict expected, Verdict got, const std::string& what) {
    if (got == Verdict::undecided) {
      ++undecided;
      std::cout << "[ info ] undecided: " << what << "\n";
      return;
    }
    (got == Verdict::converged ? converged : diverged)++;
    if (got != expected)
      ADD_FAILURE() << what << ": expected " << name(expected) << ", got " << name(got);
  }
  void check(const char* label, int min_each) const {
    const int decided = converged + diverged;
    std::cout << "[ info ] " << label << ": " << decided << " decided (" << converged
              << " converged, " << diverged << " diverged), " << undecided << " undecided\n";
    EXPECT_GE(converged, min_each) << label;
    EXPECT_GE(diverged, min_each) << label;
    EXPECT_LE(undecided * 10, decided) << label;  // the band stays small
  }
};

// The other loops' gains scaled so that their sampling bounds are at least 4 h.
ClosedLoopModel quiet_others(ClosedLoopModel m, Loop loop, double h, const ModelCertificates& c) {
  const auto shrink = [&](const LoopCertificate& lc) {
    return std::min(1.0, *lc.max_sampling_period_s / (4.0 * h));
  };
  if (loop != Loop::voltage) m.gains.k_voltage *= shrink(c.voltage);
  if (loop != Loop::reactive) m.gains.k_reactive *= shrink(c.reactive);
  if (loop != Loop::soc) {
    const double a = shrink(c.soc);
    m.gains.k_power *= a;
    m.gains.k_energy *= a * a;
  }
  return m;
}

// ---- What the simulator delays ------------------------------------------------------------

// Oracle for a constant link delay d = (m + 1/2) h with synchronous clocks: the message agent j
// publishes at t_k (its state at t_k) arrives at t_k + d and is first used at t_{k+m+1}; before
// the first one arrives the sender is missing and skipped. The agent's OWN measurement is its
// state at t_k. So, with ideal loss, the fleet is
//   sp_{k+1} = sp_k + h r(own x_k, neighbours' x_{k-m-1}),   E exact in between,
// the sampled form of 9.3's received-only delay, which the delay tests below rely on.
TEST(AgentCertificates, ReceivedStatesAreDelayedTheOwnStateIsNot) {
  std::mt19937_64 rng(8801);
  const ClosedLoopModel m =
      testing::random_model_on(testing::random_strong_graph(6, 6, rng), 2, rng);
  const auto n = static_cast<std::size_t>(m.num_agents());
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<double> x0(m.state_size());
  StateView s0(x0, n);
  for (std::size_t i = 0; i < n; ++i)
    s0.set_agent(i, {1.0 + 0.05 * u(rng), 0.1 * u(rng), 0.6 + 0.2 * u(rng), 0.1 * u(rng)});
  const double h = 0x1p-6;
  const int lag = 3;  // m
  AgentSimulationOptions o;
  o.communication.period = h;
  o.communication.channel.delay = (lag + 0.5) * h;
  o.base.duration = 64 * h;
  o.base.output_interval = 4 * h;
  const AgentSimulationResult r = simulate_agents(m, x0, o);
  std::vector<std::vector<double>> history{x0};
  std::vector<double> x = x0;
  const auto off = m.graph.row_offsets();
  const auto nb = m.graph.in_neighbours();
  std::size_t row = 0;
  for (int k = 0; k <= 64; ++k) {
    const ConstStateView s(x, n);
    if (k % 4 == 0) {
      const std::vector<double>& got = r.base.rows[row++];
      for (std::size_t i = 0; i < n; ++i) {
        EXPECT_NEAR(got[n + i], s.q()[i], 1e-12) << "k " << k;
        EXPECT_NEAR(got[2 * n + i], s.vn()[i], 1e-12);
        EXPECT_NEAR(got[3 * n + i], s.e()[i], 1e-12);
        EXPECT_NEAR(got[4 * n + i], s.p()[i], 1e-12);
      }
    }
    std::vector<double> next = x;
    StateView sn(next, n);
    for (std::size_t i = 0; i < n; ++i) {
      NeighbourAverages avg;
      if (k - lag - 1 >= 0) {
        const ConstStateView past(history[static_cast<std::size_t>(k - lag - 1)], n);
        for (auto q = off[i]; q < off[i + 1]; ++q) {
          const auto qq = static_cast<std::size_t>(q);
          const auto j = static_cast<std::size_t>(nb[qq]);
          const AgentMessage msg = make_message(m.agents[j], m.gains, past.agent(j));
          avg.v += m.scaled_voltage[qq] * msg.v;
          avg.q += m.scaled_reactive[qq] * msg.q;
          avg.p += m.scaled_power[qq] * msg.p;
          avg.ed += m.scaled_power[qq] * msg.ed;
        }
      }
      const AgentParameters& a = m.agents[i];
      const SetPointRates rt =
          secondary_rates(a, m.gains, AbstractPlant::measure(a.droop_q, s.agent(i)), avg);
      sn.vn()[i] += h * rt.vn;
      sn.q()[i] += h * rt.q;
      sn.p()[i] += h * rt.p;
      sn.e()[i] -= a.inv_capacity / m.gains.time_scale * (s.p()[i] * h + rt.p * h * h / 2);
    }
    x = next;
    history.push_back(x);
  }
  EXPECT_EQ(row, r.base.rows.size());
}

// ---- Sampling ------------------------------------------------------------------------------

TEST(AgentCertificates, SamplingBoundSeparatesConvergenceFromDivergence) {
  std::mt19937_64 rng(8802);
  Tally tally;
  for (const ClosedLoopModel& f : fleets(10, 20261220)) {
    const ModelCertificates c = certify(f);
    for (Loop loop : kLoops) {
      const LoopCertificate& lc = certificate(c, loop);
      ASSERT_EQ(lc.status, CertificateStatus::verified);
      ASSERT_TRUE(lc.max_sampling_period_s && std::isfinite(*lc.max_sampling_period_s));
      const double bound = *lc.max_sampling_period_s;
      ASSERT_GT(bound, 0.0);
      const ClosedLoopModel m = quiet_others(f, loop, 1.1 * bound, c);
      // The loops are decoupled: the tested loop's bound is unchanged, the others are far off.
      const ModelCertificates cq = certify(m);
      EXPECT_NEAR(*certificate(cq, loop).max_sampling_period_s, bound, 1e-9 * bound);
      for (Loop other : kLoops)
        if (other != loop) EXPECT_GE(*certificate(cq, other).max_sampling_period_s, 4.0 * bound);
      const auto x0 = initial_state(m, loop, rng);
      // 10 % off as the issue asks, and 1 % off: the bound is sharp.
      for (double factor : {0.9, 0.99, 1.01, 1.1}) {
        const Verdict v = run(m, loop, x0, factor * bound, 0.0, 2000, 128000);
        tally.add(factor < 1 ? Verdict::converged : Verdict::diverged, v,
                  std::string(name(loop)) + " n=" + std::to_string(m.num_agents()) +
                      " h=" + std::to_string(factor) + " x " + std::to_string(bound));
      }
    }
  }
  tally.check("agent simulator, sampling period 0.9x, 0.99x, 1.01x, 1.1x max_sampling_period_s",
              50);
}

// ---- Received delays -----------------------------------------------------------------------

// The first-order loops are certified delay-independent for received delays (9.3). The sampled
// loop inherits it when h g (1 + b_i) <= 1 for every agent (g the loop's gain): a root z with
// |z| >= 1 of  z^{m+1} y_i = (1 - h g (1 + b_i)) z^m y_i + h g sum_j P~_ij y_j  at the agent of
// largest |y_i| needs |z - (1 - h g (1 + b_i))| <= h g, while the left side is >= h g (1 + b_i):
// only z = 1 of the leaderless consensus mode remains, as in continuous time. Received delays far
// beyond delay_margin_s (where an own-state delay diverges, tests/sampled_delay_test.cc) converge.
TEST(AgentCertificates, FirstOrderLoopsConvergeAtReceivedDelaysFarBeyondTheMargin) {
  std::mt19937_64 rng(8803);
  int converged = 0, runs = 0;
  for (const ClosedLoopModel& m : fleets(4, 20261221)) {
    const ModelCertificates c = certify(m);
    double bmax = 0.0;
    for (const AgentParameters& a : m.agents) bmax = std::max(bmax, a.pinning_gain);
    for (Loop loop : {Loop::voltage, Loop::reactive}) {
      const LoopCertificate& lc = certificate(c, loop);
      ASSERT_EQ(lc.delay_independent, std::optional<bool>(true)) << lc.delay_independent_reason;
      const double g = loop == Loop::voltage ? m.gains.k_voltage : m.gains.k_reactive;
      const double b = loop == Loop::voltage ? bmax : 0.0;
      const auto x0 = initial_state(m, loop, rng);
      for (double factor : {1.1, 3.0, 10.0}) {
        const double tau = factor * *lc.delay_margin_s;
        const double h =
            std::min({0.5 / (g * (1.0 + b)), tau / 8.0, 0.25 * *lc.max_sampling_period_s});
        double age = 0.0;
        const Verdict v = run(m, loop, x0, h, tau, static_cast<long>(std::ceil(50 * tau / h)),
                              static_cast<long>(std::ceil(3200 * tau / h)), &age);
        EXPECT_GE(age, tau);  // the controllers did use data that old
        EXPECT_EQ(v, Verdict::converged) << name(loop) << " n=" << m.num_agents()
                                         << " received delay " << factor << "x delay_margin_s";
        converged += v == Verdict::converged;
        ++runs;
      }
    }
  }
  EXPECT_EQ(runs, 24);
  EXPECT_EQ(converged, runs);
}

// The gap between the two certificates: max_sampling_period_s assumes no delay and
// delay_independent is a continuous-time theorem, and the sampled loop with a received delay
// needs h g (1 + b_i) <= 1 (above). A period inside max_sampling_period_s but above
// 1 / (g (1 + b_max)) converges without delay and can diverge with a received delay of 1.5
// periods (one sample late), a loop that analyze reports as delay-independent. Periods with
// h g (1 + b_max) <= 1 converge, as proved.
TEST(AgentCertificates, SampledDelayIndependenceNeedsThePeriodBelowOneOverTheOwnGain) {
  std::mt19937_64 rng(8805);
  int counterexamples = 0, proved = 0;
  for (const ClosedLoopModel& f : fleets(10, 20261223)) {
    const ModelCertificates c = certify(f);
    double bmax = 0.0;
    for (const AgentParameters& a : f.agents) bmax = std::max(bmax, a.pinning_gain);
    for (Loop loop : {Loop::voltage, Loop::reactive}) {
      const LoopCertificate& lc = certificate(c, loop);
      ASSERT_EQ(lc.delay_independent, std::optional<bool>(true));
      const double g = loop == Loop::voltage ? f.gains.k_voltage : f.gains.k_reactive;
      const double b = loop == Loop::voltage ? bmax : 0.0;
      const double h = 0.9 * *lc.max_sampling_period_s;
      const ClosedLoopModel m = quiet_others(f, loop, h, c);
      const auto x0 = initial_state(m, loop, rng);
      const Verdict undelayed = run(m, loop, x0, h, 0.0, 2000, 128000);
      const Verdict delayed = run(m, loop, x0, h, 1.5 * h, 2000, 128000);
      EXPECT_EQ(undelayed, Verdict::converged) << name(loop) << " n=" << m.num_agents();
      if (h * g * (1.0 + b) <= 1.0) {
        EXPECT_EQ(delayed, Verdict::converged) << name(loop) << " n=" << m.num_agents();
        ++proved;
      } else {
        counterexamples += delayed == Verdict::diverged;
      }
    }
  }
  std::cout << "[ info ] " << proved << " runs with h g (1 + b) <= 1 converged; " << counterexamples
            << " with h g (1 + b) > 1 diverged at a 1.5 h received delay\n";
  EXPECT_GE(proved, 3);
  EXPECT_GE(counterexamples, 3);
}

// The SoC loop is refuted (9.3): above tau* (stated in delay_independent_reason) the consensus
// mode -- every KP_i P_i together, invisible to the sharing spreads -- oscillates with growing
// amplitude. Gains as in tests/sampled_delay_test.cc (tau* = 1.79 s, growth 0.07/s at 1.2 tau*).
// The period h = tau*/40 is 1/4 of the SoC sampling bound or less, and the same fleet with the
// same h and no delay converges (so the delay decides, not the sampling).
TEST(AgentCertificates, SocLoopDivergesForReceivedDelaysAboveTheRefutedTauStar) {
  std::mt19937_64 rng(8804);
  int checked = 0;
  for (ClosedLoopModel m : fleets(6, 20261222)) {
    m.gains.k_power = 2.0;
    m.gains.k_energy = 4.0;
    m.gains.time_scale = 1.0;
    const ModelStability st = analyze_model(m);
    if (!st.soc.condition_holds.value_or(false)) continue;
    const LoopCertificate c = certify_model(m, st).soc;
    ASSERT_EQ(c.delay_independent, std::optional<bool>(false));
    // tau* as analyze states it: "... delayed by tau = <tau*> s ...".
    const auto at = c.delay_independent_reason.find("tau = ");
    ASSERT_NE(at, std::string::npos) << c.delay_independent_reason;
    const double tau_star = std::strtod(c.delay_independent_reason.c_str() + at + 6, nullptr);
    ASSERT_GT(tau_star, 0.0) << c.delay_independent_reason;
    const double h = tau_star / 40.0;
    ASSERT_LE(4.0 * h, *c.max_sampling_period_s);
    const auto x0 = initial_state(m, Loop::soc, rng);
    EXPECT_EQ(run(m, Loop::soc, x0, h, 0.0, 2000, 16000), Verdict::converged)
        << "n=" << m.num_agents() << " no delay";
    const auto n = static_cast<std::size_t>(m.num_agents());
    const auto pmax = [&](const std::vector<double>& row) {
      double p = 0.0;
      for (std::size_t i = 0; i < n; ++i) p = std::max(p, std::abs(row[4 * n + i]));
      return p;
    };
    for (double factor : {1.2, 2.0}) {
      AgentSimulationOptions o;
      o.communication.period = h;
      o.communication.channel.delay = factor * tau_star;
      o.base.duration = 150.0 * tau_star;
      o.base.output_interval = tau_star;
      o.base.divergence_limit = 1e4;
      const SimulationResult r = simulate_agents(m, x0, o).base;
      double late = 0.0;
      for (const auto& row : r.rows) late = std::max(late, pmax(row));
      EXPECT_TRUE(r.diverged || late > 1e4 * pmax(r.rows.front()))
          << "n=" << m.num_agents() << " received delay " << factor << " tau*, max |P| " << late;
    }
    ++checked;
  }
  std::cout << "[ info ] " << checked << " fleets diverged at 1.2 and 2 tau*\n";
  EXPECT_GE(checked, 3);
}

}  // namespace
}  // namespace perron::sim
