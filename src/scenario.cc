#include "perron/scenario.hpp"

#include <algorithm>
#include <cmath>
#include <set>
#include <string>
#include <toml++/toml.h>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"

namespace perron {

namespace {

int line_of(const toml::node& node) { return static_cast<int>(node.source().begin.line); }

// Field access with the file's line in every message. Unknown keys are errors, so that a typo
// ("kapa") is not silently replaced by a default.
class TableReader {
 public:
  TableReader(const toml::table& table, std::string context, const std::string& file)
      : table_(table), context_(std::move(context)), file_(file) {}

  [[noreturn]] void fail(const toml::node& at, const std::string& message) const {
    throw InputError(context_ + ": " + message, file_, line_of(at));
  }
  [[noreturn]] void fail(const std::string& message) const {
    throw InputError(context_ + ": " + message, file_, line_of(table_));
  }

  void allow_only(std::initializer_list<std::string_view> keys) const {
    for (const auto& [key, node] : table_) {
      if (std::find(keys.begin(), keys.end(), key.str()) == keys.end()) {
        std::string list;
        for (auto k : keys) list += (list.empty() ? "" : ", ") + std::string(k);
        throw InputError(context_ + ": unknown key '" + std::string(key.str()) + "' (allowed: " + list + ")",
                         file_, line_of(node));
      }
    }
  }

  std::optional<double> number(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    std::optional<double> v;
    if (auto d = node->value_exact<double>()) v = *d;
    else if (auto i = node->value_exact<int64_t>()) v = static_cast<double>(*i);
    if (!v) fail(*node, "'" + std::string(key) + "' must be a number");
    if (!std::isfinite(*v)) fail(*node, "'" + std::string(key) + "' must be finite");
    return v;
  }
  double number(std::string_view key, double fallback) const { return number(key).value_or(fallback); }
  double required_number(std::string_view key) const {
    auto v = number(key);
    if (!v) fail("missing required key '" + std::string(key) + "'");
    return *v;
  }
  double positive(std::string_view key, double fallback) const {
    const double v = number(key, fallback);
    if (v <= 0.0) fail(*node_or_table(key), "'" + std::string(key) + "' must be > 0, got " + fmt(v));
    return v;
  }
  std::optional<std::string> string(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    auto s = node->value_exact<std::string>();
    if (!s) fail(*node, "'" + std::string(key) + "' must be a string");
    return *s;
  }
  std::optional<bool> boolean(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    auto b = node->value_exact<bool>();
    if (!b) fail(*node, "'" + std::string(key) + "' must be true or false");
    return *b;
  }
  std::optional<int64_t> integer(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    auto i = node->value_exact<int64_t>();
    if (!i) fail(*node, "'" + std::string(key) + "' must be an integer");
    return *i;
  }
  const toml::node* node_or_table(std::string_view key) const {
    const toml::node* node = table_.get(key);
    return node ? node : &table_;
  }
  int line(std::string_view key) const { return line_of(*node_or_table(key)); }
  int line() const { return line_of(table_); }

  static std::string fmt(double v) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.17g", v);
    return buf;
  }

 private:
  const toml::table& table_;
  std::string context_;
  const std::string& file_;
};

const toml::table* subtable(const toml::table& root, std::string_view key, const std::string& file) {
  const toml::node* node = root.get(key);
  if (!node) return nullptr;
  if (!node->is_table()) throw InputError("'" + std::string(key) + "' must be a table [" + std::string(key) + "]", file, line_of(*node));
  return node->as_table();
}

// [[key]] arrays of tables.
std::vector<const toml::table*> table_array(const toml::table& root, std::string_view key,
                                            const std::string& file) {
  std::vector<const toml::table*> out;
  const toml::node* node = root.get(key);
  if (!node) return out;
  const toml::array* arr = node->as_array();
  if (!arr) throw InputError("'" + std::string(key) + "' must be an array of tables [[" + std::string(key) + "]]", file, line_of(*node));
  for (const toml::node& item : *arr) {
    if (!item.is_table()) throw InputError("each '" + std::string(key) + "' entry must be a table", file, line_of(item));
    out.push_back(item.as_table());
  }
  return out;
}

}  // namespace

Scenario parse_scenario(std::string_view text, const std::string& file) {
  toml::table root;
  try {
    root = toml::parse(text, file);
  } catch (const toml::parse_error& e) {
    throw InputError(std::string(e.description()), file, static_cast<int>(e.source().begin.line));
  }
  Scenario s;
  s.file = file;
  TableReader top(root, "scenario file", file);
  top.allow_only({"scenario", "grid", "agent", "link", "control", "solver", "event", "output"});

  if (const auto* t = subtable(root, "scenario", file)) {
    TableReader r(*t, "[scenario]", file);
    r.allow_only({"name", "duration", "output_interval", "settling_tolerance"});
    s.name = r.string("name").value_or(s.name);
    s.duration = r.positive("duration", s.duration);
    s.output_interval = r.positive("output_interval", s.output_interval);
    s.settling_tolerance = r.positive("settling_tolerance", s.settling_tolerance);
    if (s.output_interval > s.duration) r.fail(*r.node_or_table("output_interval"), "'output_interval' must not exceed 'duration'");
    if (s.duration / s.output_interval > 1e7) r.fail(*r.node_or_table("output_interval"), "more than 1e7 output samples; raise 'output_interval'");
  }
  if (const auto* t = subtable(root, "grid", file)) {
    TableReader r(*t, "[grid]", file);
    r.allow_only({"reference_voltage"});
    s.reference_voltage = r.positive("reference_voltage", s.reference_voltage);
  }

  const auto agents = table_array(root, "agent", file);
  if (agents.empty()) throw InputError("no [[agent]] entries", file);
  std::set<std::string> seen;
  for (const toml::table* t : agents) {
    TableReader r(*t, "[[agent]]", file);
    r.allow_only({"id", "kappa", "droop_q", "inv_capacity", "soc0", "p0", "q0", "v0", "leader",
                  "pinning_gain", "reference"});
    AgentSpec a;
    a.line = r.line();
    auto id = r.string("id");
    if (!id || id->empty()) r.fail("missing or empty 'id'");
    if (id->find(',') != std::string::npos) r.fail(*r.node_or_table("id"), "'id' must not contain a comma");
    if (!seen.insert(*id).second) r.fail(*r.node_or_table("id"), "duplicate agent id '" + *id + "'");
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
    if (a.leader && b == 0.0) ra.fail(*ra.node_or_table("pinning_gain"), "a leader needs 'pinning_gain' > 0");
    if (!a.leader && t->contains("pinning_gain") && b > 0.0) ra.fail(*ra.node_or_table("pinning_gain"), "'pinning_gain' > 0 needs 'leader = true'");
    a.parameters.pinning_gain = a.leader ? b : 0.0;
    a.parameters.reference = ra.positive("reference", s.reference_voltage);
    s.agents.push_back(std::move(a));
  }
  if (std::none_of(s.agents.begin(), s.agents.end(), [](const AgentSpec& a) { return a.leader; })) {
    throw InputError("no leader: mark at least one [[agent]] with 'leader = true' (it receives the voltage reference)", file, line_of(*agents.front()));
  }
  auto index_of = [&](const TableReader& r, std::string_view key) -> NodeIndex {
    auto id = r.string(key);
    if (!id) r.fail("missing '" + std::string(key) + "'");
    for (std::size_t i = 0; i < s.agents.size(); ++i) {
      if (s.agents[i].id == *id) return static_cast<NodeIndex>(i);
    }
    r.fail(*r.node_or_table(key), "unknown agent '" + *id + "'");
  };
  const auto links = table_array(root, "link", file);
  if (links.empty()) throw InputError("no [[link]] entries: the agents need a communication graph", file);
  for (const toml::table* t : links) {
    TableReader r(*t, "[[link]]", file);
    r.allow_only({"from", "to"});
    s.links.push_back({index_of(r, "from"), index_of(r, "to")});
    s.link_lines.push_back(r.line());
  }

  if (const auto* t = subtable(root, "control", file)) {
    TableReader r(*t, "[control]", file);
    r.allow_only({"k_voltage", "k_reactive", "k_power", "k_energy", "eigenvalue", "time_scale", "soc_reference"});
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
    r.allow_only({"rtol", "atol", "method", "max_steps"});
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
    EventSpec e;
    e.line = r.line();
    e.time = r.required_number("time");
    if (e.time < 0.0 || e.time > s.duration) r.fail(*r.node_or_table("time"), "'time' must be in [0, duration = " + TableReader::fmt(s.duration) + "], got " + TableReader::fmt(e.time));
    const std::string kind = r.string("kind").value_or("");
    if (kind == "load") {
      r.allow_only({"time", "kind", "agent", "dP", "dQ"});
      e.kind = EventKind::kLoad;
      e.agent = r.string("agent");
      if (!e.agent) r.fail("a load event needs 'agent'");
      index_of(r, "agent");
      e.dP = r.number("dP", 0.0);
      e.dQ = r.number("dQ", 0.0);
    } else if (kind == "reference") {
      r.allow_only({"time", "kind", "agent", "value"});
      e.kind = EventKind::kReference;
      e.agent = r.string("agent");
      if (e.agent && !s.agents[static_cast<std::size_t>(index_of(r, "agent"))].leader) {
        r.fail(*r.node_or_table("agent"), "agent '" + *e.agent + "' is not a leader; only leaders receive the reference");
      }
      e.value = r.positive("value", r.required_number("value"));
    } else {
      r.fail(*r.node_or_table("kind"), "'kind' must be \"load\" or \"reference\", got \"" + kind + "\"");
    }
    s.events.push_back(std::move(e));
  }
  std::stable_sort(s.events.begin(), s.events.end(), [](const EventSpec& a, const EventSpec& b) { return a.time < b.time; });
  if (const auto* t = subtable(root, "output", file)) {
    TableReader r(*t, "[output]", file);
    r.allow_only({"record"});
    if (const toml::node* node = t->get("record")) {
      const toml::array* arr = node->as_array();
      if (!arr) r.fail(*node, "'record' must be an array of agent ids");
      for (const toml::node& item : *arr) {
        auto id = item.value_exact<std::string>();
        if (!id) r.fail(item, "'record' entries must be strings");
        if (!seen.contains(*id)) r.fail(item, "unknown agent '" + *id + "' in 'record'");
        s.record.push_back(*id);
      }
    }
  }
  return s;
}

Scenario load_scenario(const std::filesystem::path& path) {
  return parse_scenario(read_file(path), path.string());
}

Graph scenario_graph(const Scenario& s) {
  std::vector<std::string> ids;
  ids.reserve(s.agents.size());
  for (const auto& a : s.agents) ids.push_back(a.id);
  return Graph::from_links(std::move(ids), s.links, LinkOrigin{s.file, s.link_lines});
}

}  // namespace perron
