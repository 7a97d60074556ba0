// Scenarios from Python: a path, TOML text, or a dict with the same keys as the file (turned
// into TOML by toml++, then read by the same parser as the CLI's, so every check and message
// is the file's).
#include <toml++/toml.h>

#include <cmath>
#include <sstream>
#include <string>

#include "bindings.hpp"
#include "perron/error.hpp"

namespace perron::python {

namespace {

std::string type_name(py::handle value) { return py::str(py::type::of(value).attr("__name__")); }

toml::table to_table(const py::dict& dict, const std::string& where);

// One value: bool before int (a Python bool is an int); numpy scalars and arrays through
// their tolist(); a list of dicts is an array of tables ([[agent]], [[link]], ...).

std::unique_ptr<toml::node> to_value(py::handle value, const std::string& where) {
  if (py::isinstance<py::bool_>(value))
    return std::make_unique<toml::value<bool>>(value.cast<bool>());
  if (py::isinstance<py::int_>(value)) {
    try {
      return std::make_unique<toml::value<int64_t>>(value.cast<int64_t>());
    } catch (const py::cast_error&) {
      throw InputError(where + ": integer " + std::string(py::str(value)) +
                       " does not fit a TOML integer (64 bits)");
    }
  }
  if (py::isinstance<py::float_>(value))
    return std::make_unique<toml::value<double>>(value.cast<double>());
  if (py::isinstance<py::str>(value))
    return std::make_unique<toml::value<std::string>>(value.cast<std::string>());
  if (py::isinstance<py::dict>(value))
    return std::make_unique<toml::table>(to_table(value.cast<py::dict>(), where));
  if (py::hasattr(value, "tolist") && !py::isinstance<py::list>(value))
    return to_value(value.attr("tolist")(), where);
  if (py::isinstance<py::list>(value) || py::isinstance<py::tuple>(value)) {
    auto array = std::make_unique<toml::array>();
    std::size_t k = 0;
    for (py::handle item : value)
      array->push_back(*to_value(item, where + "[" + std::to_string(k++) + "]"));
    return array;
  }
  throw InputError(where + " has a value of type " + type_name(value) +
                   ", which a scenario cannot hold (str, int, float, bool, list, dict)");
}

toml::table to_table(const py::dict& dict, const std::string& where) {
  toml::table table;
  for (auto [key, value] : dict) {
    if (!py::isinstance<py::str>(key))
      throw InputError((where.empty() ? "scenario" : where) + " has a key of type " +
                       type_name(key) + "; keys are strings");
    const std::string name = key.cast<std::string>();
    table.insert(name, std::move(*to_value(value, where.empty() ? name : where + "." + name)));
  }
  return table;
}

std::string toml_from_dict(const py::dict& dict) {
  std::ostringstream out;
  out << to_table(dict, "");
  return out.str();
}

}  // namespace

Scenario load_scenario_source(const ScenarioSource& source) {
  return source.is_path ? load_scenario(source.content)
                        : parse_scenario(source.content, source.name);
}

void register_scenario(py::module_& m) {
  py::class_<ScenarioSource>(m, "ScenarioSource")
      .def(py::init([](bool is_path, std::string content, std::string name) {
             return ScenarioSource{is_path, std::move(content), std::move(name)};
           }),
           py::arg("is_path"), py::arg("content"), py::arg("name") = "")
      .def_readonly("is_path", &ScenarioSource::is_path)
      .def_readonly("content", &ScenarioSource::content)
      .def_readonly("name", &ScenarioSource::name);
  m.def("toml_from_dict", &toml_from_dict, py::arg("scenario"),
        "TOML text with the keys and values of a scenario dict");
  m.attr("DICT_SCENARIO_NAME") = kDictScenarioName;
  m.def(
      "paper_case_toml", [] { return std::string(paper_case_toml()); },
      "The paper's case study (examples/paper_case.toml), as built into the CLI");
}

}  // namespace perron::python
