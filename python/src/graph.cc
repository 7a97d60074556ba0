// perron._perron.Graph: the library's Graph, built from the (source, target) index arrays the
// Python layer makes out of an edge array, a scipy.sparse matrix or a networkx DiGraph.
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "bindings.hpp"

namespace perron::python {

namespace {

using IndexArray = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>;

// Graph::from_links validates everything (range, self-loops, duplicates) with the messages
// the CSV reader gives; an index outside NodeIndex is passed as -1, which it reports as out of
// range with the link's number.
std::shared_ptr<Graph> make_graph(std::vector<std::string> ids, const IndexArray& sources,
                                  const IndexArray& targets) {
  const auto m = static_cast<std::size_t>(sources.size());
  const std::int64_t* s = sources.data();
  const std::int64_t* t = targets.data();
  py::gil_scoped_release release;
  const auto narrow = [](std::int64_t v) {
    return v < 0 || v > std::numeric_limits<NodeIndex>::max() ? NodeIndex{-1}
                                                              : static_cast<NodeIndex>(v);
  };
  std::vector<Link> links(m);
  for (std::size_t k = 0; k < m; ++k) links[k] = {narrow(s[k]), narrow(t[k])};
  return std::make_shared<Graph>(Graph::from_links(std::move(ids), links));
}

}  // namespace

void register_graph(py::module_& m) {
  py::class_<Graph, std::shared_ptr<Graph>>(m, "Graph")
      .def(py::init(&make_graph), py::arg("ids"), py::arg("sources"), py::arg("targets"))
      .def_property_readonly("num_nodes", &Graph::num_nodes)
      .def_property_readonly("num_links", &Graph::num_links)
      .def_property_readonly("ids", &Graph::ids)
      // CSR over in-neighbours (row i: the senders j of the links j -> i, ascending): views
      // into the graph, alive as long as the arrays are.
      .def_property_readonly("row_offsets",
                             [](py::object self) {
                               return view<LinkIndex>(self.cast<const Graph&>().row_offsets(),
                                                      self);
                             })
      .def_property_readonly("in_neighbours", [](py::object self) {
        return view<NodeIndex>(self.cast<const Graph&>().in_neighbours(), self);
      });
}

}  // namespace perron::python
