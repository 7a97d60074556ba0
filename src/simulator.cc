#include "perron/simulator.hpp"

#include <arkode/arkode_erkstep.h>
#include <fmt/format.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sys/mman.h>

#include <algorithm>
#include <cassert>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <map>
#include <memory>
#include <new>
#include <string>

#include "omp_region.hpp"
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
  detail::omp_region(parallel, 0, [&] {  // no team (and no futex per call) below 10^5
#ifdef _OPENMP
#pragma omp for schedule(static)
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
  });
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
  // Below ~1e-15 relative accuracy is under the rounding floor of the state (ARKODE would clamp
  // it and warn); a subnormal atol makes the error weights 1/(rtol |y| + atol) overflow.
  if (!std::isfinite(rtol) || rtol < kMinRelativeTolerance || rtol >= 1.0) {
    throw InputError(
        fmt::format("solver.rtol must be in [{}, 1), got {}", kMinRelativeTolerance, rtol));
  }
  if (!std::isfinite(atol) || atol < kMinAbsoluteTolerance) {
    throw InputError(
        fmt::format("solver.atol must be finite and >= {}, got {}", kMinAbsoluteTolerance, atol));
  }
  if (!erk_tables().contains(method)) {
    std::string names;
    for (const auto& [name, id] : erk_tables()) names += (names.empty() ? "" : ", ") + name;
    throw InputError("solver.method '" + printable(method) + "' is not one of: " + names);
  }
  if (max_steps <= 0)
    throw InputError("solver.max_steps must be > 0, got " + std::to_string(max_steps));
  if (controller && *controller != "pid" && *controller != "pi" && *controller != "i") {
    throw InputError("solver.controller '" + printable(*controller) +
                     "' is not one of: pid, pi, i");
  }
  if (error_bias &&
      (!std::isfinite(*error_bias) || *error_bias < 1.0 || *error_bias > kMaxErrorBias)) {
    throw InputError(fmt::format("solver.error_bias must be >= 1 and <= {}, got {}", kMaxErrorBias,
                                 *error_bias));
  }
}

void SimulationOptions::validate(NodeIndex num_agents) const {
  if (!std::isfinite(duration) || duration <= 0.0) {
    throw InputError("duration must be finite and > 0, got " + format_number(duration));
  }
  if (!std::isfinite(output_interval) || output_interval <= 0.0 || output_interval > duration) {
    throw InputError("output_interval must be in (0, duration], got " +
                     format_number(output_interval));
  }
  if (duration / output_interval > kMaxOutputSamples) {
    throw InputError(fmt::format("duration / output_interval = {} exceeds {} output samples",
                                 duration / output_interval, kMaxOutputSamples));
  }
  if (!std::isfinite(settling_tolerance) || settling_tolerance <= 0.0) {
    throw InputError("settling_tolerance must be finite and > 0, got " +
                     format_number(settling_tolerance));
  }
  if (!std::isfinite(divergence_limit) || divergence_limit <= 0.0) {
    throw InputError("divergence_limit must be finite and > 0, got " +
                     format_number(divergence_limit));
  }
  solver.validate();
  for (const Event& e : events) {
    if (!std::isfinite(e.time) || e.time < 0.0 || e.time > duration) {
      throw InputError("event time must be in [0, duration], got " + format_number(e.time));
    }
    if (e.agent < -1 || e.agent >= num_agents) throw InputError("event agent index out of range");
    if (e.kind == EventKind::kLoad && e.agent < 0) throw InputError("a load event needs an agent");
    if (!std::isfinite(e.dP) || !std::isfinite(e.dQ) || !std::isfinite(e.value)) {
      throw InputError("event values must be finite");
    }
    // A step larger than the divergence guard would end the run at the next sample: refuse it
    // up front instead.
    if (std::abs(e.dP) > divergence_limit || std::abs(e.dQ) > divergence_limit ||
        std::abs(e.value) > divergence_limit) {
      throw InputError(fmt::format(
          "event at t = {}: |dP|, |dQ| and |value| must not exceed the divergence limit {}", e.time,
          divergence_limit));
    }
  }
  for (NodeIndex r : record) {
    if (r < 0 || r >= num_agents) throw InputError("recorded agent index out of range");
  }
}

// t_k = k h, as the double nearest to the *decimal* product. h is taken in its shortest
// round-trip decimal form m 10^e (0.1 -> 1e-1), so t_3 for h = 0.1 is the double nearest to 0.3,
// the same double a user's "time = 0.3" parses to, and it prints as 0.3 (k * 0.1 in binary is
// 0.30000000000000004). Falls back to k * h when the decimal product does not fit 128 bits.
// 128-bit integers (a GCC/Clang extension) hold the exact decimal product k m.
__extension__ typedef unsigned __int128 uint128;

double output_grid_time(long k, double h) {
  char buf[64];
  const auto res = std::to_chars(buf, buf + sizeof buf, h, std::chars_format::scientific);
  const std::string_view text(buf, static_cast<std::size_t>(res.ptr - buf));
  const std::size_t e_pos = text.find('e');
  uint128 mantissa = 0;
  int digits_after_point = 0;
  bool after_point = false;
  for (std::size_t c = 0; c < e_pos; ++c) {
    if (text[c] == '.') {
      after_point = true;
      continue;
    }
    mantissa = mantissa * 10 + static_cast<unsigned>(text[c] - '0');
    if (after_point) ++digits_after_point;
  }
  int exponent = 0;
  std::from_chars(text.data() + e_pos + 1, text.data() + text.size(), exponent);
  exponent -= digits_after_point;
  const uint128 product = mantissa * static_cast<uint128>(k);
  if (k < 0 || (k != 0 && product / static_cast<uint128>(k) != mantissa)) {
    return static_cast<double>(k) * h;
  }
  char digits[64];
  int len = 0;
  uint128 v = product;
  do {
    digits[len++] = static_cast<char>('0' + static_cast<int>(v % 10));
    v /= 10;
  } while (v != 0);
  std::string decimal(digits, digits + len);
  std::reverse(decimal.begin(), decimal.end());
  decimal += "e" + std::to_string(exponent);
  double t = 0.0;
  std::from_chars(decimal.data(), decimal.data() + decimal.size(), t);
  return t;
}

std::vector<double> output_grid(double duration, double output_interval) {
  // k_max = floor(duration / h) up to rounding: a duration that is a whole number of intervals
  // in decimal (80 / 0.02) ends the grid exactly at duration.
  const auto samples = static_cast<long>(std::floor(duration / output_interval + 1e-9));
  std::vector<double> grid;
  grid.reserve(static_cast<std::size_t>(samples) + 2);
  for (long k = 0; k <= samples; ++k) {
    const double t = output_grid_time(k, output_interval);
    if (t > duration * (1.0 + 1e-12)) break;
    grid.push_back(std::min(t, duration));
  }
  if (duration - grid.back() > kEventMergeTolerance * output_interval)
    grid.push_back(duration);
  else
    grid.back() = duration;
  return grid;
}

namespace {

// One pass over the state: the objective measures, max |x|, finiteness and the first agent
// with SoC outside [0, 1] (-1 if none).
struct ObjectiveMeasures {
  double voltage_error, reactive_spread, soc_spread, active_spread;
};
struct StateScan {
  ObjectiveMeasures measures{};
  double max_abs = 0.0;
  bool finite = true;
  NodeIndex soc_excursion = -1;
};

StateScan scan_state(const ClosedLoopModel& model, std::span<const double> x,
                     std::span<const double> voltage_target) {
  const auto n = static_cast<std::size_t>(model.num_agents());
  const ConstStateView state(x, n);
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
    const AgentState s = state.agent(i);
    const double v = AbstractPlant::output_voltage(a.droop_q, s);
    v_err = std::max(v_err, std::abs(v - target[i]));
    const double kq = a.droop_q * s.q;
    const double kp = a.inv_capacity * s.p;
    kq_lo = std::min(kq_lo, kq), kq_hi = std::max(kq_hi, kq);
    e_lo = std::min(e_lo, s.e), e_hi = std::max(e_hi, s.e);
    kp_lo = std::min(kp_lo, kp), kp_hi = std::max(kp_hi, kp);
    max_abs = std::max({max_abs, std::abs(s.vn), std::abs(s.q), std::abs(s.e), std::abs(s.p)});
    finite = finite && std::isfinite(s.vn) && std::isfinite(s.q) && std::isfinite(s.e) &&
             std::isfinite(s.p);
    if (soc_excursion < 0 && (s.e < 0.0 || s.e > 1.0)) soc_excursion = static_cast<NodeIndex>(i);
  }
  return {{v_err, kq_hi - kq_lo, e_hi - e_lo, kp_hi - kp_lo}, max_abs, finite, soc_excursion};
}

// SUNDIALS reports errors and warnings through this handler instead of printing its own
// multi-line blocks on stderr: the first error becomes the run's failure reason (one line),
// warnings are counted.
struct SolverMessages {
  std::string error;
  long warnings = 0;
  std::string first_warning;
};

std::string one_line(const char* text) {
  std::string out;
  for (const char* c = text; c && *c; ++c) out += (*c == '\n' || *c == '\r') ? ' ' : *c;
  return printable(out);
}

void on_solver_message(int error_code, const char* module, const char* function, char* msg,
                       void* data) {
  auto* m = static_cast<SolverMessages*>(data);
  const std::string text = one_line(module) + " " + one_line(function) + ": " + one_line(msg);
  if (error_code == ARK_WARNING) {
    if (m->warnings++ == 0) m->first_warning = text;
  } else if (m->error.empty()) {
    m->error = text;
  }
}

}  // namespace

void apply_load_event(const ClosedLoopModel& model, const Event& event, std::span<double> x) {
  assert(event.kind == EventKind::kLoad && event.agent >= 0);
  const StateView state(x, static_cast<std::size_t>(model.num_agents()));
  const auto i = static_cast<std::size_t>(event.agent);
  AgentState s = state.agent(i);
  AbstractPlant::pick_up_load(s, event.dP, event.dQ);
  state.set_agent(i, s);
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
  {
    const ConstStateView initial(x0, nu);
    for (std::size_t i = 0; i < nu; ++i) {
      const AgentState s = initial.agent(i);
      for (double v : {s.vn, s.q, s.e, s.p}) {
        if (!std::isfinite(v) || std::abs(v) > options.divergence_limit) {
          throw InputError(fmt::format(
              "initial state of agent '{}' (Vn = {}, Q = {}, E = {}, P = {}) must be finite and "
              "within the divergence limit {}",
              printable(model.graph.id(static_cast<NodeIndex>(i))), s.vn, s.q, s.e, s.p,
              options.divergence_limit));
        }
      }
    }
  }

  SimulationResult result;
  if (!options.record_none) {
    result.recorded = options.record;
    if (result.recorded.empty()) {
      result.recorded.resize(nu);
      for (NodeIndex i = 0; i < n; ++i) result.recorded[static_cast<std::size_t>(i)] = i;
    }
  }
  // Output grid and events on one time line. An event within kEventMergeTolerance output
  // intervals of a grid time happens at that grid time (a user's "time = 0.3" with h = 0.1 is
  // such a case in binary), so that no integration segment is shorter than rounding.
  const std::vector<double> grid = output_grid(options.duration, options.output_interval);
  result.times.reserve(grid.size() + options.events.size());
  result.rows.reserve(grid.size() + options.events.size());
  const double merge = kEventMergeTolerance * options.output_interval;
  std::vector<Event> events = options.events;
  for (Event& e : events) {
    const auto k = static_cast<std::size_t>(
        std::lround(std::min(e.time / options.output_interval, static_cast<double>(grid.size()))));
    for (std::size_t c : {k == 0 ? 0 : k - 1, k, k + 1}) {
      if (c < grid.size() && std::abs(e.time - grid[c]) <= merge) e.time = grid[c];
    }
  }
  std::stable_sort(events.begin(), events.end(),
                   [](const Event& a, const Event& b) { return a.time < b.time; });

  std::vector<double> references = model_references(model);
  std::vector<double> target = voltage_equilibrium(model, references);
  std::vector<double> x(x0.begin(), x0.end());
  const StateView state(x, nu);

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

  // Samples the state at t (after any event at t); `scan` is scan_state(model, x, target).
  auto record = [&](double t, const StateScan& scan) {
    const ObjectiveMeasures& m = scan.measures;
    track_v.sample(t, m.voltage_error, last_event_time);
    track_q.sample(t, m.reactive_spread, last_event_time);
    track_e.sample(t, m.soc_spread, last_event_time);
    track_p.sample(t, m.active_spread, last_event_time);
    if (!result.soc_out_of_range && scan.soc_excursion >= 0) {
      result.soc_out_of_range = SocExcursion{
          scan.soc_excursion, t, state.e()[static_cast<std::size_t>(scan.soc_excursion)]};
    }
    std::vector<double> row;
    if (!result.recorded.empty()) {
      row.reserve(5 * result.recorded.size());
      for (NodeIndex i : result.recorded) {
        const auto iu = static_cast<std::size_t>(i);
        row.push_back(AbstractPlant::output_voltage(model.agents[iu].droop_q, state.agent(iu)));
      }
      for (auto block : {state.q(), state.vn(), state.e(), state.p()}) {
        for (NodeIndex i : result.recorded) row.push_back(block[static_cast<std::size_t>(i)]);
      }
    }
    result.times.push_back(t);
    result.rows.push_back(std::move(row));
    if (options.on_sample) options.on_sample(t);
  };

  auto finish = [&](const std::vector<double>& final_target) {
    result.end_time = result.times.empty() ? 0.0 : result.times.back();
    result.completed = result.failure.empty();
    // Final values are the state where the run ended (non-finite entries, possible only after a
    // solver failure, are written as null by the reports). Measures are those of the last sample.
    result.voltage_target = final_target;
    for (auto* o : {&result.voltage, &result.reactive, &result.soc, &result.active})
      o->final_values.resize(nu);
    for (std::size_t i = 0; i < nu; ++i) {
      const AgentState s = state.agent(i);
      result.voltage.final_values[i] = AbstractPlant::output_voltage(model.agents[i].droop_q, s);
      result.reactive.final_values[i] = s.q;
      result.soc.final_values[i] = s.e;
      result.active.final_values[i] = s.p;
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
    // Only ever called as `return finish(...)`: the result leaves by move, not as a copy of
    // every sample's row.
    return std::move(result);
  };

  // SUNDIALS objects. The N_Vector wraps x's storage, so events edit x in place.
  SUNContext raw_ctx = nullptr;
  if (SUNContext_Create(nullptr, &raw_ctx) != 0) {
    result.failure = "SUNDIALS: SUNContext_Create failed";
    return finish(target);
  }
  std::unique_ptr<std::remove_pointer_t<SUNContext>, SunContextDeleter> sun_ctx(raw_ctx);
  std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter> y(
      N_VMake_Serial(static_cast<sunindextype>(x.size()), x.data(), raw_ctx));
  if (!y) {
    result.failure = "SUNDIALS: N_VMake_Serial failed";
    return finish(target);
  }
  // Fused vector operations: a stage's y + h sum_j a_ij k_j is one pass over memory instead of
  // one scale plus one axpy per term (at 10^6 agents the vector algebra is memory bound).
  N_VEnableFusedOps_Serial(y.get(), SUNTRUE);
  y->ops->nvlinearcombination = linear_combination;  // cloned into every ERKStep vector
  RhsContext rhs_ctx{&model, &references, HugeBuffer(rhs_workspace_size(model))};

  apply_events_until(0.0);
  record(0.0, scan_state(model, x, target));
  std::unique_ptr<void, ErkDeleter> mem(ERKStepCreate(arkode_rhs, 0.0, y.get(), raw_ctx));
  if (!mem) {
    result.failure = "ARKODE: ERKStepCreate failed";
    return finish(target);
  }
  SolverMessages messages;
  // Every setter's flag is checked: a failure is the run's failure, never ignored.
  auto setup = [&](const char* what, int flag) {
    if (flag != ARK_SUCCESS && result.failure.empty()) {
      result.failure = fmt::format("ARKODE {} failed with flag {}{}", what, flag,
                                   messages.error.empty() ? "" : ": " + messages.error);
    }
  };
  setup("ERKStepSetErrHandlerFn", ERKStepSetErrHandlerFn(mem.get(), on_solver_message, &messages));
  setup("ERKStepSStolerances",
        ERKStepSStolerances(mem.get(), options.solver.rtol, options.solver.atol));
  setup("ERKStepSetTableNum",
        ERKStepSetTableNum(mem.get(), erk_tables().at(options.solver.method)));
  setup("ERKStepSetUserData", ERKStepSetUserData(mem.get(), &rhs_ctx));
  setup("ERKStepSetMaxNumSteps", ERKStepSetMaxNumSteps(mem.get(), options.solver.max_steps));
  if (const auto& c = options.solver.controller) {
    // ARKODE's adaptivity methods: 0 PID, 1 PI, 2 I, with their default parameters.
    setup("ERKStepSetAdaptivityMethod", ERKStepSetAdaptivityMethod(mem.get(),
                                                                   *c == "pid"  ? 0
                                                                   : *c == "pi" ? 1
                                                                                : 2,
                                                                   1, 0, nullptr));
  }
  if (options.solver.error_bias)
    setup("ERKStepSetErrorBias", ERKStepSetErrorBias(mem.get(), *options.solver.error_bias));

  // ERKStepReInit resets the solver's counters: totals are kept across segments here.
  long steps_before = 0, evaluations_before = 0;
  auto counters = [&](long& steps, long& evaluations) {
    long s = 0, f = 0;
    ERKStepGetNumSteps(mem.get(), &s);
    ERKStepGetNumRhsEvals(mem.get(), &f);
    steps = steps_before + s;
    evaluations = evaluations_before + f;
  };
  double t = 0.0;
  auto segment_end = [&]() {
    return next_event < events.size() ? std::min(events[next_event].time, options.duration)
                                      : options.duration;
  };
  // Integrates from t to t_to (> t + merge); false on failure (result.failure set).
  auto evolve = [&](double t_to) {
    double tret = t;
    const int flag = ERKStepEvolve(mem.get(), t_to, y.get(), &tret, ARK_NORMAL);
    if (flag < 0) {
      result.failure = fmt::format("ARKODE ERKStepEvolve failed with flag {} at t = {}{}", flag,
                                   tret, messages.error.empty() ? "" : ": " + messages.error);
      return false;
    }
    t = t_to;
    return true;
  };
  if (result.failure.empty())
    setup("ERKStepSetStopTime", ERKStepSetStopTime(mem.get(), segment_end()));
  bool ok = result.failure.empty();
  for (std::size_t k = 1; ok && k < grid.size(); ++k) {
    const double t_out = grid[k];
    // Cross every event before (or at) t_out: integrate to it, apply, restart the integrator.
    while (ok && next_event < events.size() && events[next_event].time <= t_out) {
      const double te = events[next_event].time;
      if (te - t > merge) ok = evolve(te);
      if (!ok) break;
      apply_events_until(te);
      long s = 0, f = 0;
      counters(s, f);
      steps_before = s;
      evaluations_before = f;
      setup("ERKStepReInit", ERKStepReInit(mem.get(), arkode_rhs, t, y.get()));
      setup("ERKStepSetStopTime", ERKStepSetStopTime(mem.get(), segment_end()));
      ok = result.failure.empty();
    }
    if (!ok) break;
    if (t_out - t > merge) {
      if (!evolve(t_out)) break;
    } else {
      t = t_out;  // an event within rounding of the sample: the sample is taken after it
    }
    const StateScan scan = scan_state(model, x, target);
    if (!scan.finite || scan.max_abs > options.divergence_limit) {
      result.diverged = true;
      result.failure = "state diverged (max |x| = " + format_number(scan.max_abs) + " > " +
                       format_number(options.divergence_limit) + ") at t = " + format_number(t);
      break;
    }
    record(t, scan);
  }
  counters(result.steps, result.rhs_evaluations);
  result.solver_warnings = messages.warnings;
  result.first_solver_warning = messages.first_warning;
  return finish(target);
}

}  // namespace perron
