#include "perron/simulator.hpp"

#include <arkode/arkode_erkstep.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sys/mman.h>

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdlib>
#include <map>
#include <memory>
#include <new>
#include <string>

#include "perron/error.hpp"

namespace perron {

namespace {

const std::map<std::string, ARKODE_ERKTableID>& erk_tables() {
  static const std::map<std::string, ARKODE_ERKTableID> tables = {
      {"heun-euler-2-1-2", ARKODE_HEUN_EULER_2_1_2},
      {"bogacki-shampine-4-2-3", ARKODE_BOGACKI_SHAMPINE_4_2_3},
      {"zonneveld-5-3-4", ARKODE_ZONNEVELD_5_3_4},
      {"cash-karp-6-4-5", ARKODE_CASH_KARP_6_4_5},
      {"fehlberg-6-4-5", ARKODE_FEHLBERG_6_4_5},
      {"dormand-prince-7-4-5", ARKODE_DORMAND_PRINCE_7_4_5},
      {"verner-8-5-6", ARKODE_VERNER_8_5_6},
      {"fehlberg-13-7-8", ARKODE_FEHLBERG_13_7_8},
  };
  return tables;
}

std::string num(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", x);
  return buf;
}

// A buffer of doubles on 2 MB boundaries, advised to use transparent huge pages when large:
// the structured RHS gathers one 32-byte message per link from it at random, and with 4 KB
// pages most of those gathers would also miss the TLB at 10^6 agents.
struct HugeBuffer {
  double* data = nullptr;
  std::size_t size = 0;
  explicit HugeBuffer(std::size_t n) : size(n) {
    constexpr std::size_t kHuge = std::size_t{2} << 20;
    const std::size_t bytes = (n * sizeof(double) + kHuge - 1) / kHuge * kHuge;
    data = static_cast<double*>(std::aligned_alloc(kHuge, bytes));
    if (data == nullptr) throw std::bad_alloc();
#ifdef MADV_HUGEPAGE
    if (bytes >= 4 * kHuge) madvise(data, bytes, MADV_HUGEPAGE);  // advisory; failure is harmless
#endif
  }
  ~HugeBuffer() { std::free(data); }
  HugeBuffer(const HugeBuffer&) = delete;
  HugeBuffer& operator=(const HugeBuffer&) = delete;
  std::span<double> span() { return {data, size}; }
};

// Everything the ARKODE right-hand-side callback needs.
struct RhsContext {
  const ClosedLoopModel* model;
  const std::vector<double>* references;
  HugeBuffer workspace;
};

int arkode_rhs(sunrealtype /*t*/, N_Vector y, N_Vector ydot, void* user_data) {
  auto* ctx = static_cast<RhsContext*>(user_data);
  const auto size = static_cast<std::size_t>(N_VGetLength_Serial(y));
  closed_loop_rhs(*ctx->model, *ctx->references,
                  std::span<const double>(N_VGetArrayPointer(y), size),
                  std::span<double>(N_VGetArrayPointer(ydot), size), ctx->workspace.span());
  return 0;
}

// z = sum_i c_i X_i, one pass over memory. The serial N_Vector's own "fused" operation makes
// one pass per term (z is read and written nvec times); at 10^6 agents ERKStep's stage and
// solution combinations then dominate the run. Here each block of z is accumulated in a local
// buffer (in the same order, c_0 X_0 + c_1 X_1 + ..., so the values are those of SUNDIALS'
// loop) and written once; blocks are independent, so the result does not depend on the
// number of OpenMP threads. All X_i are read before z's block is written (z may alias any).
int linear_combination(int nvec, sunrealtype* c, N_Vector* X, N_Vector z) {
  const auto n = static_cast<std::ptrdiff_t>(N_VGetLength_Serial(z));
  double* zd = N_VGetArrayPointer(z);
  constexpr std::ptrdiff_t kBlock = 512;
  const std::ptrdiff_t blocks = (n + kBlock - 1) / kBlock;
  constexpr int kMaxVec = 32;
  if (nvec < 1) return -1;
  if (nvec > kMaxVec) {
    // Not used by the explicit tables (at most 14 terms); the reference loop.
    std::vector<double> tmp(static_cast<std::size_t>(n));
    const double* x0 = N_VGetArrayPointer(X[0]);
    for (std::ptrdiff_t j = 0; j < n; ++j) tmp[static_cast<std::size_t>(j)] = c[0] * x0[j];
    for (int i = 1; i < nvec; ++i) {
      const double* xi = N_VGetArrayPointer(X[i]);
      for (std::ptrdiff_t j = 0; j < n; ++j) tmp[static_cast<std::size_t>(j)] += c[i] * xi[j];
    }
    std::copy(tmp.begin(), tmp.end(), zd);
    return 0;
  }
  const double* xs[kMaxVec];
  for (int i = 0; i < nvec; ++i) xs[i] = N_VGetArrayPointer(X[i]);
  [[maybe_unused]] const bool parallel = n >= 100000;
#ifdef _OPENMP
#pragma omp parallel for schedule(static) if (parallel)
#endif
  for (std::ptrdiff_t b = 0; b < blocks; ++b) {
    const std::ptrdiff_t lo = b * kBlock;
    const std::ptrdiff_t len = std::min(kBlock, n - lo);
    double acc[kBlock];
    const double* x0 = xs[0] + lo;
    const double c0 = c[0];
    for (std::ptrdiff_t j = 0; j < len; ++j) acc[j] = c0 * x0[j];
    for (int i = 1; i < nvec; ++i) {
      const double* xi = xs[i] + lo;
      const double ci = c[i];
      for (std::ptrdiff_t j = 0; j < len; ++j) acc[j] += ci * xi[j];
    }
    std::copy(acc, acc + len, zd + lo);
  }
  return 0;
}

// RAII owners for the SUNDIALS objects.
struct SunContextDeleter {
  void operator()(SUNContext ctx) const { SUNContext_Free(&ctx); }
};
struct NVectorDeleter {
  void operator()(N_Vector v) const { N_VDestroy(v); }
};
struct ErkDeleter {
  void operator()(void* mem) const { ERKStepFree(&mem); }
};

// Online tracking of one objective: the measure at each sample and the start of the final run
// of samples (after the last event) that stay within tolerance.
struct SettlingTracker {
  double tolerance;
  std::optional<double> compliant_since;
  double last = 0.0;
  void sample(double t, double measure, double last_event_time) {
    last = measure;
    if (measure > tolerance || !std::isfinite(measure)) {
      compliant_since.reset();
    } else if (!compliant_since && t >= last_event_time) {
      compliant_since = t;
    }
  }
  // A sample at an event time is taken after the event, so an event that perturbs nothing
  // keeps the run; an event that does perturb resets it through the next violation.
  void event(double t) {
    if (compliant_since && *compliant_since < t) compliant_since = t;
  }
  std::optional<double> settling_time() const {
    return last <= tolerance ? compliant_since : std::nullopt;
  }
};

}  // namespace

void SolverOptions::validate() const {
  if (!std::isfinite(rtol) || rtol <= 0.0 || rtol >= 1.0) {
    throw InputError("solver.rtol must be in (0, 1), got " + num(rtol));
  }
  if (!std::isfinite(atol) || atol <= 0.0) {
    throw InputError("solver.atol must be finite and > 0, got " + num(atol));
  }
  if (!erk_tables().contains(method)) {
    std::string names;
    for (const auto& [name, id] : erk_tables()) names += (names.empty() ? "" : ", ") + name;
    throw InputError("solver.method '" + method + "' is not one of: " + names);
  }
  if (max_steps <= 0)
    throw InputError("solver.max_steps must be > 0, got " + std::to_string(max_steps));
  if (controller && *controller != "pid" && *controller != "pi" && *controller != "i") {
    throw InputError("solver.controller '" + *controller + "' is not one of: pid, pi, i");
  }
  if (error_bias && (!std::isfinite(*error_bias) || *error_bias < 1.0)) {
    throw InputError("solver.error_bias must be >= 1, got " + num(*error_bias));
  }
}

void SimulationOptions::validate(NodeIndex num_agents) const {
  if (!std::isfinite(duration) || duration <= 0.0) {
    throw InputError("duration must be finite and > 0, got " + num(duration));
  }
  if (!std::isfinite(output_interval) || output_interval <= 0.0 || output_interval > duration) {
    throw InputError("output_interval must be in (0, duration], got " + num(output_interval));
  }
  if (duration / output_interval > 1e8) {
    throw InputError("duration / output_interval exceeds 1e8 samples");
  }
  if (!std::isfinite(settling_tolerance) || settling_tolerance <= 0.0) {
    throw InputError("settling_tolerance must be finite and > 0, got " + num(settling_tolerance));
  }
  solver.validate();
  for (const Event& e : events) {
    if (!std::isfinite(e.time) || e.time < 0.0 || e.time > duration) {
      throw InputError("event time must be in [0, duration], got " + num(e.time));
    }
    if (e.agent < -1 || e.agent >= num_agents) throw InputError("event agent index out of range");
    if (e.kind == EventKind::kLoad && e.agent < 0) throw InputError("a load event needs an agent");
    if (!std::isfinite(e.dP) || !std::isfinite(e.dQ) || !std::isfinite(e.value)) {
      throw InputError("event values must be finite");
    }
  }
  for (NodeIndex r : record) {
    if (r < 0 || r >= num_agents) throw InputError("recorded agent index out of range");
  }
}

namespace {

// One pass over the state: the objective measures, max |x|, finiteness and the first agent
// with SoC outside [0, 1] (-1 if none).
struct StateScan {
  ObjectiveMeasures measures{};
  double max_abs = 0.0;
  bool finite = true;
  NodeIndex soc_excursion = -1;
};

StateScan scan_state(const ClosedLoopModel& model, std::span<const double> x,
                     std::span<const double> voltage_target) {
  const auto n = static_cast<std::size_t>(model.num_agents());
  const double* vn = x.data();
  const double* xq = x.data() + n;
  const double* xe = x.data() + 2 * n;
  const double* xp = x.data() + 3 * n;
  const AgentParameters* agents = model.agents.data();
  const double* target = voltage_target.data();
  double v_err = 0.0;
  double kq_lo = INFINITY, kq_hi = -INFINITY, e_lo = INFINITY, e_hi = -INFINITY;
  double kp_lo = INFINITY, kp_hi = -INFINITY;
  double max_abs = 0.0;
  bool finite = true;
  NodeIndex soc_excursion = -1;
  for (std::size_t i = 0; i < n; ++i) {
    const auto& a = agents[i];
    const double q = xq[i], e = xe[i], p = xp[i];
    const double v = vn[i] - a.droop_q * q;
    v_err = std::max(v_err, std::abs(v - target[i]));
    const double kq = a.droop_q * q;
    const double kp = a.inv_capacity * p;
    kq_lo = std::min(kq_lo, kq), kq_hi = std::max(kq_hi, kq);
    e_lo = std::min(e_lo, e), e_hi = std::max(e_hi, e);
    kp_lo = std::min(kp_lo, kp), kp_hi = std::max(kp_hi, kp);
    max_abs = std::max({max_abs, std::abs(vn[i]), std::abs(q), std::abs(e), std::abs(p)});
    finite =
        finite && std::isfinite(vn[i]) && std::isfinite(q) && std::isfinite(e) && std::isfinite(p);
    if (soc_excursion < 0 && (e < 0.0 || e > 1.0)) soc_excursion = static_cast<NodeIndex>(i);
  }
  return {{v_err, kq_hi - kq_lo, e_hi - e_lo, kp_hi - kp_lo}, max_abs, finite, soc_excursion};
}

}  // namespace

ObjectiveMeasures measure_objectives(const ClosedLoopModel& model, std::span<const double> x,
                                     std::span<const double> voltage_target) {
  return scan_state(model, x, voltage_target).measures;
}

void apply_load_event(const ClosedLoopModel& model, const Event& event, std::span<double> x) {
  assert(event.kind == EventKind::kLoad && event.agent >= 0);
  const auto n = static_cast<std::size_t>(model.num_agents());
  const auto i = static_cast<std::size_t>(event.agent);
  // Primary droop picks up the load at once; Vn (the secondary set point) is continuous.
  x[n + i] += event.dQ;
  x[3 * n + i] += event.dP;
}

SimulationResult simulate(const ClosedLoopModel& model, std::span<const double> x0,
                          const SimulationOptions& options) {
  const NodeIndex n = model.num_agents();
  const auto nu = static_cast<std::size_t>(n);
  options.validate(n);
  if (x0.size() != model.state_size()) {
    throw InputError("initial state has size " + std::to_string(x0.size()) + ", expected " +
                     std::to_string(model.state_size()));
  }
  for (double v : x0) {
    if (!std::isfinite(v)) throw InputError("initial state must be finite");
  }

  SimulationResult result;
  if (!options.record_none) {
    result.recorded = options.record;
    if (result.recorded.empty()) {
      result.recorded.resize(nu);
      for (NodeIndex i = 0; i < n; ++i) result.recorded[static_cast<std::size_t>(i)] = i;
    }
  }
  std::vector<Event> events = options.events;
  std::stable_sort(events.begin(), events.end(),
                   [](const Event& a, const Event& b) { return a.time < b.time; });

  std::vector<double> references = model_references(model);
  std::vector<double> target = voltage_equilibrium(model, references);
  std::vector<double> x(x0.begin(), x0.end());

  const SettlingTracker fresh{options.settling_tolerance, std::nullopt, 0.0};
  SettlingTracker track_v = fresh, track_q = fresh, track_e = fresh, track_p = fresh;
  const double last_event_time = events.empty() ? 0.0 : events.back().time;

  std::size_t next_event = 0;
  // Applies every event at time <= t that has not been applied yet.
  auto apply_events_until = [&](double t) {
    bool references_changed = false;
    bool any = false;
    while (next_event < events.size() && events[next_event].time <= t) {
      const Event& e = events[next_event++];
      any = true;
      if (e.kind == EventKind::kLoad) {
        apply_load_event(model, e, x);
      } else {
        for (NodeIndex i = 0; i < n; ++i) {
          const auto iu = static_cast<std::size_t>(i);
          if (e.agent == i || (e.agent < 0 && model.agents[iu].pinning_gain > 0.0)) {
            references[iu] = e.value;
          }
        }
        references_changed = true;
      }
    }
    if (references_changed) target = voltage_equilibrium(model, references);
    if (any) {
      for (auto* tr : {&track_v, &track_q, &track_e, &track_p}) tr->event(t);
    }
    return any;
  };

  // Samples the state at t; `scan` is scan_state(model, x, target) at this state.
  auto record = [&](double t, const StateScan& scan) {
    const ObjectiveMeasures& m = scan.measures;
    track_v.sample(t, m.voltage_error, last_event_time);
    track_q.sample(t, m.reactive_spread, last_event_time);
    track_e.sample(t, m.soc_spread, last_event_time);
    track_p.sample(t, m.active_spread, last_event_time);
    if (!result.soc_out_of_range && scan.soc_excursion >= 0) {
      result.soc_out_of_range = SocExcursion{
          scan.soc_excursion, t, x[2 * nu + static_cast<std::size_t>(scan.soc_excursion)]};
    }
    std::vector<double> row;
    if (!result.recorded.empty()) {
      row.reserve(5 * result.recorded.size());
      for (NodeIndex i : result.recorded)
        row.push_back(x[static_cast<std::size_t>(i)] -
                      model.agents[static_cast<std::size_t>(i)].droop_q *
                          x[nu + static_cast<std::size_t>(i)]);
      for (NodeIndex i : result.recorded) row.push_back(x[nu + static_cast<std::size_t>(i)]);
      for (NodeIndex i : result.recorded) row.push_back(x[static_cast<std::size_t>(i)]);
      for (NodeIndex i : result.recorded) row.push_back(x[2 * nu + static_cast<std::size_t>(i)]);
      for (NodeIndex i : result.recorded) row.push_back(x[3 * nu + static_cast<std::size_t>(i)]);
    }
    result.times.push_back(t);
    result.rows.push_back(std::move(row));
    if (options.on_sample) options.on_sample(t);
  };

  // SUNDIALS objects. The N_Vector wraps x's storage, so events edit x in place.
  SUNContext raw_ctx = nullptr;
  if (SUNContext_Create(nullptr, &raw_ctx) != 0) {
    result.failure = "SUNContext_Create failed";
    return result;
  }
  std::unique_ptr<std::remove_pointer_t<SUNContext>, SunContextDeleter> sun_ctx(raw_ctx);
  std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter> y(
      N_VMake_Serial(static_cast<sunindextype>(x.size()), x.data(), raw_ctx));
  if (!y) {
    result.failure = "N_VMake_Serial failed";
    return result;
  }
  // Fused vector operations: a stage's y + h sum_j a_ij k_j is one pass over memory instead of
  // one scale plus one axpy per term (at 10^6 agents the vector algebra is memory bound).
  N_VEnableFusedOps_Serial(y.get(), SUNTRUE);
  y->ops->nvlinearcombination = linear_combination;  // cloned into every ERKStep vector
  RhsContext rhs_ctx{&model, &references, HugeBuffer(rhs_workspace_size(model))};

  apply_events_until(0.0);
  record(0.0, scan_state(model, x, target));
  std::unique_ptr<void, ErkDeleter> mem(ERKStepCreate(arkode_rhs, 0.0, y.get(), raw_ctx));
  ERKStepSStolerances(mem.get(), options.solver.rtol, options.solver.atol);
  ERKStepSetTableNum(mem.get(), erk_tables().at(options.solver.method));
  ERKStepSetUserData(mem.get(), &rhs_ctx);
  ERKStepSetMaxNumSteps(mem.get(), options.solver.max_steps);
  if (const auto& c = options.solver.controller) {
    // ARKODE's adaptivity methods: 0 PID, 1 PI, 2 I, with their default parameters.
    ERKStepSetAdaptivityMethod(mem.get(), *c == "pid" ? 0 : *c == "pi" ? 1 : 2, 1, 0, nullptr);
  }
  if (options.solver.error_bias) ERKStepSetErrorBias(mem.get(), *options.solver.error_bias);

  const auto samples =
      static_cast<long>(std::floor(options.duration / options.output_interval + 1e-9));
  double t = 0.0;
  auto segment_end = [&]() {
    return next_event < events.size() ? std::min(events[next_event].time, options.duration)
                                      : options.duration;
  };
  ERKStepSetStopTime(mem.get(), segment_end());
  bool ok = true;
  for (long k = 1; ok && k <= samples + 1; ++k) {
    double t_out = static_cast<double>(k) * options.output_interval;
    if (k == samples + 1) {
      if (options.duration - static_cast<double>(samples) * options.output_interval <=
          1e-9 * options.duration) {
        break;  // the grid already ends at duration
      }
      t_out = options.duration;
    }
    t_out = std::min(t_out, options.duration);
    // Cross every event before (or at) t_out: integrate to it, apply, restart the integrator.
    while (ok && next_event < events.size() && events[next_event].time <= t_out + 1e-12 * t_out) {
      const double te = events[next_event].time;
      if (te > t) {
        double tret = t;
        const int flag = ERKStepEvolve(mem.get(), te, y.get(), &tret, ARK_NORMAL);
        if (flag < 0) {
          result.failure = "ARKODE ERKStepEvolve failed with flag " + std::to_string(flag) +
                           " at t = " + num(tret);
          ok = false;
          break;
        }
        t = te;
      }
      apply_events_until(te);
      ERKStepReInit(mem.get(), arkode_rhs, t, y.get());
      ERKStepSetStopTime(mem.get(), segment_end());
    }
    if (!ok) break;
    if (t_out > t) {
      double tret = t;
      const int flag = ERKStepEvolve(mem.get(), t_out, y.get(), &tret, ARK_NORMAL);
      if (flag < 0) {
        result.failure = "ARKODE ERKStepEvolve failed with flag " + std::to_string(flag) +
                         " at t = " + num(tret);
        break;
      }
      t = t_out;
    }
    const StateScan scan = scan_state(model, x, target);
    if (!scan.finite || scan.max_abs > options.divergence_limit) {
      result.diverged = true;
      result.failure = "state diverged (max |x| = " + num(scan.max_abs) + " > " +
                       num(options.divergence_limit) + ") at t = " + num(t);
      break;
    }
    record(t, scan);
  }
  long steps = 0, nfe = 0;
  ERKStepGetNumSteps(mem.get(), &steps);
  ERKStepGetNumRhsEvals(mem.get(), &nfe);
  result.steps = steps;
  result.rhs_evaluations = nfe;
  result.end_time = result.times.empty() ? 0.0 : result.times.back();
  result.completed = result.failure.empty();

  // Final values are the state where the run ended (non-finite entries, possible only after a
  // solver failure, are written as null by the reports). Measures are those of the last sample.
  result.voltage_target = target;
  for (auto* o : {&result.voltage, &result.reactive, &result.soc, &result.active})
    o->final_values.resize(nu);
  for (std::size_t i = 0; i < nu; ++i) {
    result.voltage.final_values[i] = x[i] - model.agents[i].droop_q * x[nu + i];
    result.reactive.final_values[i] = x[nu + i];
    result.soc.final_values[i] = x[2 * nu + i];
    result.active.final_values[i] = x[3 * nu + i];
  }
  result.voltage.final_error = track_v.last;
  result.reactive.final_error = track_q.last;
  result.soc.final_error = track_e.last;
  result.active.final_error = track_p.last;
  result.voltage.settling_time = track_v.settling_time();
  result.reactive.settling_time = track_q.settling_time();
  result.soc.settling_time = track_e.settling_time();
  result.active.settling_time = track_p.settling_time();
  if (!result.completed) {
    for (auto* o : {&result.voltage, &result.reactive, &result.soc, &result.active})
      o->settling_time.reset();
  }
  return result;
}

}  // namespace perron
