// perron._perron.analyze_graph and .analyze_scenario: `perron analyze` (apps/analyze.cc) on a
// graph and target or a scenario from Python; the document is the CLI's (json_reports.hpp).
#include <optional>
#include <string>

#include "bindings.hpp"
#include "perron/json_reports.hpp"
#include "perron/model_stability.hpp"

namespace perron::python {

namespace {

using Values = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::string analyze_graph(py::object graph_object, const Values& target_array,
                          std::optional<std::string> leader, double gain, double k_power,
                          double k_energy, double time_scale) {
  const Graph& graph = graph_object.cast<const Graph&>();
  GraphAnalysisOptions options;
  options.leader = std::move(leader);
  options.gain = gain;
  options.k_power = k_power;
  options.k_energy = k_energy;
  options.time_scale = time_scale;
  const std::span<const double> target(target_array.data(),
                                       static_cast<std::size_t>(target_array.size()));
  py::gil_scoped_release release;
  options.validate();
  require_analyzable(graph);
  check_targets(graph, target);
  return analyze_graph_report(graph, target, options);
}

std::string analyze_scenario(const ScenarioSource& source) {
  py::gil_scoped_release release;
  return analyze_scenario_report(load_scenario_source(source));
}

}  // namespace

void register_analyze(py::module_& m) {
  m.def("analyze_graph", &analyze_graph, py::arg("graph"), py::arg("target"), py::arg("leader"),
        py::arg("gain"), py::arg("k_power"), py::arg("k_energy"), py::arg("time_scale"));
  m.def("analyze_scenario", &analyze_scenario, py::arg("source"));
}

}  // namespace perron::python
