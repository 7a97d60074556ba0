// The simulator: ARKODE against the exact matrix exponential of the linear closed loop, the
// paper's case reaching its objectives, the Table I modes, events, divergence and the online
// summary against the one computed from full traces.
#include "perron/simulator.hpp"

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <tuple>
#include <unsupported/Eigen/MatrixFunctions>

#include "perron/perron_root.hpp"
#include "perron/report.hpp"
#include "perron/scenario.hpp"
#include "test_support.hpp"

namespace perron {
namespace {

// The closed loop is affine, dx = A x + c. A and c are read off the right-hand side by probing
// (its agreement with the matrix form of the laws is tested in closed_loop_test.cc).
void affine_form(const ClosedLoopModel& m, const std::vector<double>& refs, Eigen::MatrixXd& A,
                 Eigen::VectorXd& c) {
  const auto size = m.state_size();
  std::vector<double> x(size, 0.0), f0(size), f(size),
      work(2 * static_cast<std::size_t>(m.num_agents()));
  closed_loop_rhs(m, refs, x, f0, work);
  A.resize(static_cast<Eigen::Index>(size), static_cast<Eigen::Index>(size));
  c = Eigen::Map<Eigen::VectorXd>(f0.data(), static_cast<Eigen::Index>(size));
  for (std::size_t k = 0; k < size; ++k) {
    x[k] = 1.0;
    closed_loop_rhs(m, refs, x, f, work);
    x[k] = 0.0;
    for (std::size_t r = 0; r < size; ++r)
      A(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(k)) = f[r] - f0[r];
  }
}

// exp(t [[A, c], [0, 0]]) [x0; 1]: the exact solution of dx = A x + c.
Eigen::VectorXd exact(const Eigen::MatrixXd& A, const Eigen::VectorXd& c, const Eigen::VectorXd& x0,
                      double t) {
  const auto s = A.rows();
  Eigen::MatrixXd aug = Eigen::MatrixXd::Zero(s + 1, s + 1);
  aug.topLeftCorner(s, s) = A * t;
  aug.topRightCorner(s, 1) = c * t;
  Eigen::VectorXd z(s + 1);
  z << x0, 1.0;
  const Eigen::MatrixXd e = aug.exp();
  return (e * z).head(s);
}

Scenario paper() { return parse_scenario(paper_case_toml(), "paper_case.toml"); }

TEST(Simulator, ArkodeAgreesWithMatrixExponentialAcrossEvents) {
  Scenario s = paper();
  s.duration = 45.0;
  s.output_interval = 0.5;
  s.solver.rtol = 1e-10;
  s.solver.atol = 1e-12;
  const ClosedLoopModel m = scenario_model(s);
  const SimulationOptions opt = scenario_options(s, m);
  const std::vector<double> x0 = initial_state(s, m);
  const SimulationResult r = simulate(m, x0, opt);
  ASSERT_TRUE(r.completed) << r.failure;
  Eigen::MatrixXd A;
  Eigen::VectorXd c;
  affine_form(m, model_references(m), A, c);
  // Exact: propagate segment by segment, applying the load steps at 20 s and 40 s.
  Eigen::VectorXd x =
      Eigen::Map<const Eigen::VectorXd>(x0.data(), static_cast<Eigen::Index>(x0.size()));
  double t = 0.0;
  std::size_t next = 0;
  double worst = 0.0;
  const int n = m.num_agents();
  for (std::size_t row = 0; row < r.times.size(); ++row) {
    const double t_out = r.times[row];
    while (next < opt.events.size() && opt.events[next].time <= t_out) {
      x = exact(A, c, x, opt.events[next].time - t);
      t = opt.events[next].time;
      while (next < opt.events.size() && opt.events[next].time == t) {
        std::vector<double> xs(x.data(), x.data() + x.size());
        apply_load_event(m, opt.events[next++], xs);
        x = Eigen::Map<Eigen::VectorXd>(xs.data(), x.size());
      }
    }
    x = exact(A, c, x, t_out - t);
    t = t_out;
    // Row layout V, Q, Vn, E, P; compare Q, Vn, E, P (V is derived).
    for (int i = 0; i < n; ++i) {
      worst = std::max(worst, std::abs(r.rows[row][static_cast<std::size_t>(n + i)] - x[n + i]));
      worst = std::max(worst, std::abs(r.rows[row][static_cast<std::size_t>(2 * n + i)] - x[i]));
      worst = std::max(worst,
                       std::abs(r.rows[row][static_cast<std::size_t>(3 * n + i)] - x[2 * n + i]));
      worst = std::max(worst,
                       std::abs(r.rows[row][static_cast<std::size_t>(4 * n + i)] - x[3 * n + i]));
    }
  }
  EXPECT_LT(worst, 1e-7);
  EXPECT_EQ(r.times.size(), 91u);
}

// The step-size controller changes the steps taken, not the solution (to the tolerance).
TEST(Simulator, ControllerChoiceKeepsTheSolution) {
  Scenario s = paper();
  s.solver.rtol = 1e-9;
  s.solver.atol = 1e-11;
  const ClosedLoopModel m = scenario_model(s);
  const auto a = simulate(m, initial_state(s, m), scenario_options(s, m));
  s.solver.controller = "i";
  s.solver.error_bias = 1.0;
  const auto b = simulate(m, initial_state(s, m), scenario_options(s, m));
  ASSERT_TRUE(a.completed && b.completed);
  EXPECT_NE(a.steps, b.steps);
  for (std::size_t r = 0; r < a.rows.size(); ++r) {
    for (std::size_t c = 0; c < a.rows[r].size(); ++c)
      EXPECT_NEAR(a.rows[r][c], b.rows[r][c], 1e-7);
  }
}

TEST(Simulator, PaperCaseReachesEveryObjective) {
  const Scenario s = paper();
  const ClosedLoopModel m = scenario_model(s);
  const SimulationResult r = simulate(m, initial_state(s, m), scenario_options(s, m));
  ASSERT_TRUE(r.completed) << r.failure;
  EXPECT_LE(r.voltage.final_error, 1e-4);
  EXPECT_LE(r.reactive.final_error, 1e-4);
  EXPECT_LE(r.soc.final_error, 1e-4);
  EXPECT_LE(r.active.final_error, 1e-4);
  for (int i = 0; i < 4; ++i) {
    const auto& a = m.agents[static_cast<std::size_t>(i)];
    EXPECT_NEAR(r.voltage.final_values[static_cast<std::size_t>(i)], a.kappa * s.reference_voltage,
                1e-4);
    EXPECT_NEAR(r.voltage_target[static_cast<std::size_t>(i)], a.kappa * s.reference_voltage,
                1e-12);
  }
  // The initial SoCs are unequal: balancing is the controller's doing.
  EXPECT_GT(std::abs(s.agents[0].soc0 - s.agents[2].soc0), 0.1);
  EXPECT_TRUE(r.voltage.settling_time.has_value());
  EXPECT_TRUE(r.soc.settling_time.has_value());
  EXPECT_GE(*r.soc.settling_time, 40.0);  // measured from the last event
  EXPECT_FALSE(r.soc_out_of_range.has_value());
}

// The leaderless reactive loop conserves u^T Q (u: left Perron vector of Wq with u.v = 1), not
// sum Q; its consensus value is v (u . Q(0)).
TEST(Simulator, ReactiveLoopConservesLeftPerronProjection) {
  Scenario s = paper();
  s.events.clear();
  s.duration = 30.0;
  s.output_interval = 1.0;
  const ClosedLoopModel m = scenario_model(s);
  const SimulationResult r = simulate(m, initial_state(s, m), scenario_options(s, m));
  ASSERT_TRUE(r.completed);
  // u: the left Perron vector of the reactive weights, u . v = 1 (computed here: the model's
  // designs carry no independent certificate).
  const std::vector<double> u =
      left_perron_vector(m.graph, m.reactive_design.weights, m.reactive_design.target).vector;
  auto project = [&](const std::vector<double>& row) {
    double acc = 0.0;
    for (int i = 0; i < 4; ++i)
      acc += u[static_cast<std::size_t>(i)] * row[static_cast<std::size_t>(4 + i)];
    return acc;
  };
  auto total = [&](const std::vector<double>& row) { return row[4] + row[5] + row[6] + row[7]; };
  EXPECT_NEAR(project(r.rows.front()), project(r.rows.back()), 1e-9);
  EXPECT_GT(std::abs(total(r.rows.front()) - total(r.rows.back())), 1e-3);
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(r.reactive.final_values[static_cast<std::size_t>(i)],
                (1.0 / m.agents[static_cast<std::size_t>(i)].droop_q) * project(r.rows.front()),
                1e-6);
  }
}

ClosedLoopModel mode_model(std::vector<double> kappa, std::vector<double> pinning,
                           std::vector<double> refs, std::mt19937_64& rng) {
  const int n = static_cast<int>(kappa.size());
  Graph g = testing::random_strong_graph(n, n, rng);
  std::vector<AgentParameters> agents(static_cast<std::size_t>(n));
  std::uniform_real_distribution<double> u(0.4, 1.2);
  for (int i = 0; i < n; ++i) {
    auto& a = agents[static_cast<std::size_t>(i)];
    a.kappa = kappa[static_cast<std::size_t>(i)];
    a.droop_q = u(rng);
    a.inv_capacity = u(rng);
    a.pinning_gain = pinning[static_cast<std::size_t>(i)];
    a.reference = refs[static_cast<std::size_t>(i)];
  }
  ControlGains gains{3.0, 3.0, 4.0, 4.0, 1.0, 1.0};
  return build_closed_loop(std::move(g), agents, gains);
}

// A horizon long enough for every loop to decay by e^-25 (< 1e-10), from the model's spectra.
double settling_horizon(const ClosedLoopModel& m) {
  const ModelStability st = analyze_model(m);
  const double slowest =
      std::min({st.voltage.decay_rate, st.reactive.decay_rate, st.soc.closed_loop.decay_rate});
  EXPECT_GT(slowest, 0.0);
  return 25.0 / slowest;
}

SimulationResult run(const ClosedLoopModel& m, std::mt19937_64& rng) {
  const double duration = settling_horizon(m);
  std::uniform_real_distribution<double> u(0.2, 0.9);
  std::vector<AgentState> states(static_cast<std::size_t>(m.num_agents()));
  for (auto& st : states) st = {u(rng) + 0.5, u(rng) - 0.5, u(rng), u(rng) - 0.5};
  SimulationOptions o;
  o.duration = duration;
  o.output_interval = duration / 100;
  return simulate(m, pack_state(states), o);
}

// Table I modes.
TEST(Simulator, ConsensusMode) {
  std::mt19937_64 rng(3);
  const ClosedLoopModel m = mode_model(std::vector<double>(8, 1.0), {1, 0, 0, 0, 0, 0, 0, 0},
                                       std::vector<double>(8, 1.02), rng);
  const SimulationResult r = run(m, rng);
  ASSERT_TRUE(r.completed);
  for (double v : r.voltage.final_values) EXPECT_NEAR(v, 1.02, 1e-6);
}

TEST(Simulator, MulticonsensusAndPrescribedSteadyState) {
  std::mt19937_64 rng(4);
  const std::vector<double> kappa{1.1, 0.95, 1.02, 1.05, 0.98, 1.0};
  const ClosedLoopModel m =
      mode_model(kappa, {0, 0, 1, 0, 0, 0}, std::vector<double>(6, 0.99), rng);
  const SimulationResult r = run(m, rng);
  ASSERT_TRUE(r.completed);
  for (int i = 0; i < 6; ++i)
    EXPECT_NEAR(r.voltage.final_values[static_cast<std::size_t>(i)],
                kappa[static_cast<std::size_t>(i)] * 0.99, 1e-6);
  EXPECT_LT(r.reactive.final_error, 1e-6);  // KQ_i Q_i common: proportional sharing
  EXPECT_LT(r.soc.final_error, 1e-6);
  EXPECT_LT(r.active.final_error, 1e-6);
}

TEST(Simulator, ContainmentMode) {
  std::mt19937_64 rng(5);
  const ClosedLoopModel m = mode_model(std::vector<double>(7, 1.0), {1, 0, 0, 1, 0, 1, 0},
                                       {0.97, 1, 1, 1.03, 1, 1.0, 1}, rng);
  const SimulationResult r = run(m, rng);
  ASSERT_TRUE(r.completed);
  for (double v : r.voltage.final_values) {
    EXPECT_GE(v, 0.97 - 1e-6);
    EXPECT_LE(v, 1.03 + 1e-6);
  }
  EXPECT_LT(r.voltage.final_error, 1e-6);  // reached V*, the containment equilibrium
}

TEST(Simulator, UnstableGainsDivergeWithoutNonFiniteOutput) {
  Scenario s = paper();
  s.gains.k_power = 0.05;  // kP^2 T / kE far below the bound
  s.gains.time_scale = 1.0;
  s.gains.k_energy = 10.0;
  s.events.clear();
  s.duration = 2000.0;
  s.output_interval = 1.0;
  const ClosedLoopModel m = scenario_model(s);
  SimulationOptions o = scenario_options(s, m);
  o.divergence_limit = 1e3;
  const SimulationResult r = simulate(m, initial_state(s, m), o);
  EXPECT_FALSE(r.completed);
  EXPECT_TRUE(r.diverged);
  for (const auto& row : r.rows) {
    for (double v : row) EXPECT_TRUE(std::isfinite(v));
  }
  EXPECT_LT(r.end_time, 2000.0);
}

TEST(Simulator, SameInputSameBytes) {
  const Scenario s = paper();
  const ClosedLoopModel m = scenario_model(s);
  const auto a = simulate(m, initial_state(s, m), scenario_options(s, m));
  const auto b = simulate(m, initial_state(s, m), scenario_options(s, m));
  EXPECT_EQ(timeseries_csv(m, a), timeseries_csv(m, b));
}

TEST(Simulator, ReportsSocExcursion) {
  Scenario s = paper();
  s.gains.time_scale = 0.5;  // drains fast
  s.events.clear();
  for (auto& a : s.agents) a.p0 = 0.5;
  const ClosedLoopModel m = scenario_model(s);
  const auto r = simulate(m, initial_state(s, m), scenario_options(s, m));
  ASSERT_TRUE(r.soc_out_of_range.has_value());
  EXPECT_LT(r.soc_out_of_range->value, 0.0);
  // At the reported time the recorded SoC of that agent is indeed outside [0, 1].
  const auto row =
      std::find(r.times.begin(), r.times.end(), r.soc_out_of_range->time) - r.times.begin();
  EXPECT_LT(r.rows[static_cast<std::size_t>(row)]
                  [static_cast<std::size_t>(12 + r.soc_out_of_range->agent)],
            0.0);
}

// The online summary equals the one computed afterwards from the full traces.
TEST(Simulator, OnlineSummaryEqualsSummaryFromTraces) {
  const Scenario s = paper();
  const ClosedLoopModel m = scenario_model(s);
  const auto r = simulate(m, initial_state(s, m), scenario_options(s, m));
  const int n = 4;
  const double tol = s.settling_tolerance;
  std::vector<double> measure_v, measure_q, measure_e, measure_p;
  for (const auto& row : r.rows) {
    double v = 0, qlo = 1e9, qhi = -1e9, elo = 1e9, ehi = -1e9, plo = 1e9, phi = -1e9;
    for (int i = 0; i < n; ++i) {
      const auto& a = m.agents[static_cast<std::size_t>(i)];
      v = std::max(v, std::abs(row[static_cast<std::size_t>(i)] -
                               r.voltage_target[static_cast<std::size_t>(i)]));
      const double kq = a.droop_q * row[static_cast<std::size_t>(n + i)],
                   e = row[static_cast<std::size_t>(3 * n + i)],
                   kp = a.inv_capacity * row[static_cast<std::size_t>(4 * n + i)];
      qlo = std::min(qlo, kq), qhi = std::max(qhi, kq), elo = std::min(elo, e),
      ehi = std::max(ehi, e), plo = std::min(plo, kp), phi = std::max(phi, kp);
    }
    measure_v.push_back(v), measure_q.push_back(qhi - qlo), measure_e.push_back(ehi - elo),
        measure_p.push_back(phi - plo);
  }
  auto settle = [&](const std::vector<double>& mv) -> std::optional<double> {
    if (mv.back() > tol) return std::nullopt;
    std::size_t k = mv.size();
    while (k > 0 && mv[k - 1] <= tol && r.times[k - 1] >= 40.0) --k;
    return r.times[k];
  };
  EXPECT_DOUBLE_EQ(r.voltage.final_error, measure_v.back());
  EXPECT_DOUBLE_EQ(r.reactive.final_error, measure_q.back());
  EXPECT_DOUBLE_EQ(r.soc.final_error, measure_e.back());
  EXPECT_DOUBLE_EQ(r.active.final_error, measure_p.back());
  EXPECT_EQ(r.voltage.settling_time, settle(measure_v));
  EXPECT_EQ(r.reactive.settling_time, settle(measure_q));
  EXPECT_EQ(r.soc.settling_time, settle(measure_e));
  EXPECT_EQ(r.active.settling_time, settle(measure_p));
}

TEST(Simulator, RecordsOnlyRequestedAgents) {
  const Scenario s = paper();
  const ClosedLoopModel m = scenario_model(s);
  SimulationOptions o = scenario_options(s, m);
  o.record = {2};
  const auto r = simulate(m, initial_state(s, m), o);
  ASSERT_EQ(r.rows.front().size(), 5u);
  EXPECT_EQ(r.voltage.final_values.size(), 4u);  // objectives still cover every agent
  EXPECT_LE(r.voltage.final_error, 1e-4);
}

// The output grid is the decimal one: t_k for h = m 10^-e is the double nearest to k m 10^-e,
// i.e. what a user's "time = 0.3" parses to, and it prints without binary noise.
TEST(Simulator, OutputGridIsDecimal) {
  for (const auto& [h, mantissa, exponent] :
       std::vector<std::tuple<double, long, int>>{{0.1, 1, -1},
                                                  {0.02, 2, -2},
                                                  {0.001, 1, -3},
                                                  {0.3, 3, -1},
                                                  {0.25, 25, -2},
                                                  {1e-5, 1, -5},
                                                  {7.0, 7, 0}}) {
    for (long k = 0; k <= 20000; k += 7) {
      const std::string decimal = std::to_string(k * mantissa) + "e" + std::to_string(exponent);
      EXPECT_EQ(output_grid_time(k, h), std::stod(decimal)) << k << " * " << h;
    }
  }
  const std::vector<double> grid = output_grid(1.0, 0.1);
  ASSERT_EQ(grid.size(), 11u);
  EXPECT_EQ(grid[3], 0.3);
  EXPECT_EQ(grid.back(), 1.0);
  const std::vector<double> ragged = output_grid(1.05, 0.1);  // the horizon is added
  EXPECT_EQ(ragged.back(), 1.05);
  EXPECT_EQ(ragged[ragged.size() - 2], 1.0);
}

// An event within rounding of an output sample (0.3 against 3 * 0.1, 10.2 against 510 * 0.02)
// used to abort the run ("tout too close to t0"). Every such time now runs, and the row at the
// event time holds the state after the jump.
TEST(Simulator, EventsWithinRoundingOfSamplesRun) {
  Scenario s = paper();
  s.events.clear();
  s.duration = 12.0;
  for (const double h : {0.1, 0.02}) {
    s.output_interval = h;
    const ClosedLoopModel m = scenario_model(s);
    const std::vector<double> x0 = initial_state(s, m);
    int runs = 0;
    for (long k = 1; k * h < 11.9; k += (h < 0.05 ? 29 : 3)) {
      // Both spellings of the same instant: the decimal one and the binary product.
      for (const double time : {std::stod(std::to_string(k) + "e0") * h, static_cast<double>(k) * h,
                                std::stod(fmt::format("{}", static_cast<double>(k) * h))}) {
        SimulationOptions o = scenario_options(s, m);
        o.events = {Event{time, EventKind::kLoad, 1, 0.0, 0.5, 0.0}};
        const SimulationResult r = simulate(m, x0, o);
        ASSERT_TRUE(r.completed) << "event at " << time << ", h = " << h << ": " << r.failure;
        ASSERT_EQ(r.times.size(), output_grid(s.duration, h).size());
        const auto row = static_cast<std::size_t>(std::min_element(r.times.begin(), r.times.end(),
                                                                   [&](double a, double b) {
                                                                     return std::abs(a - time) <
                                                                            std::abs(b - time);
                                                                   }) -
                                                  r.times.begin());
        // Q of agent 1 is column 4 + 1: it jumped by 0.5 at this row.
        EXPECT_GT(r.rows[row][5] - r.rows[row - 1][5], 0.4) << "event at " << time;
        ++runs;
      }
    }
    EXPECT_GT(runs, 50);
  }
}

// Steps and evaluations are totals over every segment, not the last one (a do-nothing event
// used to turn "321 steps" into the handful after it).
TEST(Simulator, StepCountsCoverEverySegment) {
  Scenario s = paper();
  s.events.clear();
  const ClosedLoopModel m = scenario_model(s);
  const auto plain = simulate(m, initial_state(s, m), scenario_options(s, m));
  SimulationOptions o = scenario_options(s, m);
  o.events = {Event{79.5, EventKind::kLoad, 0, 0.0, 0.0, 0.0}};
  const auto split = simulate(m, initial_state(s, m), o);
  ASSERT_TRUE(plain.completed && split.completed);
  EXPECT_GE(split.steps, plain.steps);
  EXPECT_LE(split.steps, plain.steps + 20);
  EXPECT_GE(split.rhs_evaluations, plain.rhs_evaluations);
}

// SUNDIALS' own error and warning blocks never reach stderr: the failure is one line in the
// result, with ARKODE's reason.
TEST(Simulator, SolverMessagesAreRoutedNotPrinted) {
  const Scenario s = paper();
  const ClosedLoopModel m = scenario_model(s);
  SimulationOptions o = scenario_options(s, m);
  o.solver.max_steps = 1;
  ::testing::internal::CaptureStderr();
  const SimulationResult r = simulate(m, initial_state(s, m), o);
  const std::string err = ::testing::internal::GetCapturedStderr();
  EXPECT_FALSE(r.completed);
  EXPECT_NE(r.failure.find("ERKStepEvolve"), std::string::npos) << r.failure;
  EXPECT_NE(r.failure.find("mxstep"), std::string::npos) << r.failure;
  EXPECT_EQ(r.failure.find('\n'), std::string::npos);
  EXPECT_EQ(err, "");
  EXPECT_GT(r.steps, 0);
}

// What can be checked before the solver starts is an input error, not a solver message.
TEST(Simulator, RefusesWhatTheSolverCannotDo) {
  const Scenario s = paper();
  const ClosedLoopModel m = scenario_model(s);
  SimulationOptions o = scenario_options(s, m);
  o.solver.atol = 1e-320;
  testing::expect_input_error([&] { simulate(m, initial_state(s, m), o); });
  o = scenario_options(s, m);
  o.solver.rtol = 1e-17;
  testing::expect_input_error([&] { simulate(m, initial_state(s, m), o); });
  o = scenario_options(s, m);
  std::vector<double> x0 = initial_state(s, m);
  x0[5] = 1e300;  // Q of agent 1
  const InputError e = testing::expect_input_error([&] { simulate(m, x0, o); });
  EXPECT_NE(std::string(e.what()).find("agent 'B2'"), std::string::npos) << e.what();
  o.events = {Event{10.0, EventKind::kLoad, 0, 1e300, 0.0, 0.0}};
  testing::expect_input_error([&] { simulate(m, initial_state(s, m), o); });
}

// An event at t = 1e-320 and ten thousand events run without a solver message.
TEST(Simulator, TinyTimesAndManyEventsRun) {
  Scenario s = paper();
  s.events.clear();
  s.duration = 20.0;
  const ClosedLoopModel m = scenario_model(s);
  SimulationOptions o = scenario_options(s, m);
  o.events = {Event{1e-320, EventKind::kLoad, 2, 0.0, 0.3, 0.0}};
  ::testing::internal::CaptureStderr();
  auto r = simulate(m, initial_state(s, m), o);
  EXPECT_EQ(::testing::internal::GetCapturedStderr(), "");
  ASSERT_TRUE(r.completed) << r.failure;
  EXPECT_NEAR(r.rows[0][4 + 2], s.agents[2].q0 + 0.3, 1e-15);  // applied at t = 0
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> when(0.0, s.duration);
  o.events.clear();
  for (int k = 0; k < 10000; ++k)
    o.events.push_back(Event{when(rng), EventKind::kLoad, k % 4, 1e-4, -1e-4, 0.0});
  ::testing::internal::CaptureStderr();
  r = simulate(m, initial_state(s, m), o);
  EXPECT_EQ(::testing::internal::GetCapturedStderr(), "");
  EXPECT_TRUE(r.completed) << r.failure;
}

}  // namespace
}  // namespace perron
