// The network tables of a scenario file: [plant], [network], [[bus]], [[line]], [[load]],
// [[inverter]] (issue 7's contract), read into a network::NetworkSpec in per unit.
//
// Units. With units = "si" the values are ohms, watts, vars, volts and rad/s, converted on the
// network's bases S_base = base_power [VA] and V_base = base_voltage [V, line-to-line] (or the
// case file's baseMVA and the bus's baseKV), Z_base = V_base^2 / S_base, omega_0 = 2 pi f:
//     r, x [ohm]          -> r / Z_base, x / Z_base
//     p, q [W, var]       -> p / S_base, q / S_base
//     droop_p m [rad/s/W] -> m S_base / omega_0   (omega = 1 - m_pu (P - P_set) in p.u.)
//     droop_q n [V/var]   -> n S_base / V_base    (E = V_set - n_pu (Q - Q_set) in p.u.)
//     v_set [V]           -> v_set / V_base
// An impedance load r + jx draws S = |V|^2 / conj(Z), i.e. the constant-impedance load of
// nominal power p + jq = (r + jx) / |z|^2 at |V| = 1 p.u. (z in p.u.). With units = "pu" the
// values are taken as they are; the bases still give the SI outputs. rating_va is always VA,
// capacity_kwh always kWh, filter_cutoff always rad/s.
#include "scenario_network.hpp"

#include <fmt/core.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <filesystem>
#include <numbers>
#include <unordered_map>

#include "perron/error.hpp"
#include "perron/network/matpower.hpp"
#include "toml_reader.hpp"

namespace perron {

namespace {

using namespace toml_io;
namespace net = perron::network;

// The conversion of one network's SI values to per unit (identity for units = "pu").
struct Units {
  bool si = false;
  double s_base = 1.0;  // VA
  double omega0 = 1.0;  // rad/s
  double v_base(const net::Bus& b) const { return si ? 1e3 * b.base_kv : 1.0; }
  double z_base(const net::Bus& b) const { return si ? v_base(b) * v_base(b) / s_base : 1.0; }
  double power(double w) const { return si ? w / s_base : w; }
};

// A required key naming a bus; its index, or a failure naming the id.
int bus_of(const TableReader& r, std::string_view key,
           const std::unordered_map<std::string, int>& buses) {
  const auto id = r.string(key);
  if (!id) r.fail("missing required key '" + std::string(key) + "'");
  const auto it = buses.find(*id);
  if (it == buses.end()) r.fail(*r.node_or_table(key), "unknown bus '" + printable(*id) + "'");
  return it->second;
}

// `key` = [z, i, p]: the ZIP fractions (the network checks that they sum to 1).
net::ZipFractions zip_of(const toml::table& t, const TableReader& r, std::string_view key) {
  const toml::node* node = t.get(key);
  if (!node) r.fail("a ZIP load needs '" + std::string(key) + "' = [z, i, p]");
  const toml::array* a = node->as_array();
  std::array<double, 3> v{};
  bool ok = a && a->size() == 3;
  for (std::size_t k = 0; ok && k < 3; ++k) {
    if (auto d = (*a)[k].value<double>())
      v[k] = *d;
    else
      ok = false;
  }
  if (!ok) r.fail(*node, "'" + std::string(key) + "' must be three numbers [z, i, p]");
  return {v[0], v[1], v[2]};
}

// [[load]]: model = "impedance" (r, x), "power" (p, q) or "zip" (p, q, zip_p, zip_q).
net::Load read_load(const toml::table& t, const std::string& file, const Units& u,
                    const std::unordered_map<std::string, int>& buses,
                    const std::vector<net::Bus>& bus_list) {
  TableReader r(t, "[[load]]", file);
  net::Load d;
  d.where = {file, r.line()};
  const std::string model = r.string("model").value_or("");
  if (model == "impedance") {
    r.allow_only({"bus", "model", "r", "x"});
    d.bus = bus_of(r, "bus", buses);
    const double zb = u.z_base(bus_list[d.bus]);
    const double rr = r.required_number("r") / zb, xx = r.required_number("x") / zb;
    const double z2 = rr * rr + xx * xx;
    // A passive load: R >= 0, and R + jX = 0 would draw infinite current.
    if (rr < 0.0 || z2 == 0.0 || !std::isfinite(1.0 / z2))
      r.fail(fmt::format("impedance load must have r >= 0 and r + jx != 0, got r = {}, x = {}",
                         format_number(r.required_number("r")),
                         format_number(r.required_number("x"))));
    d.model = net::LoadModel::kImpedance;
    d.p = rr / z2;
    d.q = xx / z2;
  } else if (model == "power" || model == "zip") {
    if (model == "power")
      r.allow_only({"bus", "model", "p", "q"});
    else
      r.allow_only({"bus", "model", "p", "q", "zip_p", "zip_q"});
    d.bus = bus_of(r, "bus", buses);
    d.p = u.power(r.required_number("p"));
    d.q = u.power(r.number("q", 0.0));
    d.model = model == "power" ? net::LoadModel::kPower : net::LoadModel::kZip;
    if (model == "zip") {
      d.zip_p = zip_of(t, r, "zip_p");
      d.zip_q = t.contains("zip_q") ? zip_of(t, r, "zip_q") : d.zip_p;
    }
  } else {
    r.fail(*r.node_or_table("model"),
           "'model' must be \"impedance\", \"power\" or \"zip\", got \"" + printable(model) + "\"");
  }
  return d;
}

// [[inverter]]: the droop inverter of one agent.
net::Inverter read_inverter(const toml::table& t, const std::string& file, const Units& u,
                            const std::unordered_map<std::string, int>& buses,
                            const std::vector<net::Bus>& bus_list, bool network_plant) {
  TableReader r(t, "[[inverter]]", file);
  r.allow_only({"agent", "bus", "r", "x", "droop_p", "droop_q", "filter_cutoff", "capacity_kwh",
                "rating_va", "efficiency", "p_set", "q_set", "v_set"});
  net::Inverter v;
  v.where = {file, r.line()};
  const auto agent = r.string("agent");
  if (!agent || agent->empty()) r.fail("missing or empty 'agent'");
  v.agent = *agent;
  v.bus = bus_of(r, "bus", buses);
  const net::Bus& b = bus_list[v.bus];
  const double zb = u.z_base(b);
  v.r = r.required_number("r") / zb;
  v.x = r.required_number("x") / zb;
  // Signs are checked here (with the key's line); the network checks them again.
  v.droop_p = r.positive("droop_p", r.required_number("droop_p"));
  v.droop_q = r.required_number("droop_q");
  if (v.droop_q < 0.0)
    r.fail(*r.node_or_table("droop_q"), "'droop_q' must be >= 0, got " + format_number(v.droop_q));
  if (u.si) {
    v.droop_p *= u.s_base / u.omega0;
    v.droop_q *= u.s_base / u.v_base(b);
  }
  // The dynamics: needed by the network plant, optional for the power flow alone.
  const auto dynamic = [&](std::string_view key) {
    if (network_plant && !t.contains(key))
      r.fail("missing required key '" + std::string(key) + "' (the network plant needs it)");
    return t.contains(key) ? r.positive(key, 1.0) : 0.0;
  };
  v.filter_cutoff = dynamic("filter_cutoff");
  v.capacity_kwh = dynamic("capacity_kwh");
  v.rating_va = r.number("rating_va", 0.0);
  if (v.rating_va < 0.0)
    r.fail(*r.node_or_table("rating_va"),
           "'rating_va' must be >= 0 (0: unrated), got " + format_number(v.rating_va));
  v.efficiency = r.number("efficiency", 1.0);
  if (!(v.efficiency > 0.0 && v.efficiency <= 1.0))
    r.fail(*r.node_or_table("efficiency"),
           "'efficiency' must be in (0, 1], got " + format_number(v.efficiency));
  v.p_set = u.power(r.number("p_set", 0.0));
  v.q_set = u.power(r.number("q_set", 0.0));
  v.v_set = r.positive("v_set", u.v_base(b)) / u.v_base(b);
  return v;
}

// The network plant's [control] keys (theory 10.4): read here, allowed by scenario.cc's
// [control] reader; an abstract-plant scenario that sets them is an error.
constexpr std::array<std::string_view, 4> kNetworkControlKeys = {
    "priority_voltage", "frequency_restoration", "k_frequency", "k_frequency_consensus"};

void read_network_control(const toml::table& root, const std::string& file, bool network_plant,
                          net::NetworkPlantOptions& o) {
  const auto* t = subtable(root, "control", file);
  if (!t) return;
  TableReader r(*t, "[control]", file);
  for (const std::string_view key : kNetworkControlKeys) {
    if (t->contains(key) && !network_plant)
      r.fail(*r.node_or_table(key), fmt::format("'{}' needs [plant] model = \"network\"", key));
  }
  o.priority_voltage = r.number("priority_voltage", o.priority_voltage);
  o.frequency_restoration = r.boolean("frequency_restoration").value_or(o.frequency_restoration);
  o.k_frequency = r.number("k_frequency", o.k_frequency);
  o.k_frequency_consensus = r.number("k_frequency_consensus", o.k_frequency_consensus);
  try {
    o.validate();
  } catch (const InputError& e) {
    throw InputError(e.what(), file, r.line());
  }
}

}  // namespace

void read_network_tables(const toml::table& root, Scenario& s) {
  const std::string& file = s.file;
  if (const auto* t = subtable(root, "plant", file)) {
    TableReader r(*t, "[plant]", file);
    r.allow_only({"model"});
    const std::string model = r.string("model").value_or("abstract");
    if (model == "abstract") {
      s.plant = PlantModel::kAbstract;
    } else if (model == "network") {
      s.plant = PlantModel::kNetwork;
    } else {
      r.fail(*r.node_or_table("model"),
             "'model' must be \"abstract\" or \"network\", got \"" + printable(model) + "\"");
    }
  }
  const bool network_plant = s.plant == PlantModel::kNetwork;
  const toml::table* nt = subtable(root, "network", file);
  const auto bus_tables = table_array(root, "bus", file);
  const auto line_tables = table_array(root, "line", file);
  const auto load_tables = table_array(root, "load", file);
  const auto inverter_tables = table_array(root, "inverter", file);
  if (!nt) {
    net::NetworkPlantOptions unused;  // refuses the network [control] keys without a network
    read_network_control(root, file, network_plant, unused);
    for (const auto* list : {&bus_tables, &line_tables, &load_tables, &inverter_tables}) {
      if (!list->empty())
        throw InputError("network tables need a [network] table (mode, frequency, units, bases)",
                         file, line_of(*list->front()));
    }
    if (network_plant)
      throw InputError("[plant] model = \"network\" needs a [network] table", file,
                       line_of(*root.get("plant")));
    return;
  }

  TableReader r(*nt, "[network]", file);
  r.allow_only({"mode", "frequency", "units", "base_voltage", "base_power", "case", "case_units",
                "pcc", "frequency_dependent_reactance", "setpoint_limits", "v_min", "v_max"});
  net::NetworkSpec spec;
  spec.source = file;
  const auto mode = r.string("mode");
  if (mode == "grid-connected") {
    spec.mode = net::NetworkMode::kGridConnected;
  } else if (mode == "islanded") {
    spec.mode = net::NetworkMode::kIslanded;
  } else {
    r.fail(*r.node_or_table("mode"), "'mode' must be \"islanded\" or \"grid-connected\"" +
                                         (mode ? ", got \"" + printable(*mode) + "\"" : ""));
  }
  const bool grid = spec.mode == net::NetworkMode::kGridConnected;
  spec.frequency_hz = r.positive("frequency", 60.0);
  spec.frequency_dependent_reactance = r.boolean("frequency_dependent_reactance").value_or(false);
  // The set-point mapping (theory 10.4): limits here, the loops' weighting in [control].
  spec.plant.setpoint_limits = r.boolean("setpoint_limits").value_or(spec.plant.setpoint_limits);
  spec.plant.v_min = r.positive("v_min", spec.plant.v_min);
  spec.plant.v_max = r.positive("v_max", spec.plant.v_max);
  read_network_control(root, file, network_plant, spec.plant);
  try {
    spec.plant.validate();  // the limits ([control]'s keys were checked at [control])
  } catch (const InputError& e) {
    r.fail(*r.node_or_table("v_min"), e.what());
  }
  const auto units = r.string("units");
  if (units != "si" && units != "pu")
    r.fail(*r.node_or_table("units"), "'units' must be \"si\" or \"pu\"" +
                                          (units ? ", got \"" + printable(*units) + "\"" : ""));
  Units u;
  u.si = units == "si";
  u.omega0 = 2.0 * std::numbers::pi * spec.frequency_hz;

  if (const auto case_file = r.string("case")) {
    // Buses, lines and loads from a MATPOWER case file (relative to the scenario).
    if (!bus_tables.empty() || !line_tables.empty())
      throw InputError("[network] case gives the buses and lines: no [[bus]] or [[line]] with it",
                       file,
                       line_of(bus_tables.empty() ? *line_tables.front() : *bus_tables.front()));
    for (const char* key : {"base_voltage", "base_power", "pcc"})
      if (nt->contains(key))
        r.fail(*r.node_or_table(key), fmt::format("'{}' comes from the case file", key));
    net::MatpowerOptions options;
    options.frequency_hz = spec.frequency_hz;
    if (const auto cu = r.string("case_units")) {
      try {
        options.units = net::parse_matpower_units(*cu);
      } catch (const InputError& e) {
        r.fail(*r.node_or_table("case_units"), e.what());
      }
    }
    const auto path = std::filesystem::path(file).parent_path() / *case_file;
    if (!std::filesystem::is_regular_file(path))
      r.fail(*r.node_or_table("case"), "case file '" + printable(path.string()) + "' not found");
    const net::Network c = net::read_matpower(path.string(), options);
    spec.buses = c.buses();
    spec.lines = c.lines();
    spec.loads = c.loads();
    spec.base_mva = c.base_mva();
    if (grid) {
      spec.slack = c.slack();
      spec.slack_vm = c.slack_vm();
      spec.slack_va_deg = c.slack_va_deg();
    }
  } else {
    if (nt->contains("case_units"))
      r.fail(*r.node_or_table("case_units"), "'case_units' needs 'case'");
    const double v_base = r.positive("base_voltage", r.required_number("base_voltage"));
    const double s_base = r.positive("base_power", r.required_number("base_power"));
    spec.base_mva = s_base * 1e-6;
    if (bus_tables.empty()) r.fail("a network without a case file needs [[bus]] tables");
    for (const toml::table* t : bus_tables) {
      TableReader b(*t, "[[bus]]", file);
      b.allow_only({"id"});
      const auto id = b.string("id");
      if (!id || id->empty()) b.fail("missing or empty 'id'");
      spec.buses.push_back({*id, v_base * 1e-3, {file, b.line()}});
    }
  }
  u.s_base = spec.base_mva * 1e6;

  std::unordered_map<std::string, int> buses;
  for (std::size_t i = 0; i < spec.buses.size(); ++i) {
    if (!buses.emplace(spec.buses[i].id, static_cast<int>(i)).second) {
      const net::Bus& b = spec.buses[i];
      throw InputError(fmt::format("[[bus]]: duplicate bus id '{}'", printable(b.id)), b.where.file,
                       b.where.line);
    }
  }
  if (!nt->contains("case")) {
    if (grid) {
      // The stiff source at the point of common coupling: [network] pcc, else the first bus.
      spec.slack = 0;
      if (nt->contains("pcc")) spec.slack = bus_of(r, "pcc", buses);
    } else if (nt->contains("pcc")) {
      r.fail(*r.node_or_table("pcc"), "'pcc' (the grid's bus) needs mode = \"grid-connected\"");
    }
  }
  for (const toml::table* t : line_tables) {
    TableReader l(*t, "[[line]]", file);
    l.allow_only({"from", "to", "r", "x", "b"});
    net::Line line;
    line.where = {file, l.line()};
    line.from = bus_of(l, "from", buses);
    line.to = bus_of(l, "to", buses);
    const double zb = u.z_base(spec.buses[line.from]);
    line.r = l.required_number("r") / zb;
    line.x = l.required_number("x") / zb;
    line.b = l.number("b", 0.0) * zb;  // total shunt susceptance, S -> p.u.
    spec.lines.push_back(line);
  }
  for (const toml::table* t : load_tables)
    spec.loads.push_back(read_load(*t, file, u, buses, spec.buses));

  std::unordered_map<std::string, std::size_t> agent_index;
  for (std::size_t i = 0; i < s.agents.size(); ++i) agent_index.emplace(s.agents[i].id, i);
  std::vector<net::Inverter> inverters;
  std::vector<int> inverter_of(s.agents.size(), -1);
  for (const toml::table* t : inverter_tables) {
    net::Inverter v = read_inverter(*t, file, u, buses, spec.buses, network_plant);
    const auto it = agent_index.find(v.agent);
    if (it == agent_index.end())
      throw InputError(
          fmt::format("[[inverter]]: unknown agent '{}' (not an [[agent]])", printable(v.agent)),
          file, v.where.line);
    if (inverter_of[it->second] >= 0)
      throw InputError(
          fmt::format("[[inverter]]: agent '{}' already has an inverter (line {})",
                      printable(v.agent), inverters[inverter_of[it->second]].where.line),
          file, v.where.line);
    inverter_of[it->second] = static_cast<int>(inverters.size());
    inverters.push_back(std::move(v));
  }
  if (network_plant) {
    // One inverter per agent, in the agents' order: inverter i is agent i's device.
    const std::string& agents_file = s.agents_file.empty() ? file : s.agents_file;
    for (std::size_t i = 0; i < s.agents.size(); ++i) {
      if (inverter_of[i] < 0)
        throw InputError(fmt::format("agent '{}' has no [[inverter]] (the network plant needs one "
                                     "per agent)",
                                     printable(s.agents[i].id)),
                         agents_file, s.agents[i].line);
      spec.inverters.push_back(inverters[static_cast<std::size_t>(inverter_of[i])]);
    }
  } else {
    spec.inverters = std::move(inverters);
  }
  // The network's own checks (connectivity, islands, impedances), located at the offending
  // table; a network-wide failure is located at [network].
  try {
    const net::Network validated(spec);
  } catch (const InputError& e) {
    if (e.line() > 0) throw;
    throw InputError(e.what(), file, r.line());
  }
  s.network = std::move(spec);
}

}  // namespace perron
