#pragma once
// Shared pieces of the extension perron._perron: the registration function of each file and
// the zero-copy helpers. The pure-Python layer (python/perron/) converts and checks the
// Python inputs (shapes, dtypes) and wraps the results; these files call the library.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <exception>
#include <memory>
#include <span>
#include <vector>

#include "perron/graph.hpp"
#include "perron/scenario.hpp"

namespace perron::python {

namespace py = pybind11;

// A 1-D numpy array that takes ownership of `values` (moved into a heap block freed with the
// array): no copy.
template <class T>
py::array_t<T> adopt(std::vector<T>&& values) {
  auto* owned = new std::vector<T>(std::move(values));
  py::capsule base(owned, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>({static_cast<py::ssize_t>(owned->size())}, {sizeof(T)}, owned->data(),
                        base);
}

// A 1-D numpy view of `values`, kept alive by `owner` (the Python object that owns the
// memory): no copy. Read-only unless `writable` (for arrays scipy may edit in place, such as
// a CSR matrix's indices, over memory no one else reads).
template <class T>
py::array_t<T> view(std::span<const T> values, py::handle owner, bool writable = false) {
  py::array_t<T> a({static_cast<py::ssize_t>(values.size())}, {sizeof(T)}, values.data(), owner);
  if (!writable)
    py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
  return a;
}

// The checks of the CLI's target reader on an array of targets in node order, with its
// messages (design.cc). Throws InputError.
void check_targets(const Graph& graph, std::span<const double> target);

// Where a scenario comes from: a file (read by load_scenario) or TOML text with the name its
// messages give (a dict is turned into TOML text first: scenario.cc). Plain strings, so that
// worker threads read and parse scenarios without the GIL.
struct ScenarioSource {
  bool is_path = false;
  std::string content;  // the path, or the TOML text
  std::string name;     // file name in messages (TOML text only)
};
// The name given to the TOML text made from a dict: its line numbers are not the user's, so
// errors from it carry the message only (the Python layer drops the location).
inline constexpr const char* kDictScenarioName = "<dict>";
perron::Scenario load_scenario_source(const ScenarioSource& source);

// The Python exception (not raised) for a caught C++ one: perron.InputError, perron.RunFailure,
// a RuntimeError for anything else (errors.cc).
py::object python_error(std::exception_ptr p);

void register_errors(py::module_& m);
void register_graph(py::module_& m);
void register_design(py::module_& m);
void register_analyze(py::module_& m);
void register_scenario(py::module_& m);
void register_simulate(py::module_& m);

}  // namespace perron::python
