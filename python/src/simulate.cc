// perron._perron.simulate_many and .Run: `perron simulate`'s pipeline (run_scenario,
// perron/scenario_run.hpp: continuous, agent-level or network runs) for one or many
// scenarios, run on worker threads with the GIL released. Every run owns its
// scenario, model, stability figures and result (nothing is shared between threads but the
// read-only sources), and results are stored by index, so the output does not depend on the
// number of threads.
#include <fmt/core.h>

#include <atomic>
#include <exception>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "bindings.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/plotting.hpp"
#include "perron/scenario_run.hpp"

namespace perron::python {

namespace {

namespace fs = std::filesystem;

// One run: the library's pipeline (perron/scenario_run.hpp, shared with `perron simulate`).
using Run = ScenarioRun;

// The CLI's run_simulate without its output files, figures and progress bar; the messages name
// the Python keywords instead of the CLI's flags.
std::shared_ptr<Run> run_one(const ScenarioSource& source, RunOptions o, bool serial_rhs) {
  o.names = {"record", "record_every", "allow_unstable=True"};
  // Worker threads are the parallelism of a batch: the right-hand side stays on its own thread
  // (results are bitwise identical for any OpenMP thread count, closed_loop.hpp).
  o.serial_rhs = serial_rhs;
  return std::make_shared<Run>(run_scenario(load_scenario_source(source), o));
}

// Each entry: a Run, or the exception (not raised) that scenario's run threw.
py::list simulate_many(const std::vector<ScenarioSource>& sources, const RunOptions& options,
                       int threads) {
  const std::size_t count = sources.size();
  std::vector<std::shared_ptr<Run>> runs(count);
  std::vector<std::exception_ptr> errors(count);
  {
    py::gil_scoped_release release;
    const std::size_t workers =
        std::max<std::size_t>(1, std::min<std::size_t>(static_cast<std::size_t>(threads), count));
    std::atomic<std::size_t> next{0};
    const auto work = [&] {
      for (std::size_t i; (i = next.fetch_add(1)) < count;) {
        try {
          runs[i] = run_one(sources[i], options, workers > 1);
        } catch (...) {
          errors[i] = std::current_exception();
        }
      }
    };
    std::vector<std::thread> pool;
    for (std::size_t w = 1; w < workers; ++w) pool.emplace_back(work);
    work();
    for (auto& t : pool) t.join();
  }
  py::list out;
  for (std::size_t i = 0; i < count; ++i)
    out.append(errors[i] ? python_error(errors[i]) : py::cast(runs[i]));
  return out;
}

// The traces as one (samples, 5, recorded) array: the result's rows are the rows of this
// array (V.., Q.., Vn.., E.., P.. of the recorded agents), copied once into one block.
py::array_t<double> traces(const Run& run) {
  const auto& rows = run.result().rows;
  const auto k = static_cast<py::ssize_t>(run.result().recorded.size());
  py::array_t<double> a({static_cast<py::ssize_t>(rows.size()), py::ssize_t{5}, k});
  double* out = a.mutable_data();
  for (const auto& row : rows) out = std::copy(row.begin(), row.end(), out);
  return a;
}

// The network plant's frequencies f (Hz) as a (samples, recorded) array, copied; None for the
// other plants.
py::object frequency(const Run& run) {
  if (!run.network) return py::none();
  const auto& f = run.network->frequency_hz;
  const auto k = static_cast<py::ssize_t>(run.network->base.recorded.size());
  py::array_t<double> a({static_cast<py::ssize_t>(f.size()), k});
  double* out = a.mutable_data();
  for (const auto& row : f) out = std::copy(row.begin(), row.end(), out);
  return a;
}

void write_outputs(const Run& run, const std::string& out_dir) {
  const fs::path out(out_dir);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw RunFailure("cannot create output directory: " + ec.message(), out.string());
  // OutputFile holds views: the texts live in these locals until written.
  const std::string timeseries = run.timeseries_csv(), summary = run.summary_json();
  const OutputFile pair[] = {{out / "timeseries.csv", timeseries}, {out / "summary.json", summary}};
  write_files_atomic(pair);
}

py::tuple plot(const std::string& out_dir, const std::string& python, const std::string& script,
               bool quiet) {
  PlotOptions options;
  options.python = python;
  options.script = script;
  options.quiet = quiet;
  PlotOutcome outcome;
  {
    py::gil_scoped_release release;
    outcome = plot_results(out_dir, options);
  }
  return py::make_tuple(outcome.ok, outcome.message, outcome.warnings);
}

}  // namespace

void register_simulate(py::module_& m) {
  py::class_<RunOptions>(m, "RunOptions")
      .def(py::init([](std::vector<std::string> record, bool allow_unstable, bool record_none) {
             RunOptions o;
             o.record = std::move(record);
             o.allow_unstable = allow_unstable;
             o.record_none = record_none;
             return o;
           }),
           py::arg("record"), py::arg("allow_unstable"), py::arg("record_none"));
  py::class_<Run, std::shared_ptr<Run>>(m, "Run")
      .def("summary_json", &Run::summary_json)
      .def("timeseries_csv", &Run::timeseries_csv)
      .def_property_readonly("kind", [](const Run& r) { return std::string(to_string(r.kind)); })
      .def_property_readonly("time",
                             [](py::object self) {
                               const auto& t = self.cast<const Run&>().result().times;
                               return view<double>(std::span<const double>(t), self);
                             })
      .def("traces", &traces)
      .def("frequency", &frequency)
      .def_property_readonly("agents",
                             [](const Run& r) {
                               std::vector<std::string> ids;
                               for (NodeIndex i : r.result().recorded)
                                 ids.push_back(r.model.graph.id(i));
                               return ids;
                             })
      .def_property_readonly("completed", [](const Run& r) { return r.result().completed; })
      .def_property_readonly("failure", [](const Run& r) { return r.result().failure; })
      .def_property_readonly("warnings", [](const Run& r) { return r.warnings; })
      .def_property_readonly("scenario_file", [](const Run& r) { return r.scenario.file; })
      .def("write", &write_outputs, py::arg("out_dir"));
  m.def("simulate_many", &simulate_many, py::arg("sources"), py::arg("options"),
        py::arg("threads"));
  m.def("plot", &plot, py::arg("out_dir"), py::arg("python"), py::arg("script"), py::arg("quiet"));
}

}  // namespace perron::python
