#include "perron/network/powerflow.hpp"

#include <fmt/core.h>
#include <kinsol/kinsol.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_klu.h>
#include <sunmatrix/sunmatrix_sparse.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <map>
#include <memory>
#include <numbers>

#include "perron/error.hpp"

namespace perron::network {

namespace {

using cd = std::complex<double>;

double load_p(const Load& d, double v) {
  const ZipFractions f = Network::p_fractions(d);
  return d.p * (f.z * v * v + f.i * v + f.p);
}
double load_q(const Load& d, double v) {
  const ZipFractions f = Network::q_fractions(d);
  return d.q * (f.z * v * v + f.i * v + f.p);
}
// d/dV of the ZIP load: p (2 z V + i).
double load_dp(const Load& d, double v) {
  const ZipFractions f = Network::p_fractions(d);
  return d.p * (2.0 * f.z * v + f.i);
}
double load_dq(const Load& d, double v) {
  const ZipFractions f = Network::q_fractions(d);
  return d.q * (2.0 * f.z * v + f.i);
}

// Series admittance y = 1 / (r + jx).
cd series_admittance(const Line& l) { return 1.0 / cd(l.r, l.x); }

// ---- SUNDIALS plumbing ----

struct SunContextDeleter {
  void operator()(SUNContext ctx) const { SUNContext_Free(&ctx); }
};
struct NVectorDeleter {
  void operator()(N_Vector v) const { N_VDestroy(v); }
};
struct KinDeleter {
  void operator()(void* mem) const { KINFree(&mem); }
};
struct MatrixDeleter {
  void operator()(SUNMatrix m) const { SUNMatDestroy(m); }
};
struct SolverDeleter {
  void operator()(SUNLinearSolver s) const { SUNLinSolFree(s); }
};

// KINSOL reports errors through this handler instead of printing them: the first error
// becomes the result's reason (one line, printable).
struct SolverMessages {
  std::string error;
};

std::string one_line(const char* text) {
  std::string out;
  for (const char* c = text; c && *c; ++c) out += (*c == '\n' || *c == '\r') ? ' ' : *c;
  return printable(out);
}

void on_kinsol_message(int error_code, const char* module, const char* function, char* msg,
                       void* data) {
  auto* m = static_cast<SolverMessages*>(data);
  if (error_code < 0 && m->error.empty()) {
    m->error = one_line(module) + " " + one_line(function) + ": " + one_line(msg);
  }
}

struct Problem {
  const PowerFlowEquations* eqs;
  bool nonfinite = false;
};

int kin_residual(N_Vector u, N_Vector f, void* data) {
  auto* p = static_cast<Problem*>(data);
  const double* x = N_VGetArrayPointer(u);
  double* fx = N_VGetArrayPointer(f);
  p->eqs->residual(x, fx);
  const auto n = N_VGetLength(f);
  for (sunindextype k = 0; k < n; ++k) {
    if (!std::isfinite(fx[k])) {
      p->nonfinite = true;
      return -1;  // unrecoverable: the iterate has left the domain of finite numbers
    }
  }
  return 0;
}

int kin_jacobian(N_Vector u, N_Vector, SUNMatrix J, void* data, N_Vector, N_Vector) {
  auto* p = static_cast<Problem*>(data);
  const auto& rows = p->eqs->row_offsets();
  const auto& cols = p->eqs->columns();
  sunindextype* ptr = SUNSparseMatrix_IndexPointers(J);
  sunindextype* idx = SUNSparseMatrix_IndexValues(J);
  // KINSOL zeroes the matrix (pattern included) before each call: write the pattern each time.
  for (std::size_t r = 0; r < rows.size(); ++r) ptr[r] = static_cast<sunindextype>(rows[r]);
  for (std::size_t k = 0; k < cols.size(); ++k) idx[k] = static_cast<sunindextype>(cols[k]);
  p->eqs->jacobian_values(N_VGetArrayPointer(u), SUNSparseMatrix_Data(J));
  return 0;
}

}  // namespace

void PowerFlowOptions::validate() const {
  if (!(std::isfinite(tolerance) && tolerance > 0.0)) {
    throw InputError(fmt::format("power flow tolerance must be positive (got {})", tolerance));
  }
  if (max_iterations < 1) {
    throw InputError(
        fmt::format("power flow max_iterations must be at least 1 (got {})", max_iterations));
  }
}

// ---- The equations ----

PowerFlowEquations::PowerFlowEquations(const Network& net) : net_(&net) {
  const int nb = net.num_buses();
  const int ni = static_cast<int>(net.inverters().size());
  const int n = nb + ni;
  const bool islanded = net.mode() == NetworkMode::kIslanded;
  kind_.assign(static_cast<std::size_t>(n), Kind::kLoad);
  for (int j = 0; j < ni; ++j) kind_[nb + j] = Kind::kDroop;
  if (islanded) {
    kind_[nb] = Kind::kDroopReference;
  } else {
    kind_[net.slack()] = Kind::kSlack;
  }
  slot_.assign(static_cast<std::size_t>(n), -1);
  for (int i = 0; i < n; ++i) {
    if (kind_[i] == Kind::kSlack) continue;
    slot_[i] = static_cast<int>(node_of_slot_.size());
    node_of_slot_.push_back(i);
  }
  if (islanded) omega_slot_ = slot_[nb];
  // Node admittance matrix of the pi model: Y_ff = Y_tt += y + j b/2, Y_ft = Y_tf -= y; the
  // coupling impedance of inverter j is a line between its EMF node nb + j and its bus.
  std::vector<std::map<int, cd>> rows(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) rows[i][i] = 0.0;
  const auto add_branch = [&](int f, int t, cd y, double b) {
    const cd half_b(0.0, 0.5 * b);
    rows[f][f] += y + half_b;
    rows[t][t] += y + half_b;
    rows[f][t] -= y;
    rows[t][f] -= y;
  };
  for (const Line& l : net.lines()) add_branch(l.from, l.to, series_admittance(l), l.b);
  for (int j = 0; j < ni; ++j) {
    const Inverter& v = net.inverters()[j];
    add_branch(nb + j, v.bus, 1.0 / cd(v.r, v.x), 0.0);
  }
  y_.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    for (const auto& [k, v] : rows[i]) y_[i].push_back({k, v.real(), v.imag()});
  }
  loads_at_.resize(static_cast<std::size_t>(n));
  for (std::size_t k = 0; k < net.loads().size(); ++k) loads_at_[net.loads()[k].bus].push_back(k);

  // CSR pattern. Rows (P_u, Q_u) have the columns (angle_w, magnitude_w) of every non-slack w in
  // Y's row of node u; an inverter's P row also has the omega column (islanded). The reference
  // inverter's angle is fixed, and its angle slot holds omega instead.
  const std::size_t slots = node_of_slot_.size();
  row_ptr_.assign(2 * slots + 1, 0);
  pos_p_.resize(slots);
  pos_q_.resize(slots);
  omega_pos_p_.assign(slots, -1);
  for (std::size_t u = 0; u < slots; ++u) {
    const int i = node_of_slot_[u];
    std::vector<long> cols;
    for (const Entry& e : y_[i]) {
      const int w = slot_[e.col];
      if (w < 0) continue;
      cols.push_back(2L * w);
      cols.push_back(2L * w + 1);
    }
    std::vector<long> cols_p = cols;
    const bool droop = kind_[i] == Kind::kDroop || kind_[i] == Kind::kDroopReference;
    if (droop && omega_slot_ >= 0) cols_p.push_back(2L * omega_slot_);
    std::sort(cols_p.begin(), cols_p.end());
    cols_p.erase(std::unique(cols_p.begin(), cols_p.end()), cols_p.end());
    std::sort(cols.begin(), cols.end());
    const long start_p = row_ptr_[2 * u];
    row_ptr_[2 * u + 1] = start_p + static_cast<long>(cols_p.size());
    const long start_q = row_ptr_[2 * u + 1];
    row_ptr_[2 * u + 2] = start_q + static_cast<long>(cols.size());
    col_.insert(col_.end(), cols_p.begin(), cols_p.end());
    col_.insert(col_.end(), cols.begin(), cols.end());
    const auto at = [](const std::vector<long>& c, long start, long col) {
      const auto it = std::lower_bound(c.begin(), c.end(), col);
      return start + static_cast<long>(it - c.begin());
    };
    for (const Entry& e : y_[i]) {
      const int w = slot_[e.col];
      pos_p_[u].push_back(w < 0 ? -1 : at(cols_p, start_p, 2L * w));
      pos_q_[u].push_back(w < 0 ? -1 : at(cols, start_q, 2L * w));
    }
    if (droop && omega_slot_ >= 0) omega_pos_p_[u] = at(cols_p, start_p, 2L * omega_slot_);
  }
}

std::vector<double> PowerFlowEquations::initial_guess() const {
  std::vector<double> x(static_cast<std::size_t>(size()));
  const bool grid = net_->mode() == NetworkMode::kGridConnected;
  const double va = grid ? net_->slack_va_deg() * std::numbers::pi / 180.0 : 0.0;
  const double vm = grid ? net_->slack_vm() : 1.0;
  const int nb = net_->num_buses();
  for (std::size_t u = 0; u < node_of_slot_.size(); ++u) {
    const int i = node_of_slot_[u];
    x[2 * u] = kind_[i] == Kind::kDroopReference ? 1.0 : va;
    x[2 * u + 1] = i >= nb ? net_->inverters()[i - nb].v_set : vm;
  }
  return x;
}

double PowerFlowEquations::frequency_pu(const double* x) const {
  return omega_slot_ >= 0 ? x[2 * omega_slot_] : 1.0;
}

void PowerFlowEquations::voltages(const double* x, std::vector<double>& vm,
                                  std::vector<double>& va) const {
  const int n = num_nodes();
  const bool grid = net_->mode() == NetworkMode::kGridConnected;
  vm.assign(static_cast<std::size_t>(n), grid ? net_->slack_vm() : 1.0);
  va.assign(static_cast<std::size_t>(n),
            grid ? net_->slack_va_deg() * std::numbers::pi / 180.0 : 0.0);
  for (std::size_t u = 0; u < node_of_slot_.size(); ++u) {
    const int i = node_of_slot_[u];
    va[i] = kind_[i] == Kind::kDroopReference ? 0.0 : x[2 * u];
    vm[i] = x[2 * u + 1];
  }
}

void PowerFlowEquations::injections(const std::vector<double>& vm, const std::vector<double>& va,
                                    std::vector<double>& p, std::vector<double>& q) const {
  const int n = num_nodes();
  p.assign(static_cast<std::size_t>(n), 0.0);
  q.assign(static_cast<std::size_t>(n), 0.0);
  for (int i = 0; i < n; ++i) {
    double pi = 0.0, qi = 0.0;
    for (const Entry& e : y_[i]) {
      const double t = va[i] - va[e.col];
      const double c = std::cos(t), s = std::sin(t);
      pi += vm[e.col] * (e.g * c + e.b * s);
      qi += vm[e.col] * (e.g * s - e.b * c);
    }
    p[i] = vm[i] * pi;
    q[i] = vm[i] * qi;
  }
}

void PowerFlowEquations::residual(const double* x, double* f) const {
  std::vector<double> vm, va;
  voltages(x, vm, va);
  const double omega = frequency_pu(x);
  const int nb = net_->num_buses();
  for (std::size_t u = 0; u < node_of_slot_.size(); ++u) {
    const int i = node_of_slot_[u];
    double pi = 0.0, qi = 0.0;
    for (const Entry& e : y_[i]) {
      const double t = va[i] - va[e.col];
      const double c = std::cos(t), s = std::sin(t);
      pi += vm[e.col] * (e.g * c + e.b * s);
      qi += vm[e.col] * (e.g * s - e.b * c);
    }
    pi *= vm[i];
    qi *= vm[i];
    if (kind_[i] == Kind::kLoad) {
      for (const std::size_t k : loads_at_[i]) {
        pi += load_p(net_->loads()[k], vm[i]);
        qi += load_q(net_->loads()[k], vm[i]);
      }
      f[2 * u] = pi;
      f[2 * u + 1] = qi;
    } else {  // droops: P = p_set + (1 - omega) / m,  E = v_set - n (Q - q_set)
      const Inverter& v = net_->inverters()[i - nb];
      f[2 * u] = pi - v.p_set - (1.0 - omega) / v.droop_p;
      f[2 * u + 1] = vm[i] - v.v_set + v.droop_q * (qi - v.q_set);
    }
  }
}

void PowerFlowEquations::jacobian_values(const double* x, double* values) const {
  std::vector<double> vm, va;
  voltages(x, vm, va);
  const int nb = net_->num_buses();
  std::fill(values, values + col_.size(), 0.0);
  for (std::size_t u = 0; u < node_of_slot_.size(); ++u) {
    const int i = node_of_slot_[u];
    const bool load_row = kind_[i] == Kind::kLoad;
    const Inverter* inv = load_row ? nullptr : &net_->inverters()[i - nb];
    // The Q row of an inverter is E + n Q: its network terms are scaled by n.
    const double q_scale = load_row ? 1.0 : inv->droop_q;
    const double vi = vm[i];
    // Diagonal terms accumulated without dividing by V_i (valid at any V_i):
    //   dP_i/dth_i = -V_i sum_{k!=i} V_k (G s - B c),  dQ_i/dth_i = V_i sum_{k!=i} V_k (G c + B s)
    //   dP_i/dV_i = sum_{k!=i} V_k (G c + B s) + 2 G_ii V_i,
    //   dQ_i/dV_i = sum_{k!=i} V_k (G s - B c) - 2 B_ii V_i.
    double dp_dt = 0.0, dq_dt = 0.0, dp_dv = 0.0, dq_dv = 0.0;
    std::size_t diag = 0;
    for (std::size_t pos = 0; pos < y_[i].size(); ++pos) {
      const Entry& e = y_[i][pos];
      if (e.col == i) {
        dp_dv += 2.0 * e.g * vi;
        dq_dv -= 2.0 * e.b * vi;
        diag = pos;
        continue;
      }
      const double t = va[i] - va[e.col];
      const double c = std::cos(t), s = std::sin(t);
      const double a = e.g * c + e.b * s;  // G c + B s
      const double b = e.g * s - e.b * c;  // G s - B c
      const double vk = vm[e.col];
      dp_dt -= vi * vk * b;
      dq_dt += vi * vk * a;
      dp_dv += vk * a;
      dq_dv += vk * b;
      const long at_p = pos_p_[u][pos], at_q = pos_q_[u][pos];
      if (at_p < 0) continue;  // the slack's voltage is not an unknown
      // Off-diagonal: dP_i/dth_k = V_i V_k (G s - B c), dP_i/dV_k = V_i (G c + B s),
      //               dQ_i/dth_k = -V_i V_k (G c + B s), dQ_i/dV_k = V_i (G s - B c).
      // The reference inverter's angle is fixed: its angle column is omega's.
      if (kind_[e.col] != Kind::kDroopReference) {
        values[at_p] += vi * vk * b;
        values[at_q] += -q_scale * vi * vk * a;
      }
      values[at_p + 1] += vi * a;
      values[at_q + 1] += q_scale * vi * b;
    }
    if (load_row) {
      for (const std::size_t k : loads_at_[i]) {
        dp_dv += load_dp(net_->loads()[k], vi);
        dq_dv += load_dq(net_->loads()[k], vi);
      }
    }
    const long at_p = pos_p_[u][diag], at_q = pos_q_[u][diag];
    if (kind_[i] != Kind::kDroopReference) {
      values[at_p] += dp_dt;
      values[at_q] += q_scale * dq_dt;
    }
    values[at_p + 1] += dp_dv;
    values[at_q + 1] += q_scale * dq_dv + (load_row ? 0.0 : 1.0);             // dE/dE in E + n Q
    if (omega_pos_p_[u] >= 0) values[omega_pos_p_[u]] += 1.0 / inv->droop_p;  // d/domega
  }
}

// ---- The solver ----

PowerFlowResult solve_power_flow(const Network& net, const PowerFlowOptions& options) {
  options.validate();
  PowerFlowResult result;
  const PowerFlowEquations eqs(net);
  const int n = eqs.size();
  std::vector<double> x = eqs.initial_guess();
  long iterations = 0;
  if (n > 0) {
    SUNContext raw_ctx = nullptr;
    if (SUNContext_Create(nullptr, &raw_ctx) != 0) {
      result.reason = "SUNDIALS: SUNContext_Create failed";
      return result;
    }
    std::unique_ptr<std::remove_pointer_t<SUNContext>, SunContextDeleter> ctx(raw_ctx);
    std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter> u(
        N_VMake_Serial(n, x.data(), ctx.get()));
    std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter> scale(
        N_VNew_Serial(n, ctx.get()));
    std::unique_ptr<void, KinDeleter> mem(KINCreate(ctx.get()));
    const auto nnz = static_cast<sunindextype>(eqs.columns().size());
    std::unique_ptr<std::remove_pointer_t<SUNMatrix>, MatrixDeleter> jac(
        SUNSparseMatrix(n, n, nnz, CSR_MAT, ctx.get()));
    if (!u || !scale || !mem || !jac) {
      result.reason = "SUNDIALS: allocation failed";
      return result;
    }
    std::unique_ptr<std::remove_pointer_t<SUNLinearSolver>, SolverDeleter> ls(
        SUNLinSol_KLU(u.get(), jac.get(), ctx.get()));
    if (!ls) {
      result.reason = "SUNDIALS: SUNLinSol_KLU failed";
      return result;
    }
    N_VConst(1.0, scale.get());
    SolverMessages messages;
    Problem problem{&eqs};
    std::string setup_error;
    const auto setup = [&](const char* what, int flag) {
      if (flag != 0 && setup_error.empty()) {
        setup_error = fmt::format("KINSOL: {} failed ({})", what, KINGetReturnFlagName(flag));
      }
    };
    setup("KINSetErrHandlerFn", KINSetErrHandlerFn(mem.get(), on_kinsol_message, &messages));
    setup("KINSetUserData", KINSetUserData(mem.get(), &problem));
    setup("KINInit", KINInit(mem.get(), kin_residual, u.get()));
    setup("KINSetLinearSolver", KINSetLinearSolver(mem.get(), ls.get(), jac.get()));
    setup("KINSetJacFn", KINSetJacFn(mem.get(), kin_jacobian));
    setup("KINSetFuncNormTol", KINSetFuncNormTol(mem.get(), options.tolerance));
    setup("KINSetScaledStepTol", KINSetScaledStepTol(mem.get(), 1e-15));
    setup("KINSetNumMaxIters", KINSetNumMaxIters(mem.get(), options.max_iterations));
    // A new Jacobian at every iteration: Newton's method proper (KINSOL's default reuses it
    // for 10 iterations, a modified Newton that converges linearly).
    setup("KINSetMaxSetupCalls", KINSetMaxSetupCalls(mem.get(), 1));
    if (!setup_error.empty()) {
      result.reason = messages.error.empty() ? setup_error : messages.error;
      return result;
    }
    const int flag = KINSol(mem.get(), u.get(), options.line_search ? KIN_LINESEARCH : KIN_NONE,
                            scale.get(), scale.get());
    long nni = 0;
    KINGetNumNonlinSolvIters(mem.get(), &nni);
    iterations = nni;
    result.iterations = iterations;
    if (flag < 0) {
      std::string why =
          messages.error.empty() ? std::string(KINGetReturnFlagName(flag)) : messages.error;
      if (problem.nonfinite) why = "the Newton iterate left the finite numbers (" + why + ")";
      result.reason =
          fmt::format("power flow did not converge after {} iterations: {}", iterations, why);
      return result;
    }
  }
  // Check the point KINSOL returned: the mismatch, computed here, decides.
  std::vector<double> f(static_cast<std::size_t>(n));
  if (n > 0) eqs.residual(x.data(), f.data());
  double mismatch = 0.0;
  bool finite = true;
  for (const double v : f) {
    finite = finite && std::isfinite(v);
    mismatch = std::max(mismatch, std::abs(v));
  }
  for (const double v : x) finite = finite && std::isfinite(v);
  result.iterations = iterations;
  result.max_mismatch = finite ? mismatch : 0.0;
  if (!finite || mismatch > options.tolerance) {
    result.reason = finite ? fmt::format(
                                 "power flow stalled after {} iterations with a mismatch "
                                 "of {:.3g} p.u. (tolerance {:.3g})",
                                 iterations, mismatch, options.tolerance)
                           : "power flow produced non-finite values";
    return result;
  }
  std::vector<double> vm, va;
  eqs.voltages(x.data(), vm, va);
  std::vector<double> p, q;
  eqs.injections(vm, va, p, q);
  const double s_base = net.base_mva() * 1e6;  // VA per p.u.
  // V e^{ja} with V < 0 is the phasor |V| e^{j(a + pi)}; angles in (-180, 180] degrees.
  const auto polar_out = [](double m, double a, double& mag, double& deg) {
    if (m < 0.0) {
      m = -m;
      a += std::numbers::pi;
    }
    mag = m;
    deg = std::remainder(a, 2.0 * std::numbers::pi) * 180.0 / std::numbers::pi;
  };
  result.buses.reserve(static_cast<std::size_t>(net.num_buses()));
  for (int i = 0; i < net.num_buses(); ++i) {
    const Bus& b = net.buses()[i];
    BusVoltage out{b.id, 0.0, 0.0, 0.0};
    polar_out(vm[i], va[i], out.vm_pu, out.va_deg);
    out.vm = out.vm_pu * 1e3 * b.base_kv;
    result.buses.push_back(out);
  }
  const int nb = net.num_buses();
  for (std::size_t j = 0; j < net.inverters().size(); ++j) {
    const Inverter& v = net.inverters()[j];
    const int node = nb + static_cast<int>(j);
    InverterOutput out;
    out.agent = v.agent;
    out.bus = net.buses()[v.bus].id;
    polar_out(vm[node], va[node], out.internal_voltage_pu, out.internal_angle_deg);
    out.internal_voltage = out.internal_voltage_pu * 1e3 * net.buses()[v.bus].base_kv;
    out.p_pu = p[node];
    out.q_pu = q[node];
    out.p = p[node] * s_base;
    out.q = q[node] * s_base;
    result.inverters.push_back(out);
  }
  // Losses: power entering each series element at both ends, S = V conj(I), with the pi-model
  // currents I_from = y (V_f - V_t) + j b/2 V_f,  I_to = y (V_t - V_f) + j b/2 V_t; the
  // coupling impedances of the inverters count as lines.
  cd loss = 0.0;
  const auto add_loss = [&](int f, int t, cd y, double b) {
    const cd vf = std::polar(vm[f], va[f]), vt = std::polar(vm[t], va[t]);
    const cd hb(0.0, 0.5 * b);
    loss += vf * std::conj(y * (vf - vt) + hb * vf) + vt * std::conj(y * (vt - vf) + hb * vt);
  };
  for (const Line& l : net.lines()) add_loss(l.from, l.to, series_admittance(l), l.b);
  for (std::size_t j = 0; j < net.inverters().size(); ++j) {
    const Inverter& v = net.inverters()[j];
    add_loss(nb + static_cast<int>(j), v.bus, 1.0 / cd(v.r, v.x), 0.0);
  }
  cd load = 0.0;
  for (const Load& d : net.loads()) load += cd(load_p(d, vm[d.bus]), load_q(d, vm[d.bus]));
  result.losses_pu = {loss.real(), loss.imag()};
  result.load_pu = {load.real(), load.imag()};
  if (net.mode() == NetworkMode::kGridConnected) {
    // The source supplies its injection into the network plus the loads at its own bus.
    result.slack_pu = {p[net.slack()], q[net.slack()]};
    for (const Load& d : net.loads()) {
      if (d.bus == net.slack()) {
        result.slack_pu.p += load_p(d, vm[d.bus]);
        result.slack_pu.q += load_q(d, vm[d.bus]);
      }
    }
  }
  result.frequency_pu = eqs.frequency_pu(x.data());
  result.frequency_hz = result.frequency_pu * net.frequency_hz();
  result.losses = {result.losses_pu.p * s_base, result.losses_pu.q * s_base};
  result.load = {result.load_pu.p * s_base, result.load_pu.q * s_base};
  result.slack = {result.slack_pu.p * s_base, result.slack_pu.q * s_base};
  result.converged = true;
  return result;
}

}  // namespace perron::network
