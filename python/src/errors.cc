// The library's exceptions as the package's: InputError -> perron.InputError (a ValueError)
// with the CLI's message, file and line; RunFailure -> perron.RunFailure (a RuntimeError).
// The classes live in python/perron/_errors.py, so that they are ordinary Python classes and
// the pure-Python layer raises the same ones.
#include <exception>

#include "bindings.hpp"
#include "perron/error.hpp"

namespace perron::python {

namespace {

py::object optional_str(const std::string& s) {
  return s.empty() ? py::object(py::none()) : py::object(py::str(s));
}

}  // namespace

py::object python_error(std::exception_ptr p) {
  const py::module_ errors = py::module_::import("perron._errors");
  try {
    std::rethrow_exception(p);
  } catch (const InputError& e) {
    return errors.attr("InputError")(
        e.what(), optional_str(e.file()),
        e.line() > 0 ? py::object(py::int_(e.line())) : py::object(py::none()));
  } catch (const RunFailure& e) {
    return errors.attr("RunFailure")(e.what(), optional_str(e.file()));
  } catch (const py::error_already_set& e) {
    return e.value();
  } catch (const std::exception& e) {
    return py::module_::import("builtins").attr("RuntimeError")(e.what());
  }
}

void register_errors(py::module_& m) {
  (void)m;
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const InputError&) {
      const py::object exc = python_error(p);
      PyErr_SetObject(py::type::of(exc).ptr(), exc.ptr());
    } catch (const RunFailure&) {
      const py::object exc = python_error(p);
      PyErr_SetObject(py::type::of(exc).ptr(), exc.ptr());
    }
  });
}

}  // namespace perron::python
