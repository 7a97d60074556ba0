#pragma once
// Reading scenario TOML tables with the file's line in every message (shared by scenario.cc and
// scenario_network.cc; private to the library). Unknown keys are errors, so that a typo
// ("kapa") is not silently replaced by a default.
#include <toml++/toml.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "perron/error.hpp"

namespace perron::toml_io {

inline int line_of(const toml::node& node) { return static_cast<int>(node.source().begin.line); }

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
        throw InputError(
            context_ + ": unknown key '" + std::string(key.str()) + "' (allowed: " + list + ")",
            file_, line_of(node));
      }
    }
  }

  std::optional<double> number(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    std::optional<double> v;
    if (auto d = node->value_exact<double>())
      v = *d;
    else if (auto i = node->value_exact<int64_t>())
      v = static_cast<double>(*i);
    if (!v) fail(*node, "'" + std::string(key) + "' must be a number");
    if (!std::isfinite(*v)) fail(*node, "'" + std::string(key) + "' must be finite");
    return v;
  }
  double number(std::string_view key, double fallback) const {
    return number(key).value_or(fallback);
  }
  double required_number(std::string_view key) const {
    auto v = number(key);
    if (!v) fail("missing required key '" + std::string(key) + "'");
    return *v;
  }
  double positive(std::string_view key, double fallback) const {
    const double v = number(key, fallback);
    if (v <= 0.0)
      fail(*node_or_table(key), "'" + std::string(key) + "' must be > 0, got " + format_number(v));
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

 private:
  const toml::table& table_;
  std::string context_;
  const std::string& file_;
};

inline const toml::table* subtable(const toml::table& root, std::string_view key,
                                   const std::string& file) {
  const toml::node* node = root.get(key);
  if (!node) return nullptr;
  if (!node->is_table())
    throw InputError("'" + std::string(key) + "' must be a table [" + std::string(key) + "]", file,
                     line_of(*node));
  return node->as_table();
}

// [[key]] arrays of tables.
inline std::vector<const toml::table*> table_array(const toml::table& root, std::string_view key,
                                                   const std::string& file) {
  std::vector<const toml::table*> out;
  const toml::node* node = root.get(key);
  if (!node) return out;
  const toml::array* arr = node->as_array();
  if (!arr)
    throw InputError(
        "'" + std::string(key) + "' must be an array of tables [[" + std::string(key) + "]]", file,
        line_of(*node));
  for (const toml::node& item : *arr) {
    if (!item.is_table())
      throw InputError("each '" + std::string(key) + "' entry must be a table", file,
                       line_of(item));
    out.push_back(item.as_table());
  }
  return out;
}

}  // namespace perron::toml_io
