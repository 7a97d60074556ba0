// perron._perron: the extension module behind the Python package `perron`.
#include "bindings.hpp"

PYBIND11_MODULE(_perron, m) {
  m.doc() =
      "perron's C++ core (weights, Perron roots, analysis, simulation); use the package "
      "`perron`, not this module";
  perron::python::register_errors(m);
  perron::python::register_graph(m);
  perron::python::register_design(m);
  perron::python::register_analyze(m);
  perron::python::register_scenario(m);
  perron::python::register_simulate(m);
}
