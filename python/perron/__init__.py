"""perron: weights with a prescribed Perron vector, Perron roots, stability analysis and
simulation of battery fleets under distributed multiconsensus control -- the C++ core of the
``perron`` CLI, called from Python.

    import numpy as np, perron
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [0, 2]])   # (source, target) rows
    d = perron.design_weights(edges, [1.12, 1.05, 1.01, 1.1], n=4)
    d.weights            # scipy.sparse.csr_matrix, W[i, j] = w_ij for the link j -> i
    r = perron.simulate(perron.paper_case())        # a path, a TOML string or a dict
    r.summary["soc"]["balance_spread"], r.traces["E"]   # summary.json; time x agent arrays

Results carry the CLI's keys (``perron weights``, ``analyze``, ``simulate``'s summary.json);
bad input raises :class:`InputError` (a ValueError) with the CLI's message.

Copies: design_weights' W.data is the library's weight array and W.indices the graph's
in-neighbour array (no copy; scipy converts the n + 1 row offsets to its index dtype);
centrality's vector and a simulation's time are the library's arrays (no copy). A
simulation's traces are copied once, on first access, from the simulator's per-sample rows
into one (samples, 5, agents) block; traces["V"] etc. are views into it (a network run's
traces["f"] is copied on its own from the plant's per-sample frequencies).

simulate() runs the CLI's pipeline (the library's run_scenario): the continuous closed loop, the
agent-level sampled simulator (scenarios with a [communication] table: delays, losses, faults)
or the AC network plant ([plant] model = "network"), with the summary.json and timeseries.csv
of that kind of run.
"""

import json
import os
import sys
import warnings

import numpy as np

from ._errors import InputError, RunFailure
from . import _perron
from ._graphs import as_graph, as_target

__all__ = ["InputError", "RunFailure", "design_weights", "centrality", "analyze", "simulate",
           "simulate_many", "plot", "paper_case", "Design", "Centrality", "Simulation"]

TRACE_GROUPS = ("V", "Q", "Vn", "E", "P")


class Design:
    """Weights W (scipy.sparse.csr_matrix; W[i, j] = w_ij for the link j -> i), the eigenvalue
    lambda, rho(Z) (None unless certified) and the certificate (the CLI's keys)."""

    def __init__(self, weights, eigenvalue, spectral_radius, certificate, nodes, method):
        self.weights = weights
        self.eigenvalue = eigenvalue
        self.spectral_radius = spectral_radius
        self.certificate = certificate
        self.nodes = nodes
        self.method = method

    def __repr__(self):
        return (f"Design({len(self.nodes)} agents, {self.weights.nnz} links, "
                f"eigenvalue={self.eigenvalue!r}, "
                f"max_residual={self.certificate['max_residual']!r})")


class Centrality:
    """Perron root and vector of Z (``perron centrality``): vector (unit 2-norm, node order),
    spectral_radius, bounds (Collatz-Wielandt), primitive, period, iterations, nodes."""

    def __init__(self, nodes, **fields):
        self.nodes = nodes
        self.vector = fields["vector"]
        self.spectral_radius = fields["spectral_radius"]
        self.bounds = fields["bounds"]
        self.primitive = fields["primitive"]
        self.period = fields["period"]
        self.iterations = fields["iterations"]

    def __repr__(self):
        return (f"Centrality({len(self.nodes)} agents, spectral_radius="
                f"{self.spectral_radius!r}, primitive={self.primitive})")


class Simulation:
    """One simulation: summary (dict, exactly summary.json), time (1-D), traces ({"V", "Q",
    "Vn", "E", "P"} -> time x agent arrays; network runs add "f", the inverters' frequencies in
    Hz), agents (the recorded ids, the traces' columns), kind ("continuous", "agents" for a
    scenario with [communication], "network" for [plant] model = "network"), completed,
    failure, warnings (the CLI's warnings)."""

    def __init__(self, run):
        self._run = run
        self.summary = json.loads(run.summary_json())
        self.time = run.time
        self._traces = None
        self.agents = run.agents
        self.kind = run.kind
        self.completed = run.completed
        self.failure = run.failure
        self.warnings = run.warnings

    @property
    def traces(self):
        """{"V", "Q", "Vn", "E", "P"} -> (samples, agents) arrays: views into one block
        copied from the simulator's rows on first access (a sweep that reads only summaries
        never pays for it). A network run adds "f": each recorded inverter's frequency (Hz),
        timeseries.csv's f[id] columns."""
        if self._traces is None:
            block = self._run.traces()
            self._traces = {g: block[:, k, :] for k, g in enumerate(TRACE_GROUPS)}
            f = self._run.frequency()
            if f is not None:
                self._traces["f"] = f
        return self._traces

    def timeseries_csv(self):
        """timeseries.csv, byte for byte as `perron simulate` writes it."""
        return self._run.timeseries_csv()

    def write(self, out_dir):
        """Writes out_dir/timeseries.csv and out_dir/summary.json as the CLI does."""
        self._run.write(os.fspath(out_dir))

    def __repr__(self):
        return (f"Simulation({self.summary['scenario']!r}, {len(self.summary['agents'])} agents, "
                f"{len(self.time)} samples, completed={self.completed})")


def paper_case():
    """The TOML text of the paper's case (examples/paper_case.toml, built into the CLI)."""
    return _perron.paper_case_toml()


def design_weights(graph, target, eigenvalue=None, method="min-norm", *, n=None, ids=None):
    """`perron weights`: weights with the Perron vector ``target`` for ``eigenvalue``
    (default rho(Z), certified). ``graph``: an (m, 2) integer array of (source, target) rows
    with ``n=``, a scipy.sparse 0/1 matrix (Z[i, j] = 1 for j -> i) or a networkx DiGraph;
    ``target``: 1-D, node order. The GIL is released while the library computes."""
    import scipy.sparse

    g = as_graph(graph, n, ids)  # a new Graph: W's index arrays are views into it
    v = as_target(target, g.num_nodes)
    if eigenvalue is not None:
        if isinstance(eigenvalue, (bool, np.bool_)) or not isinstance(
                eigenvalue, (int, float, np.integer, np.floating)):
            raise InputError(f"eigenvalue must be a number, got {type(eigenvalue).__name__}")
        eigenvalue = float(eigenvalue)
    data, indices, indptr, lam, rho, certificate = _perron.design_weights(
        g, v, eigenvalue, method)
    n_agents = g.num_nodes
    w = scipy.sparse.csr_matrix((data, indices, indptr), shape=(n_agents, n_agents), copy=False)
    return Design(w, lam, rho, json.loads(certificate), list(g.ids), method)


def centrality(graph, *, n=None, ids=None):
    """`perron centrality`: the Perron root and vector of Z."""
    g = as_graph(graph, n, ids)
    return Centrality(list(g.ids), **_perron.centrality(g))


def _source(scenario, name=None):
    """A ScenarioSource for a path, TOML text or dict."""
    if isinstance(scenario, dict):
        return _perron.ScenarioSource(False, _perron.toml_from_dict(scenario),
                                      _perron.DICT_SCENARIO_NAME)
    if isinstance(scenario, os.PathLike):
        return _perron.ScenarioSource(True, os.fspath(scenario))
    if isinstance(scenario, str):
        # TOML text has a line break or an '=' that a file name does not; else it is a path.
        if ("\n" in scenario or "=" in scenario) and not os.path.exists(scenario):
            return _perron.ScenarioSource(False, scenario, name or "<string>")
        return _perron.ScenarioSource(True, scenario)
    raise InputError("a scenario is a path, TOML text or a dict, got " + type(scenario).__name__)


def _raise(error, index=None):
    if isinstance(error, InputError) and error.file == _perron.DICT_SCENARIO_NAME:
        error.file, error.line = None, None  # lines of generated TOML, not the user's
    if index is not None:
        error.index = index
    raise error


def analyze(scenario=None, *, graph=None, target=None, leader=None, gain=1.0, k_power=1.0,
            k_energy=1.0, time_scale=1.0, n=None, ids=None):
    """`perron analyze`: a dict with the CLI's JSON keys, for a scenario (path, TOML text or
    dict: its [control] gains) or for ``graph=`` and ``target=`` (weights designed with
    lambda = rho(Z); gains ``gain`` of the first-order loops, ``k_power``, ``k_energy``,
    ``time_scale`` of the second-order loop; ``leader`` the pinned agent's id, default the
    first)."""
    if scenario is not None:
        if graph is not None or target is not None or leader is not None:
            raise InputError("give either a scenario or graph= and target=, not both")
        try:
            return json.loads(_perron.analyze_scenario(_source(scenario)))
        except InputError as e:
            _raise(e)
    if graph is None or target is None:
        raise InputError("analyze needs a scenario or both graph= and target=")
    g = as_graph(graph, n, ids)
    v = as_target(target, g.num_nodes)
    numbers = {"gain": gain, "k_power": k_power, "k_energy": k_energy, "time_scale": time_scale}
    for key, value in numbers.items():
        if isinstance(value, (bool, np.bool_)) or not isinstance(
                value, (int, float, np.integer, np.floating)):
            raise InputError(f"{key} must be a number, got {type(value).__name__}")
    return json.loads(_perron.analyze_graph(g, v, None if leader is None else str(leader),
                                            *(float(x) for x in numbers.values())))


def _threads(threads):
    if threads is None:
        return os.cpu_count() or 1
    if isinstance(threads, (bool, np.bool_)) or not isinstance(threads, (int, np.integer)) \
            or threads < 1:
        raise InputError(f"threads must be an integer >= 1, got {threads!r}")
    return int(threads)


def _run_options(record, allow_unstable, traces=True):
    if record is None:
        record = []
    elif isinstance(record, str):
        record = [record]
    return _perron.RunOptions([str(r) for r in record], bool(allow_unstable), not traces)


def _warn(sim):
    for w in sim.warnings:
        warnings.warn(w, RuntimeWarning, stacklevel=3)


def simulate(scenario=None, *, record=None, allow_unstable=False, traces=True):
    """`perron simulate` without files: scenario = a path, TOML text or a dict with the same
    keys as the file (default: the paper's case). ``record``: agent ids whose traces are kept
    (default the scenario's [output] record, else all). Unstable gains are refused unless
    ``allow_unstable``. ``traces=False`` keeps no trace (``agents`` is then empty and every
    trace has no column; the summary is the same). The GIL is released during the run. A run that stops early (solver
    failure, divergence) is returned with ``completed`` False, as summary.json says."""
    if scenario is None:
        scenario = _perron.ScenarioSource(False, _perron.paper_case_toml(),
                                          "paper_case.toml (built in)")
    else:
        scenario = _source(scenario)
    (out,) = _perron.simulate_many([scenario], _run_options(record, allow_unstable, traces), 1)
    if isinstance(out, BaseException):
        _raise(out)
    sim = Simulation(out)
    _warn(sim)
    return sim


def simulate_many(scenarios, threads=None, *, record=None, allow_unstable=False, traces=True):
    """Runs every scenario (paths, TOML texts or dicts) on ``threads`` worker threads (default:
    one per CPU) with the GIL released, and returns the Simulations in the given order. The
    results do not depend on ``threads``. If a scenario fails, the error of the first failing
    one (by position, with its ``index``) is raised after all have run. ``record``,
    ``allow_unstable`` and ``traces`` apply to every scenario, as in :func:`simulate`."""
    sources = [_source(s) for s in scenarios]
    outs = _perron.simulate_many(sources, _run_options(record, allow_unstable, traces),
                                 _threads(threads))
    for k, out in enumerate(outs):
        if isinstance(out, BaseException):
            _raise(out, k)
    sims = [Simulation(out) for out in outs]
    for sim in sims:
        _warn(sim)
    return sims


def _plot_script():
    here = os.path.dirname(os.path.abspath(__file__))
    # Installed: a copy inside the package; build tree: the CLI's copy beside the package.
    for path in (os.path.join(here, "perron_plot.py"),
                 os.path.join(os.path.dirname(here), "perron_plot.py")):
        if os.path.isfile(path):
            return path
    raise RunFailure("plotting module perron_plot.py not found beside the package " + here)


def plot(result, out_dir, *, quiet=False):
    """The CLI's figures for a Simulation: writes out_dir/timeseries.csv and
    out_dir/summary.json (as `perron simulate` does), then runs the CLI's figure module
    (perron_plot.py, under this interpreter) into out_dir/figures. Returns the figure paths."""
    if not isinstance(result, Simulation):
        raise InputError("plot needs a Simulation (from perron.simulate), got "
                         + type(result).__name__)
    out_dir = os.fspath(out_dir)
    result.write(out_dir)
    ok, message, plot_warnings = _perron.plot(out_dir, sys.executable, _plot_script(), quiet)
    for w in plot_warnings:
        warnings.warn(w, RuntimeWarning, stacklevel=2)
    if not ok:
        raise RunFailure(message)
    figures = os.path.join(out_dir, "figures")
    return sorted(os.path.join(figures, f) for f in os.listdir(figures))
