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
  const int n = net.num_buses();
  unknown_of_bus_.assign(static_cast<std::size_t>(n), -1);
  for (int i = 0; i < n; ++i) {
    if (i == net.slack()) continue;
    unknown_of_bus_[i] = static_cast<int>(unknown_bus_.size());
    unknown_bus_.push_back(i);
  }
  // Bus admittance matrix of the pi model: Y_ff = Y_tt += y + j b/2, Y_ft = Y_tf -= y.
  std::vector<std::map<int, cd>> rows(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) rows[i][i] = 0.0;
  for (const Line& l : net.lines()) {
    const cd y = series_admittance(l);
    const cd half_b(0.0, 0.5 * l.b);
    rows[l.from][l.from] += y + half_b;
    rows[l.to][l.to] += y + half_b;
    rows[l.from][l.to] -= y;
    rows[l.to][l.from] -= y;
  }
  y_.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    for (const auto& [k, v] : rows[i]) y_[i].push_back({k, v.real(), v.imag()});
  }
  loads_at_.resize(static_cast<std::size_t>(n));
  for (std::size_t k = 0; k < net.loads().size(); ++k) loads_at_[net.loads()[k].bus].push_back(k);

  // CSR pattern: rows (P_u, Q_u) share the columns (theta_w, V_w) of every non-slack w in Y's
  // row of bus u (sorted, because Y's rows are sorted by bus and w increases with the bus).
  row_ptr_.assign(static_cast<std::size_t>(size()) + 1, 0);
  block_pos_.resize(unknown_bus_.size());
  for (std::size_t u = 0; u < unknown_bus_.size(); ++u) {
    const int i = unknown_bus_[u];
    long width = 0;
    for (const Entry& e : y_[i]) {
      block_pos_[u].push_back(unknown_of_bus_[e.col] >= 0 ? width : -1);
      if (unknown_of_bus_[e.col] >= 0) width += 2;
    }
    const long start = row_ptr_[2 * u];
    row_ptr_[2 * u + 1] = start + width;
    row_ptr_[2 * u + 2] = start + 2 * width;
    for (int rep = 0; rep < 2; ++rep) {
      for (const Entry& e : y_[i]) {
        const int w = unknown_of_bus_[e.col];
        if (w < 0) continue;
        col_.push_back(2L * w);
        col_.push_back(2L * w + 1);
      }
    }
  }
}

std::vector<double> PowerFlowEquations::initial_guess() const {
  std::vector<double> x(static_cast<std::size_t>(size()));
  const double va = net_->slack_va_deg() * std::numbers::pi / 180.0;
  for (std::size_t u = 0; u < unknown_bus_.size(); ++u) {
    x[2 * u] = va;
    x[2 * u + 1] = net_->slack_vm();
  }
  return x;
}

void PowerFlowEquations::voltages(const double* x, std::vector<double>& vm,
                                  std::vector<double>& va) const {
  const int n = num_buses();
  vm.assign(static_cast<std::size_t>(n), net_->slack_vm());
  va.assign(static_cast<std::size_t>(n), net_->slack_va_deg() * std::numbers::pi / 180.0);
  for (std::size_t u = 0; u < unknown_bus_.size(); ++u) {
    va[unknown_bus_[u]] = x[2 * u];
    vm[unknown_bus_[u]] = x[2 * u + 1];
  }
}

void PowerFlowEquations::injections(const std::vector<double>& vm, const std::vector<double>& va,
                                    std::vector<double>& p, std::vector<double>& q) const {
  const int n = num_buses();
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
  for (std::size_t u = 0; u < unknown_bus_.size(); ++u) {
    const int i = unknown_bus_[u];
    double pi = 0.0, qi = 0.0;
    for (const Entry& e : y_[i]) {
      const double t = va[i] - va[e.col];
      const double c = std::cos(t), s = std::sin(t);
      pi += vm[e.col] * (e.g * c + e.b * s);
      qi += vm[e.col] * (e.g * s - e.b * c);
    }
    double fp = vm[i] * pi, fq = vm[i] * qi;
    for (const std::size_t k : loads_at_[i]) {
      fp += load_p(net_->loads()[k], vm[i]);
      fq += load_q(net_->loads()[k], vm[i]);
    }
    f[2 * u] = fp;
    f[2 * u + 1] = fq;
  }
}

void PowerFlowEquations::jacobian_values(const double* x, double* values) const {
  std::vector<double> vm, va;
  voltages(x, vm, va);
  for (std::size_t u = 0; u < unknown_bus_.size(); ++u) {
    const int i = unknown_bus_[u];
    double* prow = values + row_ptr_[2 * u];
    double* qrow = values + row_ptr_[2 * u + 1];
    const double vi = vm[i];
    // Diagonal terms accumulated without dividing by V_i (valid at any V_i):
    //   dP_i/dth_i = -V_i sum_{k!=i} V_k (G s - B c),  dQ_i/dth_i = V_i sum_{k!=i} V_k (G c + B s)
    //   dP_i/dV_i = sum_{k!=i} V_k (G c + B s) + 2 G_ii V_i,
    //   dQ_i/dV_i = sum_{k!=i} V_k (G s - B c) - 2 B_ii V_i.
    double dp_dt = 0.0, dq_dt = 0.0, dp_dv = 0.0, dq_dv = 0.0;
    long diag = -1;
    for (std::size_t pos = 0; pos < y_[i].size(); ++pos) {
      const Entry& e = y_[i][pos];
      if (e.col == i) {
        dp_dv += 2.0 * e.g * vi;
        dq_dv -= 2.0 * e.b * vi;
        diag = block_pos_[u][pos];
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
      const long at = block_pos_[u][pos];
      if (at < 0) continue;  // the slack's voltage is not an unknown
      // Off-diagonal: dP_i/dth_k = V_i V_k (G s - B c), dP_i/dV_k = V_i (G c + B s),
      //               dQ_i/dth_k = -V_i V_k (G c + B s), dQ_i/dV_k = V_i (G s - B c).
      prow[at] = vi * vk * b;
      prow[at + 1] = vi * a;
      qrow[at] = -vi * vk * a;
      qrow[at + 1] = vi * b;
    }
    for (const std::size_t k : loads_at_[i]) {
      dp_dv += load_dp(net_->loads()[k], vi);
      dq_dv += load_dq(net_->loads()[k], vi);
    }
    prow[diag] = dp_dt;
    prow[diag + 1] = dp_dv;
    qrow[diag] = dq_dt;
    qrow[diag + 1] = dq_dv;
  }
}

// ---- The solver ----

PowerFlowResult solve_power_flow(const Network& net, const PowerFlowOptions& options) {
  options.validate();
  PowerFlowResult result;
  if (net.mode() != NetworkMode::kGridConnected) {
    result.reason = "the islanded (droop) power flow is not implemented yet";
    return result;
  }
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
  result.buses.reserve(static_cast<std::size_t>(net.num_buses()));
  for (int i = 0; i < net.num_buses(); ++i) {
    double m = vm[i], a = va[i];
    if (m < 0.0) {  // V e^{ja} with V < 0 is the phasor |V| e^{j(a + pi)}
      m = -m;
      a += std::numbers::pi;
    }
    a = std::remainder(a, 2.0 * std::numbers::pi);
    const Bus& b = net.buses()[i];
    result.buses.push_back({b.id, m, m * 1e3 * b.base_kv, a * 180.0 / std::numbers::pi});
  }
  // Losses: power entering each line at both ends, S = V conj(I), with the pi-model currents
  //   I_from = y (V_f - V_t) + j b/2 V_f,  I_to = y (V_t - V_f) + j b/2 V_t.
  cd loss = 0.0;
  for (const Line& l : net.lines()) {
    const cd vf = std::polar(vm[l.from], va[l.from]), vt = std::polar(vm[l.to], va[l.to]);
    const cd y = series_admittance(l), hb(0.0, 0.5 * l.b);
    loss += vf * std::conj(y * (vf - vt) + hb * vf) + vt * std::conj(y * (vt - vf) + hb * vt);
  }
  cd load = 0.0;
  for (const Load& d : net.loads()) load += cd(load_p(d, vm[d.bus]), load_q(d, vm[d.bus]));
  result.losses_pu = {loss.real(), loss.imag()};
  result.load_pu = {load.real(), load.imag()};
  result.slack_pu = {p[net.slack()], q[net.slack()]};
  // The slack's own loads are served from the slack's injection into the bus: the source
  // supplies the injection plus the loads at its bus.
  for (const Load& d : net.loads()) {
    if (d.bus == net.slack()) {
      result.slack_pu.p += load_p(d, vm[d.bus]);
      result.slack_pu.q += load_q(d, vm[d.bus]);
    }
  }
  result.losses = {result.losses_pu.p * s_base, result.losses_pu.q * s_base};
  result.load = {result.load_pu.p * s_base, result.load_pu.q * s_base};
  result.slack = {result.slack_pu.p * s_base, result.slack_pu.q * s_base};
  result.converged = true;
  return result;
}

}  // namespace perron::network
