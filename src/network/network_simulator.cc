// IDA + KLU integration of the network plant (simulator.hpp in this folder).
#include <fmt/core.h>
#include <ida/ida.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_klu.h>
#include <sunmatrix/sunmatrix_sparse.h>

#include <algorithm>
#include <cmath>
#include <memory>

#include "perron/error.hpp"
#include "perron/network/simulator.hpp"

namespace perron::network {

namespace {

struct SunContextDeleter {
  void operator()(SUNContext ctx) const { SUNContext_Free(&ctx); }
};
struct NVectorDeleter {
  void operator()(N_Vector v) const { N_VDestroy(v); }
};
struct IdaDeleter {
  void operator()(void* mem) const { IDAFree(&mem); }
};
struct MatrixDeleter {
  void operator()(SUNMatrix m) const { SUNMatDestroy(m); }
};
struct SolverDeleter {
  void operator()(SUNLinearSolver s) const { SUNLinSolFree(s); }
};

struct Messages {
  std::string error;
  long warnings = 0;
  std::string first_warning;
};

std::string one_line(const char* text) {
  std::string out;
  for (const char* c = text; c && *c; ++c) out += (*c == '\n' || *c == '\r') ? ' ' : *c;
  return printable(out);
}

void on_message(int code, const char* module, const char* function, char* msg, void* data) {
  auto* m = static_cast<Messages*>(data);
  const std::string text = one_line(module) + " " + one_line(function) + ": " + one_line(msg);
  if (code < 0) {
    if (m->error.empty()) m->error = text;
  } else {
    if (m->warnings++ == 0) m->first_warning = text;
  }
}

struct Problem {
  const NetworkPlantEquations* eqs;
  long jacobians = 0;
};

int ida_residual(sunrealtype, N_Vector yy, N_Vector yp, N_Vector rr, void* data) {
  const auto* p = static_cast<Problem*>(data);
  p->eqs->residual(N_VGetArrayPointer(yy), N_VGetArrayPointer(yp), N_VGetArrayPointer(rr));
  const double* r = N_VGetArrayPointer(rr);
  for (sunindextype k = 0; k < N_VGetLength(rr); ++k)
    if (!std::isfinite(r[k])) return 1;  // recoverable: IDA retries with a smaller step
  return 0;
}

int ida_jacobian(sunrealtype, sunrealtype cj, N_Vector yy, N_Vector, N_Vector, SUNMatrix J,
                 void* data, N_Vector, N_Vector, N_Vector) {
  auto* p = static_cast<Problem*>(data);
  ++p->jacobians;
  const auto& rows = p->eqs->row_offsets();
  const auto& cols = p->eqs->columns();
  sunindextype* ptr = SUNSparseMatrix_IndexPointers(J);
  sunindextype* idx = SUNSparseMatrix_IndexValues(J);
  // IDA zeroes the matrix (pattern included) before each call: write the pattern each time.
  for (std::size_t r = 0; r < rows.size(); ++r) ptr[r] = static_cast<sunindextype>(rows[r]);
  for (std::size_t k = 0; k < cols.size(); ++k) idx[k] = static_cast<sunindextype>(cols[k]);
  p->eqs->jacobian_values(N_VGetArrayPointer(yy), cj, SUNSparseMatrix_Data(J));
  const double* v = SUNSparseMatrix_Data(J);
  for (std::size_t k = 0; k < cols.size(); ++k)
    if (!std::isfinite(v[k])) return 1;
  return 0;
}

// Online tracking of one objective (the abstract simulator's rule, simulator.cc): the start of
// the final run of samples after the last event that stay within tolerance.
struct Settling {
  double tolerance;
  std::optional<double> since;
  double last = 0.0;
  void sample(double t, double measure, double last_event) {
    last = measure;
    if (measure > tolerance || !std::isfinite(measure)) {
      since.reset();
    } else if (!since && t >= last_event) {
      since = t;
    }
  }
  void event(double t) {
    if (since && *since < t) since = t;
  }
  std::optional<double> settling_time() const { return last <= tolerance ? since : std::nullopt; }
};

}  // namespace

NetworkSimulationResult simulate_network(NetworkPlantEquations eqs, std::span<const double> y0,
                                         const NetworkSimulationOptions& options) {
  const ClosedLoopModel& model = eqs.model();
  const Network& net = eqs.network();
  const SimulationOptions& opt = options.simulation;
  const int n = eqs.num_agents();
  const auto nu = static_cast<std::size_t>(n);
  options.validate(n);
  const int size = eqs.size();
  if (static_cast<int>(y0.size()) != size) {
    throw InputError(fmt::format("initial state has size {}, expected {}", y0.size(), size));
  }
  for (const double v : y0)
    if (!std::isfinite(v)) throw InputError("initial state of the network plant is not finite");

  NetworkSimulationResult out;
  SimulationResult& result = out.base;
  if (!opt.record_none) {
    result.recorded = opt.record;
    if (result.recorded.empty())
      for (NodeIndex i = 0; i < n; ++i) result.recorded.push_back(i);
  }
  const std::vector<double> grid = output_grid(opt.duration, opt.output_interval);
  const double merge = kEventMergeTolerance * opt.output_interval;
  std::vector<Event> events = opt.events;
  for (Event& e : events) {
    for (const double g : grid)
      if (std::abs(e.time - g) <= merge) e.time = g;
  }
  std::stable_sort(events.begin(), events.end(),
                   [](const Event& a, const Event& b) { return a.time < b.time; });
  const double last_event_time = events.empty() ? 0.0 : events.back().time;
  std::vector<double> target = voltage_equilibrium(model, eqs.references());

  const double s_base = net.base_mva() * 1e6;
  const double f0 = net.frequency_hz();
  const Settling fresh{opt.settling_tolerance, std::nullopt, 0.0};
  Settling track_v = fresh, track_q = fresh, track_e = fresh, track_p = fresh, track_f = fresh;
  out.frequency.max_deviation_hz.assign(nu, 0.0);

  std::vector<double> y(y0.begin(), y0.end()), yp(static_cast<std::size_t>(size), 0.0);
  std::size_t next_event = 0;
  // Applies every event at time <= t not yet applied; true if any.
  const auto apply_events_until = [&](double t) {
    bool any = false, refs = false;
    while (next_event < events.size() && events[next_event].time <= t) {
      const Event& e = events[next_event++];
      any = true;
      if (e.kind == EventKind::kLoad) {
        eqs.add_load(static_cast<int>(e.agent), e.dP, e.dQ);
      } else {
        for (int i = 0; i < n; ++i) {
          if (e.agent == i || (e.agent < 0 && model.agents[i].pinning_gain > 0.0))
            eqs.set_reference(i, e.value);
        }
        refs = true;
      }
    }
    if (refs) target = voltage_equilibrium(model, eqs.references());
    if (any)
      for (auto* tr : {&track_v, &track_q, &track_e, &track_p, &track_f}) tr->event(t);
    return any;
  };

  const auto record = [&](double t) {
    const NetworkSample s = eqs.sample(y.data());
    double v_err = 0.0, f_err = 0.0;
    double kq_lo = INFINITY, kq_hi = -INFINITY, e_lo = INFINITY, e_hi = -INFINITY;
    double kp_lo = INFINITY, kp_hi = -INFINITY;
    for (int i = 0; i < n; ++i) {
      const AgentParameters& a = model.agents[i];
      const double* x = y.data() + eqs.state_index(i, kDelta);
      v_err = std::max(v_err, std::abs(s.agents[i].v - target[i]));
      kq_lo = std::min(kq_lo, a.droop_q * x[kQf]), kq_hi = std::max(kq_hi, a.droop_q * x[kQf]);
      kp_lo = std::min(kp_lo, a.inv_capacity * x[kPf]);
      kp_hi = std::max(kp_hi, a.inv_capacity * x[kPf]);
      e_lo = std::min(e_lo, x[kSoc]), e_hi = std::max(e_hi, x[kSoc]);
      const double dev = std::abs(s.agents[i].omega - 1.0);
      f_err = std::max(f_err, dev);
      out.frequency.max_deviation_hz[i] = std::max(out.frequency.max_deviation_hz[i], dev * f0);
      if (!result.soc_out_of_range && (x[kSoc] < 0.0 || x[kSoc] > 1.0))
        result.soc_out_of_range = SocExcursion{i, t, x[kSoc]};
    }
    track_v.sample(t, v_err, last_event_time);
    track_q.sample(t, kq_hi - kq_lo, last_event_time);
    track_e.sample(t, e_hi - e_lo, last_event_time);
    track_p.sample(t, kp_hi - kp_lo, last_event_time);
    track_f.sample(t, f_err, last_event_time);
    std::vector<double> row, freq;
    for (const NodeIndex i : result.recorded) row.push_back(s.agents[i].v);
    for (const InverterSlot slot : {kQf, kU, kSoc, kPf})
      for (const NodeIndex i : result.recorded)
        row.push_back(y[eqs.state_index(static_cast<int>(i), slot)]);
    for (const NodeIndex i : result.recorded) freq.push_back(s.agents[i].omega * f0);
    result.times.push_back(t);
    result.rows.push_back(std::move(row));
    out.frequency_hz.push_back(std::move(freq));
    out.losses_w.push_back(s.losses_p * s_base);
    out.balance_error_w.push_back(s.balance_error * s_base);
    out.power_balance_max_error_w =
        std::max(out.power_balance_max_error_w, std::abs(s.balance_error) * s_base);
    out.max_kcl_residual_pu = std::max(out.max_kcl_residual_pu, s.max_kcl_residual);
    if (opt.on_sample) opt.on_sample(t);
  };

  const auto finish = [&]() -> NetworkSimulationResult {
    result.end_time = result.times.empty() ? 0.0 : result.times.back();
    result.completed = result.failure.empty();
    result.voltage_target = target;
    const NetworkSample s = eqs.sample(y.data());
    for (auto* o : {&result.voltage, &result.reactive, &result.soc, &result.active})
      o->final_values.resize(nu);
    out.voltage_ratio.resize(nu);
    out.frequency.final_hz.resize(nu);
    for (int i = 0; i < n; ++i) {
      const double* x = y.data() + eqs.state_index(i, kDelta);
      const AgentParameters& a = model.agents[i];
      result.voltage.final_values[i] = s.agents[i].v;
      result.reactive.final_values[i] = x[kQf];
      result.soc.final_values[i] = x[kSoc];
      result.active.final_values[i] = x[kPf];
      out.voltage_ratio[i] = s.agents[i].v / (a.kappa * eqs.references()[i]);
      out.frequency.final_hz[i] = s.agents[i].omega * f0;
      out.frequency.final_max_deviation_hz =
          std::max(out.frequency.final_max_deviation_hz, std::abs(s.agents[i].omega - 1.0) * f0);
    }
    result.voltage.final_error = track_v.last;
    result.reactive.final_error = track_q.last;
    result.soc.final_error = track_e.last;
    result.active.final_error = track_p.last;
    result.voltage.settling_time = track_v.settling_time();
    result.reactive.settling_time = track_q.settling_time();
    result.soc.settling_time = track_e.settling_time();
    result.active.settling_time = track_p.settling_time();
    out.frequency.settling_time = track_f.settling_time();
    if (!result.completed) {
      for (auto* o : {&result.voltage, &result.reactive, &result.soc, &result.active})
        o->settling_time.reset();
      out.frequency.settling_time.reset();
    }
    out.final_losses_w = s.losses_p * s_base;
    out.final_losses_var = s.losses_q * s_base;
    out.final_slack_w = s.slack_p * s_base;
    out.final_slack_var = s.slack_q * s_base;
    out.final_state = y;
    // The set points' rates at the end (theory 10.4: all tend to 0 at the compromise).
    std::vector<double> f(static_cast<std::size_t>(eqs.size()));
    eqs.rates(y.data(), f.data());
    for (int i = 0; i < eqs.num_agents(); ++i) {
      out.final_setpoint_rate =
          std::max({out.final_setpoint_rate, std::abs(f[eqs.state_index(i, kU)]),
                    std::abs(f[eqs.state_index(i, kPset)])});
      out.final_restoration_rate =
          std::max(out.final_restoration_rate, std::abs(f[eqs.state_index(i, kRho)]));
    }
    return out;
  };

  SUNContext raw_ctx = nullptr;
  if (SUNContext_Create(nullptr, &raw_ctx) != 0) {
    result.failure = "SUNDIALS: SUNContext_Create failed";
    return finish();
  }
  std::unique_ptr<std::remove_pointer_t<SUNContext>, SunContextDeleter> ctx(raw_ctx);
  const auto vec = [&](std::vector<double>& v) {
    return std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter>(
        N_VMake_Serial(size, v.data(), raw_ctx));
  };
  std::vector<double> id_values = eqs.differential_ids();
  auto yy = vec(y), ypv = vec(yp), idv = vec(id_values);
  std::unique_ptr<void, IdaDeleter> mem(IDACreate(raw_ctx));
  const auto nnz = static_cast<sunindextype>(eqs.columns().size());
  std::unique_ptr<std::remove_pointer_t<SUNMatrix>, MatrixDeleter> jac(
      SUNSparseMatrix(size, size, nnz, CSR_MAT, raw_ctx));
  if (!yy || !ypv || !idv || !mem || !jac) {
    result.failure = "SUNDIALS: allocation failed";
    return finish();
  }
  std::unique_ptr<std::remove_pointer_t<SUNLinearSolver>, SolverDeleter> ls(
      SUNLinSol_KLU(yy.get(), jac.get(), raw_ctx));
  if (!ls) {
    result.failure = "SUNDIALS: SUNLinSol_KLU failed";
    return finish();
  }
  Messages messages;
  Problem problem{&eqs};
  std::string setup_error;
  const auto check = [&](const char* what, int flag) {
    if (flag < 0 && setup_error.empty())
      setup_error = messages.error.empty()
                        ? fmt::format("IDA: {} failed ({})", what, IDAGetReturnFlagName(flag))
                        : messages.error;
  };
  const double t0 = grid.front();
  // y' of the differential states from the rates; IDACalcIC corrects it and the algebraic y.
  {
    std::vector<double> f(static_cast<std::size_t>(size), 0.0);
    eqs.rates(y.data(), f.data());
    std::copy(f.begin(), f.begin() + eqs.num_differential(), yp.begin());
  }
  check("IDASetErrHandlerFn", IDASetErrHandlerFn(mem.get(), on_message, &messages));
  check("IDAInit", IDAInit(mem.get(), ida_residual, t0, yy.get(), ypv.get()));
  check("IDASStolerances", IDASStolerances(mem.get(), opt.solver.rtol, opt.solver.atol));
  check("IDASetUserData", IDASetUserData(mem.get(), &problem));
  check("IDASetId", IDASetId(mem.get(), idv.get()));
  check("IDASetLinearSolver", IDASetLinearSolver(mem.get(), ls.get(), jac.get()));
  check("IDASetJacFn", IDASetJacFn(mem.get(), ida_jacobian));
  check("IDASetMaxNumSteps", IDASetMaxNumSteps(mem.get(), opt.solver.max_steps));
  if (!setup_error.empty()) {
    result.failure = setup_error;
    return finish();
  }
  // Makes the state consistent at t (algebraic y and differential y'), before integrating on
  // towards `next`: at the start and after every event (the loads jump, the voltages follow).
  const auto consistent = [&](double t, double next, bool reinit) {
    if (reinit) {
      std::vector<double> f(static_cast<std::size_t>(size), 0.0);
      eqs.rates(y.data(), f.data());
      std::copy(f.begin(), f.begin() + eqs.num_differential(), yp.begin());
      const int flag = IDAReInit(mem.get(), t, yy.get(), ypv.get());
      if (flag < 0) {
        result.failure = messages.error.empty() ? "IDAReInit failed" : messages.error;
        return false;
      }
    }
    const int flag = IDACalcIC(mem.get(), IDA_YA_YDP_INIT, next);
    if (flag < 0) {
      result.failure = fmt::format(
          "the network's algebraic equations have no solution near the state at t = {} s ({})", t,
          messages.error.empty() ? IDAGetReturnFlagName(flag) : messages.error);
      return false;
    }
    IDAGetConsistentIC(mem.get(), yy.get(), ypv.get());
    return true;
  };
  // The stop time of the current segment: the next event or the end.
  const auto segment_end = [&]() {
    return next_event < events.size() ? std::min(events[next_event].time, grid.back())
                                      : grid.back();
  };
  const auto totals = [&]() {
    long steps = 0, res = 0;
    IDAGetNumSteps(mem.get(), &steps);
    IDAGetNumResEvals(mem.get(), &res);
    return std::pair{steps, res};
  };
  long steps_before = 0, res_before = 0;  // of the segments before the last reinit

  apply_events_until(t0);
  if (grid.size() > 1 && !consistent(t0, grid[1], false)) return finish();
  if (grid.size() > 1) IDASetStopTime(mem.get(), segment_end());
  record(t0);
  double t = t0;
  for (std::size_t k = 1; k < grid.size(); ++k) {
    const double tout = grid[k];
    // Events strictly inside (t, tout): integrate to each, apply it, make consistent.
    while (next_event < events.size() && events[next_event].time < tout) {
      const double te = events[next_event].time;
      if (te > t) {
        sunrealtype tret = t;
        const int flag = IDASolve(mem.get(), te, &tret, yy.get(), ypv.get(), IDA_NORMAL);
        if (flag < 0) {
          result.failure = messages.error.empty() ? IDAGetReturnFlagName(flag) : messages.error;
          return finish();
        }
        t = te;
      }
      apply_events_until(te);
      const auto [s, r] = totals();
      steps_before += s, res_before += r;
      if (!consistent(te, tout, true)) return finish();
      IDASetStopTime(mem.get(), segment_end());
    }
    sunrealtype tret = t;
    const int flag = IDASolve(mem.get(), tout, &tret, yy.get(), ypv.get(), IDA_NORMAL);
    if (flag < 0) {
      result.failure = messages.error.empty() ? IDAGetReturnFlagName(flag) : messages.error;
      return finish();
    }
    t = tout;
    if (apply_events_until(tout) && k + 1 < grid.size()) {
      const auto [s, r] = totals();
      steps_before += s, res_before += r;
      if (!consistent(tout, grid[k + 1], true)) return finish();
      IDASetStopTime(mem.get(), segment_end());
    } else if (flag == IDA_TSTOP_RETURN && k + 1 < grid.size()) {
      IDASetStopTime(mem.get(), segment_end());
    }
    record(tout);
    const auto [s, r] = totals();
    result.steps = steps_before + s;
    result.rhs_evaluations = res_before + r;
    double max_abs = 0.0;
    for (const double v : y) max_abs = std::max(max_abs, std::abs(v));
    if (!(max_abs <= opt.divergence_limit)) {
      result.diverged = true;
      result.failure =
          fmt::format("diverged: |y| = {} exceeds the limit {} at t = {} s", format_number(max_abs),
                      format_number(opt.divergence_limit), tout);
      return finish();
    }
  }
  result.solver_warnings = messages.warnings;
  result.first_solver_warning = messages.first_warning;
  out.jacobian_evaluations = problem.jacobians;
  return finish();
}

}  // namespace perron::network
