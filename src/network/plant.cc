// The network plant's equations (docs/theory.md section 10; plant.hpp).
#include "perron/network/plant.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <numbers>
#include <numeric>
#include <unordered_map>

#include "perron/error.hpp"
#include "perron/network/powerflow.hpp"

namespace perron::network {

namespace {

using cd = std::complex<double>;
constexpr cd kJ(0.0, 1.0);

// Records the pattern (first call) of the Jacobian as (row, col) pairs in push order.
struct PatternSink {
  std::vector<std::pair<long, long>> entries;
  void operator()(long r, long c, double) { entries.emplace_back(r, c); }
};
// Accumulates values into CSR storage through the recorded positions.
struct ValueSink {
  const std::vector<long>* position;
  double* values;
  std::size_t k = 0;
  void operator()(long, long, double v) { values[(*position)[k++]] += v; }
};

}  // namespace

void NetworkPlantOptions::validate() const {
  if (!(std::isfinite(k_frequency) && k_frequency > 0.0)) {
    throw InputError(fmt::format("frequency restoration gain must be positive (got {})",
                                 format_number(k_frequency)));
  }
  if (!(std::isfinite(k_frequency_consensus) && k_frequency_consensus >= 0.0)) {
    throw InputError(fmt::format("frequency consensus gain must be non-negative (got {})",
                                 format_number(k_frequency_consensus)));
  }
  if (!(priority_voltage >= 0.0 && priority_voltage <= 1.0)) {
    throw InputError(fmt::format("priority_voltage must be in [0, 1] (got {})",
                                 format_number(priority_voltage)));
  }
  if (!(std::isfinite(v_min) && std::isfinite(v_max) && 0.0 < v_min && v_min < v_max)) {
    throw InputError(
        fmt::format("set-point limits need 0 < v_min < v_max (got v_min = {}, "
                    "v_max = {})",
                    format_number(v_min), format_number(v_max)));
  }
}

namespace {
// Conditional integration (anti-windup): a knob at or beyond a limit stops integrating while its
// rate points further out, and moves freely as soon as the rate points back inside.
bool integrating(double x, double rate, double lo, double hi) {
  return !((x >= hi && rate > 0.0) || (x <= lo && rate < 0.0));
}
}  // namespace

// Everything the residual and the samples need at one state.
struct NetworkPlantEquations::Evaluation {
  std::vector<cd> v;       // per bus
  std::vector<cd> e;       // EMF phasor per agent
  std::vector<double> em;  // |E| per agent
  std::vector<cd> s;       // P + jQ per agent
  std::vector<double> omega;
  std::vector<Measurement> meas;
  // X = omega L (frequency_dependent_reactance, islanded): Y, the couplings and their
  // derivatives in omega_ref at the state; empty otherwise (the nominal y_rows_ apply).
  double omega_net = 1.0;
  std::vector<std::vector<cd>> yrow, dyrow;
  std::vector<cd> yc, dyc;
  cd Y(const std::vector<std::vector<Entry>>& nominal, int k, std::size_t pos) const {
    return yrow.empty() ? nominal[k][pos].y : yrow[k][pos];
  }
};

NetworkPlantEquations::NetworkPlantEquations(const Network& net, const ClosedLoopModel& model,
                                             const NetworkPlantOptions& options)
    : net_(&net), model_(&model), options_(options) {
  options_.validate();
  const std::string& src = net.source();
  frequency_dependent_ =
      net.frequency_dependent_reactance() && net.mode() == NetworkMode::kIslanded;
  n_ = model.num_agents();
  const int nb = net.num_buses();
  // Agents and inverters one to one, by id.
  std::unordered_map<std::string, int> inverter_by_agent;
  for (std::size_t k = 0; k < net.inverters().size(); ++k) {
    const Inverter& v = net.inverters()[k];
    const auto who = model.graph.find(v.agent);
    if (!who) {
      throw InputError(
          fmt::format("inverter {} belongs to no agent of the fleet", printable(v.agent)),
          v.where.file.empty() ? src : v.where.file, v.where.line);
    }
    inverter_by_agent[v.agent] = static_cast<int>(k);
  }
  inverter_of_.resize(static_cast<std::size_t>(n_));
  for (int i = 0; i < n_; ++i) {
    const auto it = inverter_by_agent.find(model.graph.id(i));
    if (it == inverter_by_agent.end()) {
      throw InputError(
          fmt::format("agent {} has no inverter in the network", printable(model.graph.id(i))),
          src);
    }
    inverter_of_[i] = it->second;
    const Inverter& v = net.inverters()[it->second];
    const std::string name = fmt::format("inverter {}", printable(v.agent));
    const auto fail = [&](const std::string& what) {
      throw InputError(name + ": " + what, v.where.file.empty() ? src : v.where.file, v.where.line);
    };
    if (!(std::isfinite(v.filter_cutoff) && v.filter_cutoff > 0.0))
      fail(fmt::format("filter_cutoff must be positive (got {})", format_number(v.filter_cutoff)));
    if (!(std::isfinite(v.capacity_kwh) && v.capacity_kwh > 0.0))
      fail(fmt::format("capacity_kwh must be positive (got {})", format_number(v.capacity_kwh)));
    if (!(std::isfinite(v.efficiency) && v.efficiency > 0.0 && v.efficiency <= 1.0))
      fail(fmt::format("efficiency must be in (0, 1] (got {})", format_number(v.efficiency)));
  }
  omega_0_ = 2.0 * std::numbers::pi * net.frequency_hz();
  s_base_kw_ = 1e3 * net.base_mva();
  const bool grid = net.mode() == NetworkMode::kGridConnected;
  if (!grid) {
    const auto first = model.graph.find(net.inverters().front().agent);
    reference_agent_ = static_cast<int>(*first);
  } else {
    slack_voltage_ = std::polar(net.slack_vm(), net.slack_va_deg() * std::numbers::pi / 180.0);
  }
  unknown_of_bus_.assign(static_cast<std::size_t>(nb), -1);
  for (int k = 0; k < nb; ++k) {
    if (grid && k == net.slack()) continue;
    unknown_of_bus_[k] = num_unknown_buses_++;
  }
  // Bus admittance: pi-model lines, plus each coupling admittance on its bus's diagonal.
  std::vector<std::map<int, cd>> rows(static_cast<std::size_t>(nb));
  for (int k = 0; k < nb; ++k) rows[k][k] = 0.0;
  for (const Line& l : net.lines()) {
    const cd y = 1.0 / cd(l.r, l.x), hb(0.0, 0.5 * l.b);
    rows[l.from][l.from] += y + hb;
    rows[l.to][l.to] += y + hb;
    rows[l.from][l.to] -= y;
    rows[l.to][l.from] -= y;
  }
  agents_at_bus_.resize(static_cast<std::size_t>(nb));
  for (int i = 0; i < n_; ++i) {
    const Inverter& v = net.inverters()[inverter_of_[i]];
    coupling_.push_back({v.bus, 1.0 / cd(v.r, v.x)});
    rows[v.bus][v.bus] += coupling_.back().y;
    agents_at_bus_[v.bus].push_back(i);
  }
  y_rows_.resize(static_cast<std::size_t>(nb));
  for (int k = 0; k < nb; ++k)
    for (const auto& [c, y] : rows[k]) y_rows_[k].push_back({c, y});
  // Where each line and coupling sits in y_rows_, to rebuild Y at another frequency.
  const auto position = [&](int row, int col) {
    const auto& r = y_rows_[row];
    const auto it =
        std::lower_bound(r.begin(), r.end(), col, [](const Entry& e, int c) { return e.col < c; });
    return static_cast<int>(it - r.begin());
  };
  for (const Line& l : net.lines()) {
    branches_.push_back({l.from, l.to, l.r, l.x, l.b, position(l.from, l.from),
                         position(l.to, l.to), position(l.from, l.to), position(l.to, l.from)});
  }
  for (int i = 0; i < n_; ++i) {
    const Inverter& v = net.inverters()[inverter_of_[i]];
    coupling_diag_.push_back(position(v.bus, v.bus));
  }
  // ZIP load currents I = a V + b V/|V| + c V/|V|^2 (theory 10.2).
  load_a_.assign(static_cast<std::size_t>(nb), 0.0);
  load_b_ = load_a_;
  load_c_ = load_a_;
  for (const Load& d : net.loads()) {
    const ZipFractions fp = Network::p_fractions(d), fq = Network::q_fractions(d);
    load_a_[d.bus] += cd(d.p * fp.z, -d.q * fq.z);
    load_b_[d.bus] += cd(d.p * fp.i, -d.q * fq.i);
    load_c_[d.bus] += cd(d.p * fp.p, -d.q * fq.p);
  }
  references_ = model_references(model);
  // The law's coefficients, read off secondary_rates by unit inputs (it is affine).
  law_.resize(static_cast<std::size_t>(n_));
  for (int i = 0; i < n_; ++i) {
    const AgentParameters& a = model.agents[i];
    const auto rate = [&](const Measurement& m, const NeighbourAverages& avg) {
      const SetPointRates r = secondary_rates(a, model.gains, m, avg);
      return std::array<double, 3>{r.vn, r.q, r.p};
    };
    const Measurement m0{0.0, 0.0, 0.0, 0.0};
    const NeighbourAverages a0{};
    const auto base = rate(m0, a0);
    for (int in = 0; in < 4; ++in) {
      Measurement m = m0;
      NeighbourAverages avg = a0;
      (in == 0 ? m.v : in == 1 ? m.q : in == 2 ? m.p : m.soc) = 1.0;
      (in == 0 ? avg.v : in == 1 ? avg.q : in == 2 ? avg.p : avg.ed) = 1.0;
      const auto r_own = rate(m, a0), r_avg = rate(m0, avg);
      for (int out = 0; out < 3; ++out) {
        law_[i].own[in][out] = r_own[out] - base[out];
        law_[i].avg[in][out] = r_avg[out] - base[out];
      }
    }
  }
  // Jacobian pattern: one assemble() pass records the pushes; CSR positions follow.
  const std::vector<double> y0 = flat_state(std::vector<double>(static_cast<std::size_t>(n_), 0.5));
  PatternSink pattern;
  assemble(y0.data(), 1.0, pattern);
  const long m = size();
  std::vector<std::vector<long>> cols(static_cast<std::size_t>(m));
  for (const auto& [r, c] : pattern.entries) cols[r].push_back(c);
  row_ptr_.assign(static_cast<std::size_t>(m) + 1, 0);
  for (long r = 0; r < m; ++r) {
    auto& c = cols[r];
    std::sort(c.begin(), c.end());
    c.erase(std::unique(c.begin(), c.end()), c.end());
    row_ptr_[r + 1] = row_ptr_[r] + static_cast<long>(c.size());
    col_.insert(col_.end(), c.begin(), c.end());
  }
  triplet_position_.reserve(pattern.entries.size());
  for (const auto& [r, c] : pattern.entries) {
    const auto begin = col_.begin() + row_ptr_[r], end = col_.begin() + row_ptr_[r + 1];
    triplet_position_.push_back(static_cast<long>(std::lower_bound(begin, end, c) - col_.begin()));
  }
}

int NetworkPlantEquations::bus_index(int bus) const {
  const int u = unknown_of_bus_[bus];
  return u < 0 ? -1 : num_differential() + 2 * u;
}

cd NetworkPlantEquations::bus_voltage(const double* y, int bus) const {
  const int at = bus_index(bus);
  return at < 0 ? slack_voltage_ : cd(y[at], y[at + 1]);
}

double NetworkPlantEquations::reference_frequency(const double* y) const {
  if (reference_agent_ < 0) return 1.0;
  const int i = reference_agent_;
  const Inverter& v = net_->inverters()[inverter_of_[i]];
  const double* s = y + state_index(i, kDelta);
  return 1.0 - v.droop_p * (s[kPf] - s[kPset] - s[kRho]);
}

std::vector<double> NetworkPlantEquations::differential_ids() const {
  std::vector<double> id(static_cast<std::size_t>(size()), 0.0);
  std::fill(id.begin(), id.begin() + num_differential(), 1.0);
  return id;
}

std::vector<double> NetworkPlantEquations::flat_state(std::span<const double> soc) const {
  std::vector<double> y(static_cast<std::size_t>(size()), 0.0);
  for (int i = 0; i < n_; ++i) {
    const Inverter& v = net_->inverters()[inverter_of_[i]];
    double* s = y.data() + state_index(i, kDelta);
    s[kSoc] = soc[i];
    s[kU] = v.v_set;
    s[kQset] = v.q_set;
    s[kPset] = v.p_set;
  }
  const cd flat = net_->mode() == NetworkMode::kGridConnected ? slack_voltage_ : cd(1.0, 0.0);
  for (int k = 0; k < net_->num_buses(); ++k) {
    const int at = bus_index(k);
    if (at < 0) continue;
    y[at] = flat.real();
    y[at + 1] = flat.imag();
  }
  return y;
}

std::vector<double> NetworkPlantEquations::initial_state(std::span<const double> soc,
                                                         bool* from_power_flow) const {
  std::vector<double> y = flat_state(soc);
  const PowerFlowResult pf = solve_power_flow(*net_);
  if (from_power_flow) *from_power_flow = pf.converged;
  if (!pf.converged) return y;
  const double deg = std::numbers::pi / 180.0;
  for (int i = 0; i < n_; ++i) {
    const InverterOutput& o = pf.inverters[inverter_of_[i]];
    double* s = y.data() + state_index(i, kDelta);
    s[kDelta] = o.internal_angle_deg * deg;
    s[kPf] = o.p_pu;
    s[kQf] = o.q_pu;
  }
  for (int k = 0; k < net_->num_buses(); ++k) {
    const int at = bus_index(k);
    if (at < 0) continue;
    const cd v = std::polar(pf.buses[k].vm_pu, pf.buses[k].va_deg * deg);
    y[at] = v.real();
    y[at + 1] = v.imag();
  }
  return y;
}

void NetworkPlantEquations::evaluate(const double* y, Evaluation& ev) const {
  const int nb = net_->num_buses();
  ev.v.resize(static_cast<std::size_t>(nb));
  for (int k = 0; k < nb; ++k) ev.v[k] = bus_voltage(y, k);
  ev.e.resize(static_cast<std::size_t>(n_));
  ev.em.resize(static_cast<std::size_t>(n_));
  ev.s.resize(static_cast<std::size_t>(n_));
  ev.omega.resize(static_cast<std::size_t>(n_));
  ev.meas.resize(static_cast<std::size_t>(n_));
  ev.yc.resize(static_cast<std::size_t>(n_));
  ev.dyc.assign(static_cast<std::size_t>(n_), 0.0);
  for (int i = 0; i < n_; ++i) ev.yc[i] = coupling_[i].y;
  if (frequency_dependent_) {
    // z = r + j omega x, shunt j omega b / 2: y(omega) = 1 / z, dy/domega = -j x y^2.
    const double w = reference_frequency(y);
    ev.omega_net = w;
    ev.yrow.resize(y_rows_.size());
    ev.dyrow.resize(y_rows_.size());
    for (std::size_t k = 0; k < y_rows_.size(); ++k) {
      ev.yrow[k].assign(y_rows_[k].size(), 0.0);
      ev.dyrow[k].assign(y_rows_[k].size(), 0.0);
    }
    for (const Branch& b : branches_) {
      const cd yb = 1.0 / cd(b.r, w * b.x), dyb = -kJ * b.x * yb * yb;
      const cd hb(0.0, 0.5 * w * b.b), dhb(0.0, 0.5 * b.b);
      ev.yrow[b.from][b.ff] += yb + hb, ev.dyrow[b.from][b.ff] += dyb + dhb;
      ev.yrow[b.to][b.tt] += yb + hb, ev.dyrow[b.to][b.tt] += dyb + dhb;
      ev.yrow[b.from][b.ft] -= yb, ev.dyrow[b.from][b.ft] -= dyb;
      ev.yrow[b.to][b.tf] -= yb, ev.dyrow[b.to][b.tf] -= dyb;
    }
    for (int i = 0; i < n_; ++i) {
      const Inverter& inv = net_->inverters()[inverter_of_[i]];
      ev.yc[i] = 1.0 / cd(inv.r, w * inv.x);
      ev.dyc[i] = -kJ * inv.x * ev.yc[i] * ev.yc[i];
      const int bus = coupling_[i].bus;
      ev.yrow[bus][coupling_diag_[i]] += ev.yc[i];
      ev.dyrow[bus][coupling_diag_[i]] += ev.dyc[i];
    }
  }
  for (int i = 0; i < n_; ++i) {
    const Inverter& inv = net_->inverters()[inverter_of_[i]];
    const double* s = y + state_index(i, kDelta);
    ev.em[i] = s[kU] - inv.droop_q * (s[kQf] - s[kQset]);
    ev.e[i] = std::polar(1.0, s[kDelta]) * ev.em[i];
    const Coupling& c = coupling_[i];
    ev.s[i] = ev.e[i] * std::conj(ev.yc[i] * (ev.e[i] - ev.v[c.bus]));
    ev.omega[i] = 1.0 - inv.droop_p * (s[kPf] - s[kPset] - s[kRho]);
    ev.meas[i] = Measurement{std::abs(ev.v[c.bus]), s[kQf], s[kPf], s[kSoc]};
  }
}

double NetworkPlantEquations::rating_pu(int agent) const {
  const Inverter& inv = net_->inverters()[inverter_of_[agent]];
  if (!options_.setpoint_limits || !(inv.rating_va > 0.0))
    return std::numeric_limits<double>::infinity();
  return inv.rating_va / (1e6 * net_->base_mva());
}

void NetworkPlantEquations::rates(const double* y, double* f) const { rates_impl(y, f, nullptr); }

void NetworkPlantEquations::rates_impl(const double* y, double* f, double* raw) const {
  Evaluation ev;
  evaluate(y, ev);
  const double omega_ref = reference_frequency(y);
  const ClosedLoopModel& model = *model_;
  std::vector<AgentMessage> messages(static_cast<std::size_t>(n_));
  if (options_.secondary) {
    for (int j = 0; j < n_; ++j)
      messages[j] = make_message(model.agents[j], model.gains, ev.meas[j]);
  }
  const auto offsets = model.graph.row_offsets();
  const auto neighbours = model.graph.in_neighbours();
  std::vector<AgentMessage> received;
  for (int i = 0; i < n_; ++i) {
    const Inverter& inv = net_->inverters()[inverter_of_[i]];
    const double* s = y + state_index(i, kDelta);
    double* d = f + state_index(i, kDelta);
    const double p = ev.s[i].real(), q = ev.s[i].imag();
    d[kDelta] = omega_0_ * (ev.omega[i] - omega_ref);
    d[kPf] = inv.filter_cutoff * (p - s[kPf]);
    d[kQf] = inv.filter_cutoff * (q - s[kQf]);
    const double cells = p > 0.0 ? p / inv.efficiency : p * inv.efficiency;
    d[kSoc] = -s_base_kw_ * cells / (3600.0 * inv.capacity_kwh);
    d[kU] = d[kQset] = d[kPset] = d[kRho] = 0.0;
    if (!options_.secondary) continue;
    const auto b = static_cast<std::size_t>(offsets[i]),
               e = static_cast<std::size_t>(offsets[i + 1]);
    received.clear();
    for (std::size_t k = b; k < e; ++k) received.push_back(messages[neighbours[k]]);
    const auto span = [&](const std::vector<double>& w) {
      return std::span<const double>(w).subspan(b, e - b);
    };
    AgentParameters a = model.agents[i];
    a.reference = references_[i];
    const NeighbourAverages avg =
        accumulate_messages(received, span(model.scaled_voltage), span(model.scaled_reactive),
                            span(model.scaled_power));
    const SetPointRates r = secondary_rates(a, model.gains, ev.meas[i], avg);
    // One integrator per knob (theory 10.4): |E| = u - n (Qf - q_set) has the single offset u,
    // moved by the priority-weighted errors of the two objectives (w = priority_voltage):
    //   u' = 2 [w u_V + (1 - w) (KQ + n) u_Q],  u_V = r_vn - KQ r_q,  u_Q = r_q,
    // so w = 1/2 gives u' = r_vn + n r_q, the rate of the old sum Vn + n q_set: the same
    // compromise, now an equilibrium of the states (u' = 0 there).
    const double w = options_.priority_voltage, kq = model.agents[i].droop_q;
    const double du = 2.0 * (w * r.vn + ((1.0 - w) * (kq + inv.droop_q) - w * kq) * r.q);
    const double dp = r.p;
    if (raw) raw[2 * i] = du, raw[2 * i + 1] = dp;
    const bool lim = options_.setpoint_limits;
    const double pmax = rating_pu(i);
    d[kU] = !lim || integrating(s[kU], du, options_.v_min, options_.v_max) ? du : 0.0;
    d[kPset] = integrating(s[kPset], dp, -pmax, pmax) ? dp : 0.0;
    if (options_.frequency_restoration) {
      double consensus = 0.0;
      for (std::size_t k = b; k < e; ++k)
        consensus += s[kRho] - y[state_index(static_cast<int>(neighbours[k]), kRho)];
      d[kRho] = options_.k_frequency * (1.0 - ev.omega[i]) / inv.droop_p -
                options_.k_frequency_consensus * consensus;
    }
  }
}

void NetworkPlantEquations::kcl(const double* y, double* g) const {
  Evaluation ev;
  evaluate(y, ev);
  for (int k = 0; k < net_->num_buses(); ++k) {
    const int u = unknown_of_bus_[k];
    if (u < 0) continue;
    cd i_k = 0.0;
    for (std::size_t pos = 0; pos < y_rows_[k].size(); ++pos)
      i_k += ev.Y(y_rows_, k, pos) * ev.v[y_rows_[k][pos].col];
    for (const int a : agents_at_bus_[k]) i_k -= ev.yc[a] * ev.e[a];
    const cd v = ev.v[k];
    const double vm = std::abs(v);
    i_k += load_a_[k] * v + load_b_[k] * v / vm + load_c_[k] * v / (vm * vm);
    g[2 * u] = i_k.real();
    g[2 * u + 1] = i_k.imag();
  }
}

void NetworkPlantEquations::residual(const double* y, const double* yp, double* F) const {
  rates(y, F);
  const int nd = num_differential();
  for (int r = 0; r < nd; ++r) F[r] = yp[r] - F[r];
  kcl(y, F + nd);
}

// dF/dy + cj dF/dy', pushed entry by entry in an order and count that depend on the structure
// only (never on values), so that the recorded CSR positions stay valid.
template <class Sink>
void NetworkPlantEquations::assemble(const double* y, double cj, Sink& add) const {
  Evaluation ev;
  evaluate(y, ev);
  const ClosedLoopModel& model = *model_;
  const int nd = num_differential();
  const bool islanded = reference_agent_ >= 0;
  const auto offsets = model.graph.row_offsets();
  const auto neighbours = model.graph.in_neighbours();
  // Which knobs integrate (1) or sit at a limit (0): the rates before and after the limits.
  std::vector<double> active(2 * static_cast<std::size_t>(n_), 1.0);
  if (options_.secondary && options_.setpoint_limits) {
    std::vector<double> f(static_cast<std::size_t>(size())), raw(active.size());
    rates_impl(y, f.data(), raw.data());
    for (int i = 0; i < n_; ++i) {
      active[2 * i] = f[state_index(i, kU)] == raw[2 * i] ? 1.0 : 0.0;
      active[2 * i + 1] = f[state_index(i, kPset)] == raw[2 * i + 1] ? 1.0 : 0.0;
    }
  }
  // Adds coefficient c (complex: Re to row r, Im to row r + 1)... helpers below.
  for (int i = 0; i < n_; ++i) {
    const Inverter& inv = net_->inverters()[inverter_of_[i]];
    const double* s = y + state_index(i, kDelta);
    const long row = state_index(i, kDelta);
    const auto col = [&](int agent, InverterSlot slot) -> long { return state_index(agent, slot); };
    for (int k = 0; k < kInverterStates; ++k) add(row + k, row + k, cj);
    // omega_i = 1 - m (Pf - p_set - rho): d omega / d(Pf, p_set, rho) = (-m, m, m).
    const double m = inv.droop_p;
    add(row + kDelta, col(i, kPf), omega_0_ * m);
    add(row + kDelta, col(i, kPset), -omega_0_ * m);
    add(row + kDelta, col(i, kRho), -omega_0_ * m);
    if (islanded) {
      const Inverter& ref = net_->inverters()[inverter_of_[reference_agent_]];
      const double mr = ref.droop_p;
      add(row + kDelta, col(reference_agent_, kPf), -omega_0_ * mr);
      add(row + kDelta, col(reference_agent_, kPset), omega_0_ * mr);
      add(row + kDelta, col(reference_agent_, kRho), omega_0_ * mr);
    }
    // S = conj(y) (|E|^2 - E conj(V)), E = Em e^{j delta}, Em = Vn - n (Qf - q_set).
    const Coupling& c = coupling_[i];
    const cd yb = std::conj(ev.yc[i]), e = ev.e[i], v = ev.v[c.bus];
    const cd u = std::polar(1.0, s[kDelta]);
    const cd ds_dem = yb * (2.0 * ev.em[i] - u * std::conj(v));
    const cd ds_ddelta = -yb * (kJ * e * std::conj(v));
    const cd ds_de = -yb * e, ds_df = kJ * yb * e;
    const int vb = bus_index(c.bus);
    const double n = inv.droop_q;
    const double p = ev.s[i].real();
    const double soc_scale = s_base_kw_ / (3600.0 * inv.capacity_kwh) *
                             (p > 0.0 ? 1.0 / inv.efficiency : inv.efficiency);
    // Rows Pf (-wc dP), Qf (-wc dQ) and SoC (+soc_scale dP) in the columns P and Q depend on.
    const auto power_rows = [&](long column, cd ds) {
      add(row + kPf, column, -inv.filter_cutoff * ds.real());
      add(row + kQf, column, -inv.filter_cutoff * ds.imag());
      add(row + kSoc, column, soc_scale * ds.real());
    };
    power_rows(col(i, kDelta), ds_ddelta);
    power_rows(col(i, kU), ds_dem);
    power_rows(col(i, kQf), -n * ds_dem);
    power_rows(col(i, kQset), n * ds_dem);
    if (vb >= 0) {
      power_rows(vb, ds_de);
      power_rows(vb + 1, ds_df);
    }
    add(row + kPf, col(i, kPf), inv.filter_cutoff);
    add(row + kQf, col(i, kQf), inv.filter_cutoff);
    if (frequency_dependent_) {
      // dS/domega = E conj(dy (E - V)), omega = omega_ref through the reference agent.
      const cd ds_dw = e * std::conj(ev.dyc[i] * (e - v));
      const double mr = net_->inverters()[inverter_of_[reference_agent_]].droop_p;
      power_rows(col(reference_agent_, kPf), -mr * ds_dw);
      power_rows(col(reference_agent_, kPset), mr * ds_dw);
      power_rows(col(reference_agent_, kRho), mr * ds_dw);
    }
    if (!options_.secondary) continue;
    // The law (affine): rows u and p_set get -d rates; a knob held at its limit has rate 0
    // (the entries stay in the pattern with value 0).
    const LawCoefficients& L = law_[i];
    const double pw = options_.priority_voltage, kq = model.agents[i].droop_q;
    const double wv = 2.0 * pw, wq = 2.0 * ((1.0 - pw) * (kq + n) - pw * kq);
    const double au = active[2 * i], ap = active[2 * i + 1];
    const auto law_rows = [&](long column, const double* coef, double scale) {
      add(row + kU, column, -scale * au * (wv * coef[0] + wq * coef[1]));
      add(row + kPset, column, -scale * ap * coef[2]);
    };
    // |V| at the agent's bus: d|V|/de = e/|V|, d|V|/df = f/|V|.
    const auto voltage_columns = [&](int agent, const double* coef, double scale) {
      const int at = bus_index(coupling_[agent].bus);
      if (at < 0) return;
      const cd va = ev.v[coupling_[agent].bus];
      const double vm = std::abs(va);
      law_rows(at, coef, scale * va.real() / vm);
      law_rows(at + 1, coef, scale * va.imag() / vm);
    };
    voltage_columns(i, L.own[0], 1.0);
    law_rows(col(i, kQf), L.own[1], 1.0);
    law_rows(col(i, kPf), L.own[2], 1.0);
    law_rows(col(i, kSoc), L.own[3], 1.0);
    for (long k = offsets[i]; k < offsets[i + 1]; ++k) {
      const int j = static_cast<int>(neighbours[k]);
      voltage_columns(j, L.avg[0], model.scaled_voltage[k]);
      law_rows(col(j, kQf), L.avg[1], model.scaled_reactive[k]);
      law_rows(col(j, kPf), L.avg[2], model.scaled_power[k]);
      // Ed_j = (E0 - SoC_j) / KP_j.
      law_rows(col(j, kSoc), L.avg[3], -model.scaled_power[k] / model.agents[j].inv_capacity);
    }
    if (options_.frequency_restoration) {
      // rho' = k_f (1 - omega) / m - k_c sum (rho_i - rho_j).
      const double kf = options_.k_frequency, kc = options_.k_frequency_consensus;
      add(row + kRho, col(i, kPf), -kf);
      add(row + kRho, col(i, kPset), kf);
      add(row + kRho, col(i, kRho), kf + kc * static_cast<double>(offsets[i + 1] - offsets[i]));
      for (long k = offsets[i]; k < offsets[i + 1]; ++k)
        add(row + kRho, col(static_cast<int>(neighbours[k]), kRho), -kc);
    }
  }
  // KCL rows: d/dV_j of Y_kj V_j, d/d(inverter) of -y E, d/dV_k of the load current.
  for (int k = 0; k < net_->num_buses(); ++k) {
    const int u = unknown_of_bus_[k];
    if (u < 0) continue;
    const long row = nd + 2L * u;
    const auto complex_column = [&](long column, cd dc) {
      add(row, column, dc.real());
      add(row + 1, column, dc.imag());
    };
    cd di_dw = 0.0;  // d/domega_ref of the KCL row (frequency-dependent reactances)
    for (std::size_t pos = 0; pos < y_rows_[k].size(); ++pos) {
      const Entry& en = y_rows_[k][pos];
      if (frequency_dependent_) di_dw += ev.dyrow[k][pos] * ev.v[en.col];
      const int at = bus_index(en.col);
      if (at < 0) continue;
      const cd yv = ev.Y(y_rows_, k, pos);
      complex_column(at, yv);           // d/de_j: Y
      complex_column(at + 1, kJ * yv);  // d/df_j: j Y
    }
    for (const int a : agents_at_bus_[k]) {
      const Inverter& inv = net_->inverters()[inverter_of_[a]];
      const double* s = y + state_index(a, kDelta);
      const cd yc = ev.yc[a];
      if (frequency_dependent_) di_dw -= ev.dyc[a] * ev.e[a];
      const cd u_a = std::polar(1.0, s[kDelta]);
      complex_column(state_index(a, kDelta), -yc * kJ * ev.e[a]);
      complex_column(state_index(a, kU), -yc * u_a);
      complex_column(state_index(a, kQf), yc * u_a * inv.droop_q);
      complex_column(state_index(a, kQset), -yc * u_a * inv.droop_q);
    }
    // d/dx of V/|V|^alpha: |V|^-alpha dx - alpha x_comp V |V|^-(alpha+2), x = e or f.
    const cd v = ev.v[k];
    const double r2 = std::norm(v), r = std::sqrt(r2);
    const auto d_scaled = [&](double alpha, cd dir, double comp) {
      return dir * std::pow(r, -alpha) - alpha * comp * v * std::pow(r, -alpha - 2.0);
    };
    const int at = bus_index(k);
    const cd de = load_a_[k] + load_b_[k] * d_scaled(1.0, 1.0, v.real()) +
                  load_c_[k] * d_scaled(2.0, 1.0, v.real());
    const cd df = load_a_[k] * kJ + load_b_[k] * d_scaled(1.0, kJ, v.imag()) +
                  load_c_[k] * d_scaled(2.0, kJ, v.imag());
    complex_column(at, de);
    complex_column(at + 1, df);
    if (frequency_dependent_) {
      const double mr = net_->inverters()[inverter_of_[reference_agent_]].droop_p;
      complex_column(state_index(reference_agent_, kPf), -mr * di_dw);
      complex_column(state_index(reference_agent_, kPset), mr * di_dw);
      complex_column(state_index(reference_agent_, kRho), mr * di_dw);
    }
  }
}

void NetworkPlantEquations::jacobian_values(const double* y, double cj, double* values) const {
  std::fill(values, values + col_.size(), 0.0);
  ValueSink sink{&triplet_position_, values};
  assemble(y, cj, sink);
}

NetworkSample NetworkPlantEquations::sample(const double* y) const {
  Evaluation ev;
  evaluate(y, ev);
  NetworkSample out;
  out.agents.resize(static_cast<std::size_t>(n_));
  double inverter_p = 0.0;
  for (int i = 0; i < n_; ++i) {
    out.agents[i] = {ev.meas[i].v, ev.s[i].real(), ev.s[i].imag(), ev.omega[i], ev.em[i]};
    inverter_p += ev.s[i].real();
  }
  // Losses from the branch currents at both ends (pi model), couplings included.
  cd loss = 0.0;
  for (const Line& l : net_->lines()) {
    const double w = ev.omega_net;
    const cd y = 1.0 / cd(l.r, w * l.x), hb(0.0, 0.5 * w * l.b);
    const cd vf = ev.v[l.from], vt = ev.v[l.to];
    loss += vf * std::conj(y * (vf - vt) + hb * vf) + vt * std::conj(y * (vt - vf) + hb * vt);
  }
  for (int i = 0; i < n_; ++i) {
    const cd ee = ev.e[i], vb = ev.v[coupling_[i].bus];
    const cd ic = ev.yc[i] * (ee - vb);
    loss += ee * std::conj(ic) - vb * std::conj(ic);
  }
  // Loads: S = conj(a) |V|^2 + conj(b) |V| + conj(c) (theory 10.2).
  cd load = 0.0;
  for (int k = 0; k < net_->num_buses(); ++k) {
    const double vm = std::abs(ev.v[k]);
    load += std::conj(load_a_[k]) * vm * vm + std::conj(load_b_[k]) * vm + std::conj(load_c_[k]);
  }
  cd slack = 0.0;
  if (net_->mode() == NetworkMode::kGridConnected) {
    const int k = net_->slack();
    cd i_k = 0.0;
    for (std::size_t pos = 0; pos < y_rows_[k].size(); ++pos)
      i_k += ev.Y(y_rows_, k, pos) * ev.v[y_rows_[k][pos].col];
    for (const int a : agents_at_bus_[k]) i_k -= ev.yc[a] * ev.e[a];
    const cd v = ev.v[k];
    const double vm = std::abs(v);
    i_k += load_a_[k] * v + load_b_[k] * v / vm + load_c_[k] * v / (vm * vm);
    slack = v * std::conj(i_k);
  }
  out.losses_p = loss.real();
  out.losses_q = loss.imag();
  out.load_p = load.real();
  out.load_q = load.imag();
  out.slack_p = slack.real();
  out.slack_q = slack.imag();
  out.balance_error = inverter_p + slack.real() - load.real() - loss.real();
  std::vector<double> g(static_cast<std::size_t>(2 * num_unknown_buses_));
  kcl(y, g.data());
  for (const double x : g) out.max_kcl_residual = std::max(out.max_kcl_residual, std::abs(x));
  return out;
}

void NetworkPlantEquations::add_load(int agent, double dp, double dq) {
  // Constant power: I = conj(S) / conj(V) = (dp - j dq) V / |V|^2, the c coefficient.
  load_c_[coupling_[agent].bus] += cd(dp, -dq);
}

void NetworkPlantEquations::set_reference(int agent, double reference) {
  references_[agent] = reference;
}

}  // namespace perron::network
