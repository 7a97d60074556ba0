#include "perron/network/network.hpp"

#include <fmt/core.h>

#include <cmath>
#include <queue>

#include "perron/error.hpp"

namespace perron::network {

namespace {

// An InputError located at `where`, or at the network's source file when `where` is empty.
[[noreturn]] void fail(const std::string& message, const SourceLocation& where,
                       const std::string& source) {
  if (!where.file.empty()) throw InputError(message, where.file, where.line);
  throw InputError(message, source);
}

std::string line_name(const NetworkSpec& s, std::size_t k) {
  const Line& l = s.lines[k];
  const auto id = [&](int b) {
    return b >= 0 && b < static_cast<int>(s.buses.size()) ? printable(s.buses[b].id)
                                                          : std::to_string(b);
  };
  return fmt::format("line {} ({} -> {})", k + 1, id(l.from), id(l.to));
}

bool fractions_ok(const ZipFractions& f) {
  return std::isfinite(f.z) && std::isfinite(f.i) && std::isfinite(f.p) &&
         std::abs(f.z + f.i + f.p - 1.0) <= 1e-9;
}

}  // namespace

namespace {

// The (z, i, p) fractions of a load model; `zip` is the load's own for a ZIP load.
ZipFractions fractions(LoadModel model, const ZipFractions& zip) {
  switch (model) {
    case LoadModel::kPower:
      return {0.0, 0.0, 1.0};
    case LoadModel::kImpedance:
      return {1.0, 0.0, 0.0};
    case LoadModel::kZip:
      return zip;
  }
  return {0.0, 0.0, 1.0};
}

}  // namespace

ZipFractions Network::p_fractions(const Load& load) { return fractions(load.model, load.zip_p); }
ZipFractions Network::q_fractions(const Load& load) { return fractions(load.model, load.zip_q); }

Network::Network(NetworkSpec spec) : spec_(std::move(spec)) {
  const auto& src = spec_.source;
  if (!(std::isfinite(spec_.base_mva) && spec_.base_mva > 0.0)) {
    throw InputError(fmt::format("base power must be positive (got {} MVA)", spec_.base_mva), src);
  }
  if (!(std::isfinite(spec_.frequency_hz) && spec_.frequency_hz > 0.0)) {
    throw InputError(fmt::format("frequency must be positive (got {} Hz)", spec_.frequency_hz),
                     src);
  }
  if (spec_.buses.empty()) throw InputError("the network has no bus", src);
  const int n = num_buses();
  for (int i = 0; i < n; ++i) {
    const Bus& b = spec_.buses[i];
    if (b.id.empty()) fail(fmt::format("bus {} has an empty id", i + 1), b.where, src);
    if (!index_.emplace(b.id, i).second) {
      fail(fmt::format("bus {} appears twice", printable(b.id)), b.where, src);
    }
    if (!(std::isfinite(b.base_kv) && b.base_kv > 0.0)) {
      fail(fmt::format("bus {}: base voltage must be positive (got {} kV)", printable(b.id),
                       b.base_kv),
           b.where, src);
    }
  }
  std::vector<std::vector<int>> adjacent(static_cast<std::size_t>(n));
  for (std::size_t k = 0; k < spec_.lines.size(); ++k) {
    const Line& l = spec_.lines[k];
    if (l.from < 0 || l.from >= n || l.to < 0 || l.to >= n) {
      fail(fmt::format("{} ends at an unknown bus", line_name(spec_, k)), l.where, src);
    }
    if (l.from == l.to) {
      fail(fmt::format("{} connects a bus to itself", line_name(spec_, k)), l.where, src);
    }
    if (!std::isfinite(l.r) || !std::isfinite(l.x) || !std::isfinite(l.b)) {
      fail(fmt::format("{}: impedance is not finite", line_name(spec_, k)), l.where, src);
    }
    // A negative R is not a passive line; R = X = 0 makes the admittance 1/(R + jX) infinite.
    if (l.r < 0.0 || l.x < 0.0) {
      fail(fmt::format("{}: negative impedance r = {}, x = {}", line_name(spec_, k), l.r, l.x),
           l.where, src);
    }
    if (l.r == 0.0 && l.x == 0.0) {
      fail(fmt::format("{}: zero impedance (r = x = 0)", line_name(spec_, k)), l.where, src);
    }
    adjacent[l.from].push_back(l.to);
    adjacent[l.to].push_back(l.from);
  }
  for (std::size_t k = 0; k < spec_.loads.size(); ++k) {
    const Load& d = spec_.loads[k];
    if (d.bus < 0 || d.bus >= n) {
      fail(fmt::format("load {} is on an unknown bus", k + 1), d.where, src);
    }
    if (!std::isfinite(d.p) || !std::isfinite(d.q)) {
      fail(fmt::format("load at bus {}: power is not finite", printable(spec_.buses[d.bus].id)),
           d.where, src);
    }
    if (d.model == LoadModel::kZip && (!fractions_ok(d.zip_p) || !fractions_ok(d.zip_q))) {
      fail(fmt::format("load at bus {}: ZIP fractions must be finite and sum to 1",
                       printable(spec_.buses[d.bus].id)),
           d.where, src);
    }
  }
  std::unordered_map<std::string, int> agents;
  for (std::size_t k = 0; k < spec_.inverters.size(); ++k) {
    const Inverter& v = spec_.inverters[k];
    const std::string name = v.agent.empty() ? fmt::format("inverter {}", k + 1)
                                             : fmt::format("inverter {}", printable(v.agent));
    if (v.agent.empty()) fail(fmt::format("{} has no agent id", name), v.where, src);
    if (!agents.emplace(v.agent, static_cast<int>(k)).second) {
      fail(fmt::format("{} appears twice", name), v.where, src);
    }
    if (v.bus < 0 || v.bus >= n) fail(fmt::format("{} is on an unknown bus", name), v.where, src);
    for (const double value : {v.r, v.x, v.droop_p, v.droop_q, v.p_set, v.q_set, v.v_set}) {
      if (!std::isfinite(value))
        fail(fmt::format("{}: a parameter is not finite", name), v.where, src);
    }
    if (v.r < 0.0 || v.x < 0.0 || (v.r == 0.0 && v.x == 0.0)) {
      fail(fmt::format("{}: coupling impedance must be non-negative and not zero (r = {}, x = {})",
                       name, v.r, v.x),
           v.where, src);
    }
    // omega = 1 - m (P - P_set) only fixes P if m > 0; E = V_set - n (Q - Q_set) needs n >= 0.
    if (!(v.droop_p > 0.0)) {
      fail(fmt::format("{}: P-f droop must be positive (got {})", name, v.droop_p), v.where, src);
    }
    if (v.droop_q < 0.0) {
      fail(fmt::format("{}: Q-V droop must be non-negative (got {})", name, v.droop_q), v.where,
           src);
    }
    if (!(v.v_set > 0.0)) {
      fail(fmt::format("{}: voltage set point must be positive (got {})", name, v.v_set), v.where,
           src);
    }
  }
  // Every bus must be reached from a source through the lines: the slack when grid-connected,
  // the first inverter's bus when islanded (one island: its frequency and angle reference are
  // shared; a bus on its own, or an island with no source, has no defined voltage).
  int root = -1;
  if (spec_.mode == NetworkMode::kGridConnected) {
    if (spec_.slack < 0 || spec_.slack >= n) {
      throw InputError("a grid-connected network needs a slack bus (reference bus)", src);
    }
    if (!(std::isfinite(spec_.slack_vm) && spec_.slack_vm > 0.0) ||
        !std::isfinite(spec_.slack_va_deg)) {
      fail(fmt::format("slack bus {}: voltage set point must be positive and finite (got {} p.u., "
                       "{} deg)",
                       printable(spec_.buses[spec_.slack].id), spec_.slack_vm, spec_.slack_va_deg),
           spec_.buses[spec_.slack].where, src);
    }
    root = spec_.slack;
  } else {
    if (spec_.inverters.empty()) {
      throw InputError("an islanded network needs at least one inverter", src);
    }
    spec_.slack = -1;
    root = spec_.inverters.front().bus;
  }
  std::vector<char> seen(static_cast<std::size_t>(n), 0);
  std::queue<int> todo;
  todo.push(root);
  seen[root] = 1;
  while (!todo.empty()) {
    const int i = todo.front();
    todo.pop();
    for (const int j : adjacent[i]) {
      if (!seen[j]) {
        seen[j] = 1;
        todo.push(j);
      }
    }
  }
  const std::string& root_id = spec_.buses[root].id;
  for (const Inverter& v : spec_.inverters) {
    if (!seen[v.bus]) {
      fail(fmt::format("inverter {} at bus {} is not connected to bus {} (one island per network)",
                       printable(v.agent), printable(spec_.buses[v.bus].id), printable(root_id)),
           v.where, src);
    }
  }
  for (int i = 0; i < n; ++i) {
    if (!seen[i]) {
      const Bus& b = spec_.buses[i];
      const bool grid = spec_.mode == NetworkMode::kGridConnected;
      fail(adjacent[i].empty()
               ? fmt::format("bus {} is not reached by any line", printable(b.id))
               : fmt::format("bus {} is in an island without {}", printable(b.id),
                             grid ? "the slack bus " + printable(root_id) : "an inverter"),
           b.where, src);
    }
  }
}

int Network::find_bus(const std::string& id) const {
  const auto it = index_.find(id);
  return it == index_.end() ? -1 : it->second;
}

}  // namespace perron::network
