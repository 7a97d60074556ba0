#pragma once
// The files a simulation writes: timeseries.csv and summary.json (formats in the README).
#include <string>

#include "perron/closed_loop.hpp"
#include "perron/scenario.hpp"
#include "perron/simulator.hpp"
#include "perron/stability.hpp"

namespace perron {

// Stability figures of the three loops of a model, as they go into summaries.
// Above kDenseSpectrumMaxNodes agents no spectrum is computed (Arnoldi on the clustered spectra of
// large fleets does not converge in useful time): the first-order loops are stable by theorem
// (I + B - W/l is a non-singular M-matrix when some b_i > 0; W/l - I has a simple zero
// eigenvalue and the rest in the open left half plane on a strongly connected graph), their decay
// rates are unknown (NaN), and the second-order gain condition is unverified (empty).
struct ModelStability {
  bool spectra_computed = true;
  LoopSpectrum voltage;
  LoopSpectrum reactive;
  SecondOrderAnalysis soc;
  bool all_stable() const {
    const bool soc_ok =
        spectra_computed ? soc.closed_loop.stable && soc.condition_holds.value_or(true) : true;
    return voltage.stable && reactive.stable && soc_ok;
  }
};
ModelStability analyze_model(const ClosedLoopModel& model);

// `time,V[id]..,Q[id]..,Vn[id]..,E[id]..,P[id]..` for the recorded agents, one row per sample.
// Numbers are written in shortest round-trip form, so equal results give equal bytes.
std::string timeseries_csv(const ClosedLoopModel& model, const SimulationResult& result);

// summary.json (pretty-printed, stable key order). Non-finite numbers become null.
std::string summary_json(const Scenario& scenario, const ClosedLoopModel& model,
                         const SimulationResult& result, const ModelStability& stability);

}  // namespace perron
