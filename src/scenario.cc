#include "perron/scenario.hpp"

#include <fmt/core.h>
#include <toml++/toml.h>

#include <algorithm>
#include <cfloat>
#include <charconv>
#include <cmath>
#include <set>
#include <string>
#include <unordered_map>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/generators.hpp"
#include "perron/graph_io.hpp"
#include "scenario_communication.hpp"
#include "scenario_network.hpp"
#include "toml_reader.hpp"

namespace perron {

using namespace toml_io;

namespace {

// Why `id` cannot name an agent, or "" when it can. Ids become CSV fields and the column names
// "V[id]" of timeseries.csv, and are quoted in one-line error messages: a comma would split a
// field, and a control character (C0, DEL, or a C1 control encoded in UTF-8 as C2 80..C2 9F:
// NUL, a newline, a CR, an escape sequence) would break the row, the line or the terminal.
std::string bad_id(std::string_view id) {
  if (id.empty()) return "empty agent id";
  for (std::size_t k = 0; k < id.size(); ++k) {
    const auto u = static_cast<unsigned char>(id[k]);
    const bool c1 = u == 0xc2 && k + 1 < id.size() &&
                    static_cast<unsigned char>(id[k + 1]) >= 0x80 &&
                    static_cast<unsigned char>(id[k + 1]) <= 0x9f;
    if (u < 0x20 || u == 0x7f || c1)
      return "agent id '" + printable(id) + "' contains a control character";
    if (u == ',') return "agent id '" + std::string(id) + "' must not contain a comma";
  }
  return "";
}

// The weight design forms w_ij = lambda v_i v_j / s_i with s_i = sum_{j in N_i} v_j^2 over at
// most n - 1 in-neighbours, for the targets v = kappa, 1/droop_q and 1/inv_capacity
// (weights.cc). Its squares and sums stay finite and normal when every target t satisfies
// sqrt(DBL_MIN) <= t and n t^2 <= DBL_MAX; beyond that a weight comes out 0 or inf and the
// error would name a link instead of the agent. The equilibrium voltage kappa * V^r must be a
// normal number too.
void check_agent_scale(const AgentSpec& a, std::size_t n, const std::string& file) {
  const double hi = std::sqrt(DBL_MAX / static_cast<double>(n)), lo = std::sqrt(DBL_MIN);
  // The message is built only on failure (10^6 agents are checked in a few ms).
  const auto check = [&](double t, const char* what, const char* given, double given_value) {
    if (t >= lo && t <= hi) return;
    std::string quantity = fmt::format("target {} = {}", what, t);
    if (given) quantity += fmt::format(" ({} = {})", given, given_value);
    throw InputError(fmt::format("agent '{}': {} is outside [{:.6g}, {:.6g}], the range in which "
                                 "the weight design of {} agents stays finite",
                                 a.id, quantity, lo, hi, n),
                     file, a.line);
  };
  const AgentParameters& p = a.parameters;
  check(p.kappa, "kappa", nullptr, 0.0);
  check(1.0 / p.droop_q, "1/droop_q", "droop_q", p.droop_q);
  check(1.0 / p.inv_capacity, "1/inv_capacity", "inv_capacity", p.inv_capacity);
  const double v = a.parameters.kappa * a.parameters.reference;
  if (!std::isnormal(v))
    throw InputError(
        fmt::format("agent '{}': kappa * reference = {} is not a normal number", a.id, v), file,
        a.line);
}

// The first line of an edge list whose source or target field (trimmed as the edge reader
// trims) is `id`, 0 if none.
int edge_line_naming(std::string_view text, std::string_view id) {
  if (text.substr(0, 3) == "\xEF\xBB\xBF") text.remove_prefix(3);
  int line = 0;
  for (std::size_t pos = 0; pos < text.size();) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view row = text.substr(pos, end - pos);
    pos = end + 1;
    ++line;
    for (std::size_t start = 0;;) {
      const std::size_t comma = row.find(',', start);
      std::string_view field = row.substr(start, comma - start);
      while (!field.empty() && (field.front() == ' ' || field.front() == '\t'))
        field.remove_prefix(1);
      while (!field.empty() &&
             (field.back() == ' ' || field.back() == '\t' || field.back() == '\r'))
        field.remove_suffix(1);
      if (field == id) return line;
      if (comma == std::string_view::npos) break;
      start = comma + 1;
    }
  }
  return 0;
}

constexpr std::string_view kAgentsHeader = "id,kappa,droop_q,inv_capacity,soc0,p0,q0,v0,leader";

// Agents table for large fleets: CSV with header kAgentsHeader, one agent per line; `leader` is
// 0 or 1 (a leader has pinning gain 1 and the grid reference).
std::vector<AgentSpec> parse_agents_csv(std::string_view text, const std::string& file,
                                        double reference) {
  std::vector<AgentSpec> agents;
  std::size_t pos = 0;
  int line = 0;
  bool header = true;
  std::set<std::string_view> seen;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    std::string_view row = text.substr(pos, end - pos);
    pos = end + 1;
    ++line;
    if (!row.empty() && row.back() == '\r') row.remove_suffix(1);
    if (header && line == 1 && row.substr(0, 3) == "\xEF\xBB\xBF")
      row.remove_prefix(3);  // a UTF-8 BOM, as the other readers accept it
    if (row.empty()) continue;
    if (header) {
      if (row != kAgentsHeader)
        throw InputError("agents file header must be '" + std::string(kAgentsHeader) + "'", file,
                         line);
      header = false;
      continue;
    }
    std::string_view fields[9];
    std::size_t count = 0, start = 0;
    while (count < 9) {
      const std::size_t comma = row.find(',', start);
      fields[count++] = row.substr(
          start, comma == std::string_view::npos ? std::string_view::npos : comma - start);
      if (comma == std::string_view::npos) break;
      start = comma + 1;
      if (count == 9) {
        count = 10;
        break;
      }
    }
    if (count != 9)
      throw InputError("expected 9 fields (" + std::string(kAgentsHeader) + ")", file, line);
    double values[8];
    for (int f = 1; f < 9; ++f) {
      const std::string_view field = fields[f];
      auto [ptr, ec] = std::from_chars(field.data(), field.data() + field.size(), values[f - 1]);
      if (ec != std::errc() || ptr != field.data() + field.size() ||
          !std::isfinite(values[f - 1])) {
        throw InputError("field " + std::to_string(f + 1) + " ('" + std::string(field) +
                             "') is not a finite number",
                         file, line);
      }
    }
    if (const std::string why = bad_id(fields[0]); !why.empty()) throw InputError(why, file, line);
    if (!seen.insert(fields[0]).second)
      throw InputError("duplicate agent id '" + std::string(fields[0]) + "'", file, line);
    AgentSpec a;
    a.id = std::string(fields[0]);
    a.line = line;
    auto positive = [&](double v, const char* what) {
      if (v <= 0.0)
        throw InputError(
            std::string(what) + " of agent '" + a.id + "' must be > 0, got " + format_number(v),
            file, line);
      return v;
    };
    a.parameters.kappa = positive(values[0], "kappa");
    a.parameters.droop_q = positive(values[1], "droop_q");
    a.parameters.inv_capacity = positive(values[2], "inv_capacity");
    a.soc0 = values[3];
    a.p0 = values[4];
    a.q0 = values[5];
    a.v0 = positive(values[6], "v0");
    if (values[7] != 0.0 && values[7] != 1.0) throw InputError("leader must be 0 or 1", file, line);
    a.leader = values[7] == 1.0;
    a.parameters.pinning_gain = a.leader ? 1.0 : 0.0;
    a.parameters.reference = reference;
    agents.push_back(std::move(a));
  }
  if (agents.empty()) throw InputError("agents file has no agents", file);
  return agents;
}

}  // namespace

Scenario parse_scenario(std::string_view text, const std::string& file) {
  toml::table root;
  try {
    root = toml::parse(text, file);
  } catch (const toml::parse_error& e) {
    throw InputError(std::string(e.description()), file, static_cast<int>(e.source().begin.line));
  }
  // Issue 8's keys are read by src/scenario_communication.cc (taken out here, resolved below).
  const detail::RawCommunication communication = detail::extract_communication(root, file);
  Scenario s;
  s.file = file;
  TableReader top(root, "scenario file", file);
  top.allow_only({"scenario", "grid", "graph", "agent", "link", "control", "solver", "event",
                  "output",
                  // the network plant (scenario_network.cc)
                  "plant", "network", "bus", "line", "load", "inverter"});

  if (const auto* t = subtable(root, "scenario", file)) {
    TableReader r(*t, "[scenario]", file);
    r.allow_only({"name", "duration", "output_interval", "settling_tolerance"});
    s.name = r.string("name").value_or(s.name);
    s.duration = r.positive("duration", s.duration);
    s.output_interval = r.positive("output_interval", s.output_interval);
    s.settling_tolerance = r.positive("settling_tolerance", s.settling_tolerance);
    if (s.output_interval > s.duration)
      r.fail(*r.node_or_table("output_interval"), "'output_interval' must not exceed 'duration'");
    if (s.duration / s.output_interval > kMaxOutputSamples)
      r.fail(*r.node_or_table("output_interval"),
             fmt::format("duration / output_interval = {} exceeds {:g} output samples; raise "
                         "'output_interval'",
                         s.duration / s.output_interval, kMaxOutputSamples));
  }
  if (const auto* t = subtable(root, "grid", file)) {
    TableReader r(*t, "[grid]", file);
    r.allow_only({"reference_voltage"});
    s.reference_voltage = r.positive("reference_voltage", s.reference_voltage);
  }

  // [graph] agents/edges files (paths relative to the scenario file) replace [[agent]]/[[link]]
  // for fleets too large to list inline.
  std::optional<std::filesystem::path> agents_file, edges_file;
  if (const auto* t = subtable(root, "graph", file)) {
    TableReader r(*t, "[graph]", file);
    r.allow_only({"agents", "edges"});
    const auto base = std::filesystem::path(file).parent_path();
    if (auto a = r.string("agents")) agents_file = base / *a;
    if (auto e = r.string("edges")) edges_file = base / *e;
  }
  const auto agents = table_array(root, "agent", file);
  if (agents_file && !agents.empty())
    throw InputError("give agents either in [graph] agents or as [[agent]] entries, not both", file,
                     line_of(*agents.front()));
  if (!agents_file && agents.empty()) throw InputError("no [[agent]] entries", file);
  std::set<std::string> seen;
  if (agents_file) {
    s.agents_file = agents_file->string();
    s.agents = parse_agents_csv(read_file(*agents_file), s.agents_file, s.reference_voltage);
    for (const auto& a : s.agents) seen.insert(a.id);
  }
  for (const toml::table* t : agents) {
    TableReader r(*t, "[[agent]]", file);
    r.allow_only({"id", "kappa", "droop_q", "inv_capacity", "soc0", "p0", "q0", "v0", "leader",
                  "pinning_gain", "reference"});
    AgentSpec a;
    a.line = r.line();
    auto id = r.string("id");
    if (!id || id->empty()) r.fail("missing or empty 'id'");
    if (const std::string why = bad_id(*id); !why.empty()) r.fail(*r.node_or_table("id"), why);
    if (!seen.insert(*id).second)
      r.fail(*r.node_or_table("id"), "duplicate agent id '" + *id + "'");
    a.id = *id;
    TableReader ra(*t, "agent '" + a.id + "'", file);
    a.parameters.kappa = ra.positive("kappa", 1.0);
    a.parameters.droop_q = ra.positive("droop_q", ra.required_number("droop_q"));
    a.parameters.inv_capacity = ra.positive("inv_capacity", ra.required_number("inv_capacity"));
    a.soc0 = ra.number("soc0", 0.5);
    a.p0 = ra.number("p0", 0.0);
    a.q0 = ra.number("q0", 0.0);
    a.v0 = ra.positive("v0", s.reference_voltage);
    a.leader = ra.boolean("leader").value_or(false);
    const double b = ra.number("pinning_gain", a.leader ? 1.0 : 0.0);
    if (b < 0.0) ra.fail(*ra.node_or_table("pinning_gain"), "'pinning_gain' must be >= 0");
    if (a.leader && b == 0.0)
      ra.fail(*ra.node_or_table("pinning_gain"), "a leader needs 'pinning_gain' > 0");
    if (!a.leader && t->contains("pinning_gain") && b > 0.0)
      ra.fail(*ra.node_or_table("pinning_gain"), "'pinning_gain' > 0 needs 'leader = true'");
    a.parameters.pinning_gain = a.leader ? b : 0.0;
    if (!a.leader && t->contains("reference"))
      ra.fail(*ra.node_or_table("reference"),
              "'reference' needs 'leader = true' (only leaders receive the voltage reference)");
    a.parameters.reference = ra.positive("reference", s.reference_voltage);
    s.agents.push_back(std::move(a));
  }
  for (const AgentSpec& a : s.agents)
    check_agent_scale(a, s.agents.size(), agents_file ? agents_file->string() : file);
  if (std::none_of(s.agents.begin(), s.agents.end(), [](const AgentSpec& a) { return a.leader; })) {
    throw InputError(
        "no leader: mark at least one [[agent]] with 'leader = true' (it receives the voltage "
        "reference)",
        file, agents.empty() ? 0 : line_of(*agents.front()));
  }
  // One id -> index map for links, events and the edges file (a linear scan per [[link]]
  // would make inline graphs quadratic).
  std::unordered_map<std::string, NodeIndex> index;
  index.reserve(s.agents.size());
  for (std::size_t i = 0; i < s.agents.size(); ++i)
    index.emplace(s.agents[i].id, static_cast<NodeIndex>(i));
  auto index_of = [&](const TableReader& r, std::string_view key) -> NodeIndex {
    auto id = r.string(key);
    if (!id) r.fail("missing '" + std::string(key) + "'");
    const auto it = index.find(*id);
    if (it == index.end()) r.fail(*r.node_or_table(key), "unknown agent '" + *id + "'");
    return it->second;
  };
  const auto links = table_array(root, "link", file);
  if (edges_file && !links.empty())
    throw InputError("give links either in [graph] edges or as [[link]] entries, not both", file,
                     line_of(*links.front()));
  if (edges_file) {
    // Read with the edge-list reader (its errors name the edge file's lines), then map its ids
    // onto the agents.
    const std::string edges_text = read_file(*edges_file);
    const Graph g = parse_edge_csv(edges_text, edges_file->string());
    std::vector<NodeIndex> map(static_cast<std::size_t>(g.num_nodes()));
    for (NodeIndex i = 0; i < g.num_nodes(); ++i) {
      auto it = index.find(g.id(i));
      if (it == index.end())
        throw InputError("unknown agent '" + g.id(i) + "' (not in the agents)",
                         edges_file->string(), edge_line_naming(edges_text, g.id(i)));
      map[static_cast<std::size_t>(i)] = it->second;
    }
    s.links.reserve(static_cast<std::size_t>(g.num_links()));
    for (const Link& l : g.links())
      s.links.push_back(
          {map[static_cast<std::size_t>(l.source)], map[static_cast<std::size_t>(l.target)]});
    s.links_file = edges_file->string();
  } else if (links.empty()) {
    throw InputError("no [[link]] entries: the agents need a communication graph", file);
  }
  for (const toml::table* t : links) {
    TableReader r(*t, "[[link]]", file);
    r.allow_only({"from", "to"});
    s.links.push_back({index_of(r, "from"), index_of(r, "to")});
    s.link_lines.push_back(r.line());
  }

  if (const auto* t = subtable(root, "control", file)) {
    TableReader r(*t, "[control]", file);
    r.allow_only({"k_voltage", "k_reactive", "k_power", "k_energy", "eigenvalue", "time_scale",
                  "soc_reference", "secondary",
                  // the network plant's set-point mapping (scenario_network.cc)
                  "priority_voltage", "frequency_restoration", "k_frequency",
                  "k_frequency_consensus"});
    s.secondary = r.boolean("secondary").value_or(s.secondary);
    s.gains.k_voltage = r.positive("k_voltage", s.gains.k_voltage);
    s.gains.k_reactive = r.positive("k_reactive", s.gains.k_reactive);
    s.gains.k_power = r.positive("k_power", s.gains.k_power);
    s.gains.k_energy = r.positive("k_energy", s.gains.k_energy);
    s.gains.time_scale = r.positive("time_scale", s.gains.time_scale);
    s.gains.soc_reference = r.number("soc_reference", s.gains.soc_reference);
    if (t->contains("eigenvalue")) s.eigenvalue = r.positive("eigenvalue", 1.0);
  }
  if (const auto* t = subtable(root, "solver", file)) {
    TableReader r(*t, "[solver]", file);
    r.allow_only({"rtol", "atol", "method", "max_steps", "controller", "error_bias"});
    s.solver.controller = r.string("controller");
    s.solver.error_bias = r.number("error_bias");
    s.solver.rtol = r.positive("rtol", s.solver.rtol);
    s.solver.atol = r.positive("atol", s.solver.atol);
    s.solver.method = r.string("method").value_or(s.solver.method);
    s.solver.max_steps = r.integer("max_steps").value_or(s.solver.max_steps);
    try {
      s.solver.validate();
    } catch (const InputError& e) {
      throw InputError(e.what(), file, r.line());
    }
  }
  for (const toml::table* t : table_array(root, "event", file)) {
    TableReader r(*t, "[[event]]", file);
    EventSpec spec;
    spec.line = r.line();
    Event& e = spec.event;
    e.time = r.required_number("time");
    if (e.time < 0.0 || e.time > s.duration)
      r.fail(*r.node_or_table("time"),
             "'time' must be in [0, duration = " + format_number(s.duration) + "], got " +
                 format_number(e.time));
    const std::string kind = r.string("kind").value_or("");
    if (kind == "load") {
      r.allow_only({"time", "kind", "agent", "dP", "dQ"});
      e.kind = EventKind::kLoad;
      spec.agent = r.string("agent");
      if (!spec.agent) r.fail("a load event needs 'agent'");
      e.agent = index_of(r, "agent");
      e.dP = r.number("dP", 0.0);
      e.dQ = r.number("dQ", 0.0);
    } else if (kind == "reference") {
      r.allow_only({"time", "kind", "agent", "value"});
      e.kind = EventKind::kReference;
      spec.agent = r.string("agent");
      e.agent = spec.agent ? index_of(r, "agent") : -1;
      if (spec.agent && !s.agents[static_cast<std::size_t>(e.agent)].leader) {
        r.fail(*r.node_or_table("agent"),
               "agent '" + *spec.agent + "' is not a leader; only leaders receive the reference");
      }
      e.value = r.positive("value", r.required_number("value"));
    } else {
      r.fail(*r.node_or_table("kind"),
             "'kind' must be \"load\" or \"reference\", got \"" + kind + "\"");
    }
    s.events.push_back(std::move(spec));
  }
  std::stable_sort(s.events.begin(), s.events.end(), [](const EventSpec& a, const EventSpec& b) {
    return a.event.time < b.event.time;
  });
  if (const auto* t = subtable(root, "output", file)) {
    TableReader r(*t, "[output]", file);
    r.allow_only({"record"});
    if (const toml::node* node = t->get("record")) {
      const toml::array* arr = node->as_array();
      if (!arr) r.fail(*node, "'record' must be an array of agent ids");
      std::set<std::string> recorded;
      for (const toml::node& item : *arr) {
        auto id = item.value_exact<std::string>();
        if (!id) r.fail(item, "'record' entries must be strings");
        if (!seen.contains(*id)) r.fail(item, "unknown agent '" + *id + "' in 'record'");
        // A repeated id would give repeated columns in timeseries.csv.
        if (!recorded.insert(*id).second)
          r.fail(item, "agent '" + *id + "' is listed twice in 'record'");
        s.record.push_back(*id);
      }
    }
  }
  read_network_tables(root, s);
  detail::resolve_communication(communication, s);
  return s;
}

namespace {

// A TOML float that reads back to the same double: fmt's shortest round-trip form, with ".0"
// added where that form would read as a TOML integer ("60" -> "60.0"). Scenario values are
// finite (the reader refuses others), so "inf"/"nan" never occur.
std::string toml_number(double v) {
  std::string text = format_number(v);
  if (text.find_first_of(".eE") == std::string::npos) text += ".0";
  return text;
}

// A TOML basic string: quotes and backslashes escaped, control characters as \uXXXX.
std::string toml_string(std::string_view text) {
  std::string out = "\"";
  for (const char c : text) {
    const auto u = static_cast<unsigned char>(c);
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (u < 0x20 || u == 0x7f) {
      out += fmt::format("\\u{:04x}", u);
    } else {
      out += c;
    }
  }
  return out + "\"";
}

void require_id(const std::string& id) {
  if (const std::string why = bad_id(id); !why.empty()) throw InputError(why);
}

}  // namespace

std::string scenario_toml(const Scenario& s, std::string_view agents_file,
                          std::string_view edges_file, std::string_view comment) {
  // The network tables have no writer yet: refuse rather than drop them.
  if (s.network || s.plant != PlantModel::kAbstract)
    throw InputError("scenario_toml writes abstract-plant scenarios only (no network tables)");
  std::string out;
  if (!comment.empty()) out += "# " + printable(comment) + "\n";
  const auto key = [&out](std::string_view name, const std::string& value) {
    out += fmt::format("{} = {}\n", name, value);
  };
  out += "[scenario]\n";
  key("name", toml_string(s.name));
  key("duration", toml_number(s.duration));
  key("output_interval", toml_number(s.output_interval));
  key("settling_tolerance", toml_number(s.settling_tolerance));
  out += "\n[grid]\n";
  key("reference_voltage", toml_number(s.reference_voltage));
  out += "\n[graph]\n";
  key("agents", toml_string(agents_file));
  key("edges", toml_string(edges_file));
  const ControlGains& g = s.gains;
  out += "\n[control]\n";
  key("k_voltage", toml_number(g.k_voltage));
  key("k_reactive", toml_number(g.k_reactive));
  key("k_power", toml_number(g.k_power));
  key("k_energy", toml_number(g.k_energy));
  key("time_scale", toml_number(g.time_scale));
  key("soc_reference", toml_number(g.soc_reference));
  if (s.eigenvalue) key("eigenvalue", toml_number(*s.eigenvalue));
  if (!s.secondary) key("secondary", "false");
  out += "\n[solver]\n";
  key("rtol", toml_number(s.solver.rtol));
  key("atol", toml_number(s.solver.atol));
  key("method", toml_string(s.solver.method));
  key("max_steps", std::to_string(s.solver.max_steps));
  if (s.solver.controller) key("controller", toml_string(*s.solver.controller));
  if (s.solver.error_bias) key("error_bias", toml_number(*s.solver.error_bias));
  for (const EventSpec& e : s.events) {
    out += "\n[[event]]\n";
    key("time", toml_number(e.event.time));
    const bool load = e.event.kind == EventKind::kLoad;
    key("kind", toml_string(load ? "load" : "reference"));
    if (e.event.agent >= 0) {
      const std::string& id = s.agents.at(static_cast<std::size_t>(e.event.agent)).id;
      require_id(id);
      key("agent", toml_string(id));
    }
    if (load) {
      key("dP", toml_number(e.event.dP));
      key("dQ", toml_number(e.event.dQ));
    } else {
      key("value", toml_number(e.event.value));
    }
  }
  if (!s.record.empty()) {
    std::string list;
    for (const std::string& id : s.record) {
      require_id(id);
      list += (list.empty() ? "" : ", ") + toml_string(id);
    }
    out += "\n[output]\n";
    key("record", "[" + list + "]");
  }
  return out;
}

std::string agents_csv(const std::vector<AgentSpec>& agents, double reference_voltage) {
  std::string out = std::string(kAgentsHeader) + "\n";
  out.reserve(agents.size() * 80);
  for (const AgentSpec& a : agents) {
    require_id(a.id);
    const AgentParameters& p = a.parameters;
    if (p.pinning_gain != (a.leader ? 1.0 : 0.0) || (a.leader && p.reference != reference_voltage))
      throw InputError("agent '" + a.id +
                       "': the agents file pins a leader with gain 1 to the grid reference; "
                       "give this agent as an [[agent]] table");
    out += fmt::format("{},{},{},{},{},{},{},{},{}\n", a.id, p.kappa, p.droop_q, p.inv_capacity,
                       a.soc0, a.p0, a.q0, a.v0, a.leader ? 1 : 0);
  }
  return out;
}

ControlGains fleet_gains() {
  ControlGains g;
  g.k_voltage = 2.0;
  g.k_reactive = 2.0;
  g.k_power = 4.0;
  g.k_energy = 10.0;
  g.time_scale = 10.0;
  g.soc_reference = 1.0;
  return g;
}

Scenario generated_fleet(const Graph& graph, const std::vector<double>& capacity,
                         std::uint64_t seed, double duration, std::string name) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (capacity.size() != n)
    throw InputError(fmt::format("fleet: {} capacities for {} agents", capacity.size(), n));
  Scenario s;
  s.name = std::move(name);
  s.duration = duration;
  s.output_interval = duration / 100.0;
  // generate_capacities draws from [0.5, 2]; (x - 0.5) / 1.5 maps it onto [0, 1].
  const auto kappa_draw = generate_capacities(graph.num_nodes(), seed + 1);
  const auto soc_draw = generate_capacities(graph.num_nodes(), seed + 2);
  s.agents.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    AgentSpec& a = s.agents[i];
    a.id = graph.id(static_cast<NodeIndex>(i));
    const double u_kappa = (kappa_draw[i] - 0.5) / 1.5, u_soc = (soc_draw[i] - 0.5) / 1.5;
    a.parameters.kappa = 0.95 + 0.1 * u_kappa;
    a.parameters.droop_q = 1.0 / capacity[i];
    a.parameters.inv_capacity = 1.0 / capacity[i];
    a.leader = i % 50 == 0;
    a.parameters.pinning_gain = a.leader ? 1.0 : 0.0;
    a.parameters.reference = s.reference_voltage;
    a.soc0 = 0.5 + 0.4 * u_soc;
    a.p0 = 0.02;
    a.q0 = 0.05;
    a.v0 = 1.0;
  }
  s.links = graph.links();
  s.gains = fleet_gains();
  s.solver.rtol = 1e-6;
  s.solver.atol = 1e-9;
  s.solver.method = "dormand-prince-7-4-5";
  s.record = {graph.id(0)};
  return s;
}

Scenario load_scenario(const std::filesystem::path& path) {
  return parse_scenario(read_file(path), path.string());
}

Graph scenario_graph(const Scenario& s) {
  std::vector<std::string> ids;
  ids.reserve(s.agents.size());
  for (const auto& a : s.agents) ids.push_back(a.id);
  return Graph::from_links(std::move(ids), s.links,
                           LinkOrigin{s.links_file.empty() ? s.file : s.links_file, s.link_lines});
}

std::vector<double> initial_state(const Scenario& scenario, const ClosedLoopModel& model) {
  std::vector<AgentState> states(scenario.agents.size());
  for (std::size_t i = 0; i < states.size(); ++i) {
    const AgentSpec& a = scenario.agents[i];
    states[i] = {AbstractPlant::voltage_setpoint(model.agents[i].droop_q, a.v0, a.q0), a.q0, a.soc0,
                 a.p0};
  }
  return pack_state(states);
}

namespace {

// The agent an error message from the model names ("agent 'ID'..." or "... agent 'ID' ..."),
// so that the error can carry that agent's FILE:LINE; nullptr when it names none.
const AgentSpec* agent_named_in(const Scenario& scenario, std::string_view message) {
  const std::size_t at = message.find("agent '");
  if (at == std::string_view::npos) return nullptr;
  const std::size_t begin = at + 7, end = message.find('\'', begin);
  if (end == std::string_view::npos) return nullptr;
  const std::string_view id = message.substr(begin, end - begin);
  for (const AgentSpec& a : scenario.agents)
    if (a.id == id) return &a;
  return nullptr;
}

// Where the agents were read: the [graph] agents file, else the scenario file.
const std::string& agents_file(const Scenario& scenario) {
  return scenario.agents_file.empty() ? scenario.file : scenario.agents_file;
}

}  // namespace

ClosedLoopModel scenario_model(const Scenario& scenario) {
  std::vector<AgentParameters> params;
  params.reserve(scenario.agents.size());
  for (const auto& a : scenario.agents) params.push_back(a.parameters);
  try {
    return build_closed_loop(scenario_graph(scenario), std::move(params), scenario.gains,
                             scenario.eigenvalue);
  } catch (const TargetRangeError& e) {
    // The weight design names the agent whose row it cannot represent.
    const AgentSpec& a = scenario.agents[static_cast<std::size_t>(e.agent())];
    throw InputError(e.what(), agents_file(scenario), a.line);
  } catch (const InputError& e) {
    if (!e.file().empty()) throw;  // already located (a link of the graph)
    if (const AgentSpec* a = agent_named_in(scenario, e.what()))
      throw InputError(e.what(), agents_file(scenario), a->line);
    throw InputError(e.what(), scenario.file);
  }
}

SimulationOptions scenario_options(const Scenario& scenario, const ClosedLoopModel& model) {
  SimulationOptions o;
  o.duration = scenario.duration;
  o.output_interval = scenario.output_interval;
  o.settling_tolerance = scenario.settling_tolerance;
  o.solver = scenario.solver;
  // The simulator's rules are checked first without events (an error is the file's), then for
  // each event on its own, so that an event the simulator would refuse is reported at its
  // [[event]] line.
  try {
    o.validate(model.num_agents());
  } catch (const InputError& err) {
    throw InputError(err.what(), scenario.file);
  }
  SimulationOptions one = o;
  for (const auto& e : scenario.events) {
    one.events = {e.event};
    try {
      one.validate(model.num_agents());
    } catch (const InputError& err) {
      throw InputError(std::string("[[event]]: ") + err.what(), scenario.file, e.line);
    }
    o.events.push_back(e.event);
  }
  for (const auto& id : scenario.record) {
    const auto i = model.graph.find(id);
    if (!i) throw InputError("unknown agent '" + id + "' to record", scenario.file);
    o.record.push_back(*i);
  }
  return o;
}

}  // namespace perron
