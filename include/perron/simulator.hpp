#pragma once
// Closed-loop simulation: SUNDIALS ARKODE (ERKStep, explicit adaptive Runge-Kutta) on the
// sparse right-hand side of closed_loop.hpp, integrated segment by segment between events,
// sampled on a fixed output grid. Objectives are computed online for every agent, so large
// runs need only record a few traces.
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "perron/closed_loop.hpp"

namespace perron {

// Bounds checked before the solver starts (each a clear InputError, never a solver message).
inline constexpr double kMinRelativeTolerance = 1e-15;   // rounding floor of a double state
inline constexpr double kMinAbsoluteTolerance = 1e-300;  // normal, so 1/atol is finite
inline constexpr double kMaxErrorBias = 1e6;
// The most output samples, duration / output_interval: every recorded agent keeps 5 doubles per
// sample in memory and one CSV row per sample is written, so 1e7 samples are already ~400 MB
// per recorded agent.
inline constexpr double kMaxOutputSamples = 1e7;
// Events within this many output intervals of a grid time (or of each other's integration
// point) are merged with it: no integration segment is shorter than rounding.
inline constexpr double kEventMergeTolerance = 1e-9;

enum class EventKind { kLoad, kReference };

struct SolverOptions {
  double rtol = 1e-8;
  double atol = 1e-10;
  std::string method = "dormand-prince-7-4-5";  // any ARKODE explicit table, see simulator.cc
  long max_steps = 1000000;                     // per output interval
  // Step-size controller (ARKODE's adaptivity methods) "pid", "pi" or "i" (the elementary
  // controller of most other codes, e.g. scipy's RK45), and ARKODE's error bias (the estimated
  // error is multiplied by it before the step is chosen). Empty: ARKODE's defaults.
  std::optional<std::string> controller;
  std::optional<double> error_bias;
  void validate() const;  // throws InputError naming the violated constraint
};

struct Event {
  double time = 0.0;
  EventKind kind = EventKind::kLoad;
  NodeIndex agent = -1;  // -1: every leader (reference events)
  double dP = 0.0, dQ = 0.0, value = 0.0;
};

struct SimulationOptions {
  double duration = 10.0;
  double output_interval = 0.01;
  double settling_tolerance = 1e-3;
  SolverOptions solver;
  std::vector<Event> events;      // any order; applied in time order
  std::vector<NodeIndex> record;  // agents whose traces are kept; empty: all
  // Keep no trace at all (times are still kept, rows are empty; objectives are still tracked).
  // Takes precedence over `record`. For large runs and benchmarks.
  bool record_none = false;
  // Called after every output sample with its time (progress reporting); may be empty.
  std::function<void(double)> on_sample;
  // Divergence guard for --allow-unstable runs: stop when any |x| exceeds this.
  double divergence_limit = 1e6;
  void validate(NodeIndex num_agents) const;
};

// The objective of one loop, tracked online on the output grid.
struct ObjectiveSummary {
  std::vector<double> final_values;     // per agent, at the end
  double final_error = 0.0;             // the objective's measure at the end
  std::optional<double> settling_time;  // first grid time after the last event from which the
                                        // measure stays <= settling tolerance; empty if never
};

struct SocExcursion {
  NodeIndex agent = -1;
  double time = 0.0;
  double value = 0.0;
};

struct SimulationResult {
  // Traces of the recorded agents on the output grid: values[row][col], columns ordered
  // V(recorded..), Q(..), Vn(..), E(..), P(..).
  std::vector<double> times;
  std::vector<NodeIndex> recorded;
  std::vector<std::vector<double>> rows;
  std::vector<double> voltage_target;  // V* per agent
  ObjectiveSummary voltage;            // measure: max_i |V_i - V*_i|
  ObjectiveSummary reactive;           // final_values Q; measure: max_ij |KQ_i Q_i - KQ_j Q_j|
  ObjectiveSummary soc;                // final_values E; measure: max_ij |E_i - E_j|
  ObjectiveSummary active;             // final_values P; measure: max_ij |KP_i P_i - KP_j P_j|
  std::optional<SocExcursion> soc_out_of_range;  // first sample with E outside [0, 1]
  bool completed = false;                        // reached the end of the horizon
  bool diverged = false;
  std::string failure;  // why not completed (solver flag and message, divergence)
  double end_time = 0.0;
  long steps = 0, rhs_evaluations = 0;  // totals over every segment between events
  long solver_warnings = 0;             // ARKODE warnings (routed here, never printed)
  std::string first_solver_warning;     // the first one, one line
};

// Runs the simulation from x0 (size model.state_size()). Numerical failure and divergence are
// reported in the result, never thrown; input errors throw InputError. Events are applied in
// time order; an output row at an event time holds the state *after* the event. SUNDIALS'
// errors and warnings never reach stderr: they are in result.failure / solver_warnings.
SimulationResult simulate(const ClosedLoopModel& model, std::span<const double> x0,
                          const SimulationOptions& options);

// The output grid: t_k = k h for k = 0.. while t_k <= duration, as the doubles nearest to the
// decimal products (so h = 0.1 gives 0.3, not 0.30000000000000004, and prints so), plus
// `duration` itself when it is not on the grid.
std::vector<double> output_grid(double duration, double output_interval);
double output_grid_time(long k, double output_interval);

// Applies one event to the state (the primary droop picks up the load instantly:
// P += dP, Q += dQ, Vn unchanged so V = Vn - KQ Q drops by KQ dQ) or to the model's references.
void apply_load_event(const ClosedLoopModel& model, const Event& event, std::span<double> x);

}  // namespace perron
