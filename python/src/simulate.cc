// perron._perron.simulate_many and .Run: the steps of `perron simulate` (apps/simulate.cc) for
// one or many scenarios, run on worker threads with the GIL released. Every run owns its
// scenario, model, stability figures and result (nothing is shared between threads but the
// read-only sources), and results are stored by index, so the output does not depend on the
// number of threads.
#include <fmt/core.h>

#include <atomic>
#include <exception>
#include <filesystem>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "bindings.hpp"
#include "perron/atomic_file.hpp"
#include "perron/error.hpp"
#include "perron/model_stability.hpp"
#include "perron/plotting.hpp"
#include "perron/report.hpp"
#include "perron/simulator.hpp"
#include "perron/stability.hpp"

namespace perron::python {

namespace {

namespace fs = std::filesystem;

struct RunOptions {
  std::vector<std::string> record;  // overrides [output] record (the CLI's --record)
  bool allow_unstable = false;
  // Keep no trace (SimulationOptions::record_none): the summary is the same (objectives are
  // tracked online), the run skips the per-sample rows, for sweeps that need only summaries.
  bool record_none = false;
};

struct Run {
  Scenario scenario;
  ClosedLoopModel model;
  ModelStability stability;
  SimulationResult result;
  std::vector<std::string> warnings;  // the CLI's stderr warnings, without "perron: warning: "
};

// run_simulate of apps/simulate.cc without its output files, figures and progress bar; the
// refusal of unstable gains names the Python keyword instead of --allow-unstable.
std::shared_ptr<Run> run_one(const ScenarioSource& source, const RunOptions& o, bool serial_rhs) {
  auto run = std::make_shared<Run>();
  Scenario& scenario = run->scenario;
  scenario = load_scenario_source(source);
  for (std::set<std::string> seen; const std::string& id : o.record)
    if (!seen.insert(id).second) throw InputError("record lists agent '" + id + "' twice");
  if (!o.record.empty()) scenario.record = o.record;
  run->model = scenario_model(scenario);
  // Worker threads are the parallelism of a batch: the right-hand side stays on its own thread
  // (results are bitwise identical for any OpenMP thread count, closed_loop.hpp).
  if (serial_rhs) run->model.threads = 1;
  const ClosedLoopModel& model = run->model;
  run->stability = analyze_model(model);
  if (!run->stability.spectra_computed) {
    run->warnings.push_back(fmt::format(
        "{} agents: spectra not computed (above {}); the first-order loops are stable by "
        "theorem, the second-order gain condition is not verified",
        model.num_agents(), kDenseSpectrumMaxNodes));
  }
  if (auto why = instability_reason(run->stability, scenario.gains)) {
    if (!o.allow_unstable)
      throw InputError(*why + "; pass allow_unstable=True to simulate anyway", scenario.file);
    run->warnings.push_back(*why + " — simulating anyway (allow_unstable=True)");
  }
  SimulationOptions options = scenario_options(scenario, model);
  options.record_none = o.record_none;
  run->result = simulate(model, initial_state(scenario, model), options);
  const SimulationResult& r = run->result;
  if (r.soc_out_of_range) {
    const auto& x = *r.soc_out_of_range;
    run->warnings.push_back(fmt::format(
        "SoC of agent {} left [0, 1] at t = {:g} s (E = {:.6g}); the linear model has no SoC "
        "limits",
        model.graph.id(x.agent), x.time, x.value));
  }
  if (r.solver_warnings > 0) {
    run->warnings.push_back(fmt::format("ARKODE issued {} warning(s); the first: {}",
                                        r.solver_warnings, r.first_solver_warning));
  }
  return run;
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
  const auto& rows = run.result.rows;
  const auto k = static_cast<py::ssize_t>(run.result.recorded.size());
  py::array_t<double> a({static_cast<py::ssize_t>(rows.size()), py::ssize_t{5}, k});
  double* out = a.mutable_data();
  for (const auto& row : rows) out = std::copy(row.begin(), row.end(), out);
  return a;
}

void write_outputs(const Run& run, const std::string& out_dir) {
  const fs::path out(out_dir);
  std::error_code ec;
  fs::create_directories(out, ec);
  if (ec) throw RunFailure("cannot create output directory: " + ec.message(), out.string());
  const std::string timeseries = timeseries_csv(run.model, run.result);
  const std::string summary = summary_json(run.scenario, run.model, run.result, run.stability);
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
             return RunOptions{std::move(record), allow_unstable, record_none};
           }),
           py::arg("record"), py::arg("allow_unstable"), py::arg("record_none"));
  py::class_<Run, std::shared_ptr<Run>>(m, "Run")
      .def("summary_json",
           [](const Run& r) { return summary_json(r.scenario, r.model, r.result, r.stability); })
      .def("timeseries_csv", [](const Run& r) { return timeseries_csv(r.model, r.result); })
      .def_property_readonly("time",
                             [](py::object self) {
                               const auto& t = self.cast<const Run&>().result.times;
                               return view<double>(std::span<const double>(t), self);
                             })
      .def("traces", &traces)
      .def_property_readonly("agents",
                             [](const Run& r) {
                               std::vector<std::string> ids;
                               for (NodeIndex i : r.result.recorded)
                                 ids.push_back(r.model.graph.id(i));
                               return ids;
                             })
      .def_property_readonly("completed", [](const Run& r) { return r.result.completed; })
      .def_property_readonly("failure", [](const Run& r) { return r.result.failure; })
      .def_property_readonly("warnings", [](const Run& r) { return r.warnings; })
      .def_property_readonly("scenario_file", [](const Run& r) { return r.scenario.file; })
      .def("write", &write_outputs, py::arg("out_dir"));
  m.def("simulate_many", &simulate_many, py::arg("sources"), py::arg("options"),
        py::arg("threads"));
  m.def("plot", &plot, py::arg("out_dir"), py::arg("python"), py::arg("script"), py::arg("quiet"));
}

}  // namespace perron::python
