#pragma once
// Reader of MATPOWER case files (.m, format version 2): the data statements
//     mpc.baseMVA = 10;
//     mpc.bus = [ ... ];   mpc.gen = [ ... ];   mpc.branch = [ ... ];
// with MATLAB's comments (%), rows ended by ';' or a new line, elements separated by blanks,
// tabs or commas, and '...' continuation. The reader does not run MATLAB: any other statement
// (e.g. the unit conversion that case33bw.m does in code) is code it cannot honour, so such a
// file needs a declared unit option, and without one it is an error naming the first code line.
//
// Units (MatpowerUnits):
//   kPu     MATPOWER's own: r, x, b in p.u. on baseMVA and the bus's baseKV; Pd, Qd, Gs, Bs in
//           MW / Mvar (MW at V = 1 for Gs, Bs).
//   kOhmKw  distribution feeders as published (case33bw): r, x in ohm, b in siemens, Pd, Qd,
//           Gs, Bs in kW / kvar; converted with Z_base = baseKV^2 / baseMVA of the line's
//           buses (which must then have the same baseKV) and S_base = 1000 baseMVA kW.
// Supported content: PQ buses (type 1), one reference bus (type 3, the slack); a generator at
// the slack bus sets its voltage (Vg); branches without off-nominal taps or phase shift
// (ratio 0 or 1, angle 0); branches with status 0 are left out. Anything else is an
// InputError with FILE:LINE (PV buses, transformers: not yet).
#include <optional>
#include <string>

#include "perron/network/network.hpp"

namespace perron::network {

enum class MatpowerUnits { kPu, kOhmKw };

// Parses "pu" or "ohm-kw" (InputError naming the value otherwise).
MatpowerUnits parse_matpower_units(const std::string& text);

struct MatpowerOptions {
  // Declared units; unset means "pu", and a file with code statements is then refused.
  std::optional<MatpowerUnits> units;
  double frequency_hz = 60.0;  // MATPOWER files carry no frequency
  void validate() const;
};

// Reads and validates a case file: InputError "FILE:LINE: ..." on malformed or unsupported
// content, and an InputError naming the file when it cannot be opened.
Network read_matpower(const std::string& path, const MatpowerOptions& options = {});
// The same from text; `name` is used in messages in place of a path.
Network parse_matpower(const std::string& text, const std::string& name,
                       const MatpowerOptions& options = {});

}  // namespace perron::network
