#pragma once
// Stability of a whole model and the policy built on it: the verdict over the three loops, the
// refusal of unstable gains, and the analysis of one graph and target (`perron analyze
// --graph`), so that every front end applies the same rules.
//
// The simulated law (control_law.hpp) in the coordinates (V, Q, Ed, P), V = Vn - KQ Q,
// Ed = (E0 - E)/KP, is block diagonal (see tests/analysis_law_test.cc):
//   V'  = kV (Wv/lV - I - B) V + kV B (kappa o Vr)
//   Q'  = kQ (Wq/lQ - I) Q
//   Ed' = P / T,   P' = -kP L P - kE L Ed,   L = I - Wp/lP
// so the Jacobian of closed_loop_rhs has exactly the union of the three loops' spectra.
#include <optional>
#include <span>
#include <string>

#include "perron/closed_loop.hpp"
#include "perron/graph.hpp"
#include "perron/stability.hpp"
#include "perron/weights.hpp"

namespace perron {

struct ModelStabilityOptions {
  // Spectra are computed (densely) up to this many agents. Above it none is computed: Arnoldi
  // takes ~10 s per model at 5000 agents and minutes at 10^4, and on large kP does not converge
  // at all (`perron analyze --graph` runs it on request, up to 5000 agents).
  NodeIndex dense_max_nodes = kDenseSpectrumMaxNodes;
  // Throws InputError naming the violated constraint (dense_max_nodes >= 0).
  void validate() const;
};

// Stability figures of the three loops of a model, as they go into summaries.
// Above options.dense_max_nodes agents no spectrum is computed: the first-order loops are stable
// by theorem (I + B - W/l is a non-singular M-matrix when some b_i > 0, which build_closed_loop
// requires; W/l - I has a simple zero eigenvalue and the rest in the open left half plane on a
// strongly connected graph), their decay rates are unknown (NaN), and the second-order gain
// condition is unverified (gain_bound and condition_holds empty).
struct ModelStability {
  bool spectra_computed = true;
  LoopSpectrum voltage;
  LoopSpectrum reactive;
  SecondOrderAnalysis soc;
  // The verdict over the three loops: false when some loop is known not to be stable, true when
  // all three are verified stable, empty (unverified) otherwise: an unverified second-order
  // condition is never read as stable.
  std::optional<bool> verdict() const;
};

ModelStability analyze_model(const ClosedLoopModel& model,
                             const ModelStabilityOptions& options = {});

// Why the model's gains must not be simulated (a loop verified not stable), or nothing when no
// loop is known to be unstable (an unverified condition is not a reason to refuse: callers warn
// on !spectra_computed). The text names the loop and, for the second-order loop, the bound and the
// smallest stable k_power for the given k_energy and time_scale.
std::optional<std::string> instability_reason(const ModelStability& stability,
                                              const ControlGains& gains);

// ---- One graph and target ---------------------------------------------------------------------

// Analysis of the loops a designed weight set W (eigenvalue lambda) gives, without a scenario:
// the leaderless first-order loop g (W/l - I), the pinned one g (W/l - I - B) with one leader
// (b = 1 at `leader`), and the second-order loop with gains kP, kE and time scale T.
struct GraphAnalysisOptions {
  std::optional<std::string> leader;  // id of the pinned agent; default: the first node
  double gain = 1.0;                  // g of the first-order loops
  double k_power = 1.0;               // kP
  double k_energy = 1.0;              // kE
  double time_scale = 1.0;            // T
  // Dense spectra up to this many agents; above it Arnoldi (Spectra) gives the rightmost
  // `rightmost_count` eigenvalues with a converged flag, and the gain bound is unknown.
  NodeIndex dense_max_nodes = kDenseSpectrumMaxNodes;
  int rightmost_count = 6;
  // Throws InputError naming the violated constraint: gains and time scale finite and > 0,
  // dense_max_nodes >= 0, rightmost_count >= 1, leader (if given) not empty.
  void validate() const;
};

struct GraphAnalysis {
  NodeIndex leader = 0;  // index of the pinned agent
  LoopSpectrum leaderless;
  LoopSpectrum pinned;
  SecondOrderAnalysis second_order;
};

// Throws InputError (file: `graph_file`) when options are invalid or the leader is not an agent.
GraphAnalysis analyze_graph(const Graph& graph, const WeightDesign& design,
                            const GraphAnalysisOptions& options,
                            const std::string& graph_file = {});

}  // namespace perron
