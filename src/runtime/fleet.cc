#include "perron/runtime/fleet.hpp"

#include <toml++/toml.h>

#include <charconv>
#include <cmath>
#include <limits>
#include <sstream>

#include "perron/atomic_file.hpp"
#include "perron/error.hpp"

namespace perron::runtime {

namespace fs = std::filesystem;

void RuntimeOptions::validate() const {
  const auto positive = [](double x, const char* what) {
    if (!(std::isfinite(x) && x > 0))
      throw InputError(std::string("[runtime] ") + what + " must be finite and > 0, got " +
                       format_number(x));
  };
  positive(period, "period");
  positive(announce_interval, "announce_interval");
  positive(lock_step_timeout, "lock_step_timeout");
  if (staleness_timeout) positive(*staleness_timeout, "staleness_timeout");
  if (duration) positive(*duration, "duration");
  if (base_port < 1 || base_port > 65535)
    throw InputError("[runtime] base_port must be in [1, 65535], got " + std::to_string(base_port));
  for (const auto& [id, endpoint] : endpoints)
    if (endpoint.rfind("tcp://", 0) != 0)
      throw InputError("[runtime.endpoints] " + printable(id) + " must be tcp://host:port, got '" +
                       printable(endpoint) + "'");
}

fs::path Fleet::keys_dir() const {
  const fs::path k(runtime.keys);
  return k.is_absolute() ? k : directory / k;
}

std::string Fleet::endpoint(NodeIndex i) const {
  const std::string name = i < 0 ? kDesignerName : scenario.agents.at(i).id;
  if (const auto it = runtime.endpoints.find(name); it != runtime.endpoints.end())
    return it->second;
  return "tcp://127.0.0.1:" + std::to_string(runtime.base_port + 1 + i);
}

std::pair<std::string, int> Fleet::device_address(NodeIndex i) const {
  const std::string& id = scenario.agents.at(i).id;
  if (const auto it = runtime.devices.find(id); it != runtime.devices.end()) {
    const std::size_t colon = it->second.rfind(':');
    return {it->second.substr(0, colon), std::stoi(it->second.substr(colon + 1))};
  }
  return {"127.0.0.1", runtime.modbus_port_base + static_cast<int>(i)};
}

double Fleet::mailbox_staleness() const {
  if (runtime.staleness_timeout) return *runtime.staleness_timeout;
  return runtime.lock_step ? std::numeric_limits<double>::infinity() : 0.5;
}

double Fleet::leave_timeout() const { return runtime.staleness_timeout.value_or(0.5); }

namespace {

int line_of(const toml::node& n) { return static_cast<int>(n.source().begin.line); }

// Blanks the lines of [runtime] and [runtime.*] tables (header to the next table header), so
// that the scenario reader, which refuses unknown tables, sees the rest with its line numbers.
std::string without_runtime_tables(std::string_view text) {
  std::string out;
  bool in_runtime = false;
  std::size_t begin = 0;
  while (begin <= text.size()) {
    std::size_t end = text.find('\n', begin);
    if (end == std::string_view::npos) end = text.size();
    std::string_view line = text.substr(begin, end - begin);
    std::string_view trimmed = line;
    while (!trimmed.empty() && (trimmed.front() == ' ' || trimmed.front() == '\t'))
      trimmed.remove_prefix(1);
    if (!trimmed.empty() && trimmed.front() == '[') {
      std::string_view name = trimmed.substr(trimmed.starts_with("[[") ? 2 : 1);
      while (!name.empty() && name.front() == ' ') name.remove_prefix(1);
      in_runtime = name.starts_with("runtime]") || name.starts_with("runtime.") ||
                   name.starts_with("runtime ]");
    }
    if (!in_runtime) out.append(line);
    if (end < text.size()) out += '\n';
    begin = end + 1;
  }
  return out;
}

}  // namespace

Fleet parse_fleet(std::string_view toml_text, const std::string& file_name) {
  Fleet fleet;
  fleet.directory = fs::path(file_name).parent_path();
  toml::table root;
  try {
    root = toml::parse(toml_text, file_name);
  } catch (const toml::parse_error& e) {
    throw InputError(std::string(e.description()), file_name,
                     static_cast<int>(e.source().begin.line));
  }
  fleet.scenario = parse_scenario(without_runtime_tables(toml_text), file_name);
  RuntimeOptions& o = fleet.runtime;
  if (const toml::table* t = root["runtime"].as_table()) {
    const auto fail = [&](const toml::node& at, const std::string& what) {
      throw InputError("[runtime]: " + what, file_name, line_of(at));
    };
    const auto number = [&](const toml::node& n, std::string_view key) {
      if (auto d = n.value_exact<double>()) return *d;
      if (auto i = n.value_exact<std::int64_t>()) return static_cast<double>(*i);
      fail(n, "'" + std::string(key) + "' must be a number");
      return 0.0;
    };
    const auto boolean = [&](const toml::node& n, std::string_view key) {
      if (auto b = n.value_exact<bool>()) return *b;
      fail(n, "'" + std::string(key) + "' must be true or false");
      return false;
    };
    for (const auto& [k, node] : *t) {
      const std::string_view key = k.str();
      try {
        if (key == "period")
          o.period = number(node, key);
        else if (key == "lock_step")
          o.lock_step = boolean(node, key);
        else if (key == "curve")
          o.curve = boolean(node, key);
        else if (key == "staleness_timeout")
          o.staleness_timeout = number(node, key);
        else if (key == "announce_interval")
          o.announce_interval = number(node, key);
        else if (key == "lock_step_timeout")
          o.lock_step_timeout = number(node, key);
        else if (key == "duration")
          o.duration = number(node, key);
        else if (key == "base_port") {
          auto i = node.value_exact<std::int64_t>();
          if (!i || *i < 1 || *i > 65535)
            fail(node, "'base_port' must be an integer in [1, 65535]");
          o.base_port = static_cast<int>(*i);
        } else if (key == "keys") {
          auto s = node.value_exact<std::string>();
          if (!s || s->empty()) fail(node, "'keys' must be a non-empty directory name");
          o.keys = *s;
        } else if (key == "device") {
          auto d = node.value_exact<std::string>();
          if (d && *d == "local")
            o.device = RuntimeOptions::DeviceKind::kLocal;
          else if (d && *d == "modbus")
            o.device = RuntimeOptions::DeviceKind::kModbus;
          else
            fail(node, "'device' must be \"local\" or \"modbus\"");
        } else if (key == "modbus_port_base") {
          auto i = node.value_exact<std::int64_t>();
          if (!i || *i < 1 || *i > 65535)
            fail(node, "'modbus_port_base' must be an integer in [1, 65535]");
          o.modbus_port_base = static_cast<int>(*i);
        } else if (key == "devices") {
          const toml::table* e = node.as_table();
          if (!e) fail(node, "'devices' must be a table of id = \"host:port\"");
          for (const auto& [id, ep] : *e) {
            auto s = ep.value_exact<std::string>();
            const std::size_t colon = s ? s->rfind(':') : std::string::npos;
            int port = 0;
            if (colon != std::string::npos && colon > 0) {
              const char* b = s->data() + colon + 1;
              const char* e2 = s->data() + s->size();
              auto r = std::from_chars(b, e2, port);
              if (r.ec != std::errc() || r.ptr != e2) port = 0;
            }
            if (port < 1 || port > 65535)
              fail(ep, "device of '" + std::string(id.str()) + "' must be \"host:port\"");
            o.devices[std::string(id.str())] = *s;
          }
        } else if (key == "endpoints") {
          const toml::table* e = node.as_table();
          if (!e) fail(node, "'endpoints' must be a table of id = \"tcp://host:port\"");
          for (const auto& [id, ep] : *e) {
            auto s = ep.value_exact<std::string>();
            if (!s) fail(ep, "endpoint of '" + std::string(id.str()) + "' must be a string");
            o.endpoints[std::string(id.str())] = *s;
          }
        } else {
          fail(node, "unknown key '" + std::string(key) +
                         "' (allowed: period, lock_step, base_port, keys, curve, "
                         "staleness_timeout, announce_interval, lock_step_timeout, duration, "
                         "device, modbus_port_base, endpoints, devices)");
        }
      } catch (const InputError& e) {
        if (e.line() > 0) throw;
        throw InputError(e.what(), file_name, line_of(node));
      }
    }
    try {
      o.validate();
    } catch (const InputError& e) {
      throw InputError(e.what(), file_name, line_of(*t));
    }
    for (const auto& [id, ep] : o.devices) {
      bool known = false;
      for (const AgentSpec& a : fleet.scenario.agents) known = known || a.id == id;
      if (!known)
        throw InputError("[runtime.devices]: unknown agent '" + printable(id) + "'", file_name,
                         line_of(*t));
    }
    for (const auto& [id, ep] : o.endpoints) {
      bool known = id == kDesignerName;
      for (const AgentSpec& a : fleet.scenario.agents) known = known || a.id == id;
      if (!known)
        throw InputError("[runtime.endpoints]: unknown agent '" + printable(id) + "'", file_name,
                         line_of(*t));
    }
  }
  return fleet;
}

Fleet load_fleet(const fs::path& path) { return parse_fleet(read_file(path), path.string()); }

}  // namespace perron::runtime
