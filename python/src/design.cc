// perron._perron.design_weights and .centrality: the steps of `perron weights` and
// `perron centrality` (apps/weights.cc) on a graph and target from Python, with the GIL
// released while the library computes.
#include <fmt/core.h>

#include <cmath>
#include <optional>
#include <string>

#include "bindings.hpp"
#include "perron/connectivity.hpp"
#include "perron/error.hpp"
#include "perron/graph_io.hpp"
#include "perron/json_reports.hpp"
#include "perron/perron_root.hpp"
#include "perron/weights.hpp"

namespace perron::python {

namespace {

using Values = py::array_t<double, py::array::c_style | py::array::forcecast>;

std::span<const double> values_of(const Values& v) {
  return {v.data(), static_cast<std::size_t>(v.size())};
}

}  // namespace

// The targets' checks, with the messages of the CLI's target reader (read_node_values): on the
// error path only, the offending value is handed to that reader as the one row it would have
// read from a file, so that the message is the CLI's, word for word ("value '-1' for agent
// 'B2' must be finite and > 0"; values are written in shortest round-trip form).
void check_targets(const Graph& graph, std::span<const double> target) {
  const auto n = static_cast<std::size_t>(graph.num_nodes());
  if (target.size() != n) {
    throw InputError(
        fmt::format("target has {} values but the graph has {} agents", target.size(), n));
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (std::isfinite(target[i]) && target[i] > 0.0) continue;
    const std::string& id = graph.id(static_cast<NodeIndex>(i));
    try {
      parse_node_values("node,value\n" + id + "," + format_number(target[i]) + "\n", "", graph);
    } catch (const InputError& e) {
      throw InputError(e.what());  // no file, no line: the values came from an array
    }
    throw InputError(  // an id the CSV reader would split (a comma): say it without the reader
        fmt::format("target value for agent '{}' must be finite and > 0, got {}", printable(id),
                    format_number(target[i])));
  }
}

namespace {

py::tuple design(py::object graph_object, const Values& target_array,
                 std::optional<double> eigenvalue, const std::string& method_name) {
  const Graph& graph = graph_object.cast<const Graph&>();
  if (method_name != "min-norm" && method_name != "pinv") {
    throw InputError("method must be 'min-norm' or 'pinv', got '" + printable(method_name) + "'");
  }
  const std::span<const double> target = values_of(target_array);
  PerronResult rho;
  WeightDesign d;
  double lambda = 0.0;
  {
    py::gil_scoped_release release;
    require_strongly_connected(graph);
    refuse_single_agent(graph);
    check_targets(graph, target);
    rho = perron_root(graph);
    // The default lambda = rho(Z) must be certified: an unconverged estimate is not used.
    lambda = eigenvalue ? *eigenvalue
                        : converged_root(rho, "Perron root of the graph (default eigenvalue)");
    d = design_weights(graph, target, lambda,
                       method_name == "pinv" ? WeightMethod::kPinv : WeightMethod::kMinNorm);
  }
  const std::string certificate = certificate_json(d.certificate);
  // W in CSR: row i holds the weights of the links j -> i, columns the senders j ascending,
  // i.e. exactly the graph's in-neighbour CSR with the design's weights as values. The graph
  // is the one the Python layer made for this call, so scipy may edit its arrays in place
  // (eliminate_zeros, for instance) without anyone else seeing it.
  return py::make_tuple(adopt(std::move(d.weights)),
                        view<NodeIndex>(graph.in_neighbours(), graph_object, true),
                        view<LinkIndex>(graph.row_offsets(), graph_object, true), lambda,
                        rho.converged ? py::object(py::float_(rho.root)) : py::none(), certificate);
}

py::dict centrality(py::object graph_object) {
  const Graph& graph = graph_object.cast<const Graph&>();
  PerronResult r;
  NodeIndex period = 0;
  {
    py::gil_scoped_release release;
    require_strongly_connected(graph);
    refuse_single_agent(graph);
    r = perron_root(graph);
    period = graph_period(graph);
  }
  if (!r.converged) {  // the CLI's message (exit 1 there)
    throw RunFailure(fmt::format("Perron iteration did not converge (bounds [{}, {}])",
                                 r.lower_bound, r.upper_bound));
  }
  py::dict out;
  out["spectral_radius"] = r.root;
  out["bounds"] = py::make_tuple(r.lower_bound, r.upper_bound);
  out["primitive"] = r.primitive;
  out["period"] = period;
  out["iterations"] = r.iterations;
  out["vector"] = adopt(std::move(r.vector));
  return out;
}

}  // namespace

void register_design(py::module_& m) {
  m.def("design_weights", &design, py::arg("graph"), py::arg("target"), py::arg("eigenvalue"),
        py::arg("method"),
        "(data, indices, indptr, eigenvalue, spectral_radius, certificate_json) of W in CSR");
  m.def("centrality", &centrality, py::arg("graph"));
}

}  // namespace perron::python
