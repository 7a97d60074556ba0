// The network plant behind the FleetPlant seam (plant.hpp: NetworkFleetPlant).
#include <kinsol/kinsol.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_klu.h>
#include <sunmatrix/sunmatrix_sparse.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

#include "perron/network/plant.hpp"

namespace perron::network {

namespace {

// Max |KCL row| (p.u. current) accepted as a solution of the network.
constexpr double kKclTolerance = 1e-10;

constexpr InverterSlot kPlantSlots[kFleetPlantStates] = {kDelta, kPf, kQf, kSoc, kRho};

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

// KINSOL's view: the bus unknowns x are y[nd..]; the rest of y is fixed.
struct KclProblem {
  const NetworkPlantEquations* eqs;
  std::vector<double>* y;
  const std::vector<long>* row_ptr;
  const std::vector<long>* col;
  const std::vector<long>* from;
  std::vector<double> full_values;
};

int kcl_residual(N_Vector u, N_Vector f, void* data) {
  auto* p = static_cast<KclProblem*>(data);
  const int nd = p->eqs->num_differential();
  std::copy(N_VGetArrayPointer(u), N_VGetArrayPointer(u) + N_VGetLength(u), p->y->begin() + nd);
  p->eqs->kcl(p->y->data(), N_VGetArrayPointer(f));
  const double* fx = N_VGetArrayPointer(f);
  for (sunindextype k = 0; k < N_VGetLength(f); ++k)
    if (!std::isfinite(fx[k])) return 1;
  return 0;
}

int kcl_jacobian(N_Vector u, N_Vector, SUNMatrix J, void* data, N_Vector, N_Vector) {
  auto* p = static_cast<KclProblem*>(data);
  const int nd = p->eqs->num_differential();
  std::copy(N_VGetArrayPointer(u), N_VGetArrayPointer(u) + N_VGetLength(u), p->y->begin() + nd);
  p->full_values.resize(p->eqs->columns().size());
  // The algebraic rows do not depend on y' (cj multiplies the differential diagonal only).
  p->eqs->jacobian_values(p->y->data(), 0.0, p->full_values.data());
  sunindextype* ptr = SUNSparseMatrix_IndexPointers(J);
  sunindextype* idx = SUNSparseMatrix_IndexValues(J);
  double* v = SUNSparseMatrix_Data(J);
  for (std::size_t r = 0; r < p->row_ptr->size(); ++r) ptr[r] = (*p->row_ptr)[r];
  for (std::size_t k = 0; k < p->col->size(); ++k) {
    idx[k] = (*p->col)[k];
    v[k] = p->full_values[(*p->from)[k]];
  }
  return 0;
}

}  // namespace

NetworkFleetPlant::NetworkFleetPlant(const NetworkPlantEquations& eqs) : eqs_(eqs) {
  // The KCL block of the Jacobian: rows and columns >= nd, renumbered from 0.
  const long nd = eqs.num_differential();
  const auto& rp = eqs.row_offsets();
  const auto& cols = eqs.columns();
  sub_row_ptr_.push_back(0);
  for (long r = nd; r < eqs.size(); ++r) {
    for (long k = rp[r]; k < rp[r + 1]; ++k) {
      if (cols[k] < nd) continue;
      sub_col_.push_back(cols[k] - nd);
      sub_from_.push_back(k);
    }
    sub_row_ptr_.push_back(static_cast<long>(sub_col_.size()));
  }
}

std::vector<double> NetworkFleetPlant::plant_state(std::span<const double> y) const {
  std::vector<double> x;
  for (int i = 0; i < eqs_.num_agents(); ++i)
    for (const InverterSlot s : kPlantSlots) x.push_back(y[eqs_.state_index(i, s)]);
  return x;
}

std::vector<SetPoints> NetworkFleetPlant::set_points(std::span<const double> y) const {
  std::vector<SetPoints> sp;
  for (int i = 0; i < eqs_.num_agents(); ++i) {
    sp.push_back(
        {y[eqs_.state_index(i, kU)], y[eqs_.state_index(i, kQset)], y[eqs_.state_index(i, kPset)]});
  }
  return sp;
}

std::vector<double> NetworkFleetPlant::solve(std::span<const double> plant_state,
                                             std::span<const SetPoints> set_points) const {
  const int n = eqs_.num_agents();
  if (warm_.empty()) warm_ = eqs_.flat_state(std::vector<double>(static_cast<std::size_t>(n), 0.5));
  std::vector<double> y = warm_;
  for (int i = 0; i < n; ++i) {
    for (int s = 0; s < kFleetPlantStates; ++s)
      y[eqs_.state_index(i, kPlantSlots[s])] = plant_state[kFleetPlantStates * i + s];
    y[eqs_.state_index(i, kU)] = set_points[i].vn;
    y[eqs_.state_index(i, kQset)] = set_points[i].q;
    y[eqs_.state_index(i, kPset)] = set_points[i].p;
  }
  const int nd = eqs_.num_differential();
  const int m = eqs_.size() - nd;
  if (m == 0) return y;
  SUNContext raw = nullptr;
  if (SUNContext_Create(nullptr, &raw) != 0) return {};
  std::unique_ptr<std::remove_pointer_t<SUNContext>, SunContextDeleter> ctx(raw);
  std::vector<double> x(y.begin() + nd, y.end());
  std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter> u(
      N_VMake_Serial(m, x.data(), raw));
  std::unique_ptr<std::remove_pointer_t<N_Vector>, NVectorDeleter> scale(N_VNew_Serial(m, raw));
  std::unique_ptr<void, KinDeleter> mem(KINCreate(raw));
  std::unique_ptr<std::remove_pointer_t<SUNMatrix>, MatrixDeleter> jac(
      SUNSparseMatrix(m, m, static_cast<sunindextype>(sub_col_.size()), CSR_MAT, raw));
  if (!u || !scale || !mem || !jac) return {};
  std::unique_ptr<std::remove_pointer_t<SUNLinearSolver>, SolverDeleter> ls(
      SUNLinSol_KLU(u.get(), jac.get(), raw));
  if (!ls) return {};
  N_VConst(1.0, scale.get());
  KclProblem problem{&eqs_, &y, &sub_row_ptr_, &sub_col_, &sub_from_, {}};
  // Errors are results here (NaN measurements), never messages on stderr.
  KINSetErrHandlerFn(
      mem.get(), [](int, const char*, const char*, char*, void*) {}, nullptr);
  int flag = KINSetUserData(mem.get(), &problem);
  if (flag == 0) flag = KINInit(mem.get(), kcl_residual, u.get());
  if (flag == 0) flag = KINSetLinearSolver(mem.get(), ls.get(), jac.get());
  if (flag == 0) flag = KINSetJacFn(mem.get(), kcl_jacobian);
  if (flag == 0) flag = KINSetFuncNormTol(mem.get(), 0.1 * kKclTolerance);
  if (flag == 0) flag = KINSetMaxSetupCalls(mem.get(), 1);
  if (flag == 0) flag = KINSol(mem.get(), u.get(), KIN_LINESEARCH, scale.get(), scale.get());
  // The point decides, not the flag: a start already at the solution can end in a line-search
  // failure with a residual at rounding level.
  std::copy(x.begin(), x.end(), y.begin() + nd);
  std::vector<double> g(static_cast<std::size_t>(m));
  eqs_.kcl(y.data(), g.data());
  double worst = 0.0;
  for (const double v : g) worst = std::isfinite(v) ? std::max(worst, std::abs(v)) : INFINITY;
  if (flag < 0 && !(worst <= kKclTolerance)) return {};
  warm_ = y;
  return y;
}

void NetworkFleetPlant::measure(std::span<const double> plant_state,
                                std::span<const SetPoints> set_points,
                                std::span<Measurement> out) const {
  const std::vector<double> y = solve(plant_state, set_points);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  if (y.empty()) {
    for (Measurement& m : out) m = {nan, nan, nan, nan};
    return;
  }
  const NetworkSample s = eqs_.sample(y.data());
  for (int i = 0; i < eqs_.num_agents(); ++i) {
    out[i] = {s.agents[i].v, y[eqs_.state_index(i, kQf)], y[eqs_.state_index(i, kPf)],
              y[eqs_.state_index(i, kSoc)]};
  }
}

void NetworkFleetPlant::derivative(std::span<const double> plant_state,
                                   std::span<const SetPoints> set_points,
                                   std::span<double> out) const {
  const std::vector<double> y = solve(plant_state, set_points);
  if (y.empty()) {
    std::fill(out.begin(), out.end(), std::numeric_limits<double>::quiet_NaN());
    return;
  }
  std::vector<double> f(y.size(), 0.0);
  eqs_.rates(y.data(), f.data());
  for (int i = 0; i < eqs_.num_agents(); ++i)
    for (int s = 0; s < kFleetPlantStates; ++s)
      out[kFleetPlantStates * i + s] = f[eqs_.state_index(i, kPlantSlots[s])];
}

}  // namespace perron::network
