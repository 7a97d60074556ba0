#!/usr/bin/python3
"""A gain sweep of the paper's case through the Python module, against the CLI and a scipy peer.

    PYTHONPATH=build/python /usr/bin/python3 bench/python_sweep.py --perron build/perron

Runs COUNT (1000) copies of examples/paper_case.toml that differ in k_power (evenly spaced in
[1, 10]; the stability bound is kP > 0.65 for kE = 10, T = 10) and reports wall times of:

  simulate_many(threads=1) and simulate_many(threads=2): all COUNT runs, each the full 80 s
      case with its two load steps, every trace kept (4001 samples x 4 agents x 5 groups);
  a loop of `perron simulate FILE --no-plots --quiet` processes: --cli-count (20) runs, the
      time EXTRAPOLATED linearly to COUNT (TOML files written beforehand, untimed);
  the scipy peer: the closed loop of bench/peers/simulate_scipy.py (its make_rhs and setup,
      numpy closed-form weights) with the paper's agents, integrated by solve_ivp RK45 (the
      same Dormand-Prince 5(4) pair as perron's default table) at the scenario's rtol 1e-10,
      atol 1e-12 segment by segment between the load events, sampled on the same 4001-point
      grid: --peer-count (10) runs, EXTRAPOLATED to COUNT.

Every figure is a wall time on this machine in this run (shared: see the load average
printed), followed by the ratios. The peer's final state is checked against perron's summary.
"""

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "peers"))

import perron  # noqa: E402  (PYTHONPATH=build/python)


def sweep(count):
    base = tomllib.loads(perron.paper_case())
    out = []
    for k in np.linspace(1.0, 10.0, count):
        d = copy.deepcopy(base)
        d["control"]["k_power"] = float(k)
        out.append(d)
    return out


def time_many(scenarios, threads, traces=True):
    """(wall s, CPU s of this process, the runs)."""
    t0, c0 = time.perf_counter(), time.process_time()
    runs = perron.simulate_many(scenarios, threads=threads, traces=traces)
    return time.perf_counter() - t0, time.process_time() - c0, runs


def time_cli(cli, scenarios, directory):
    files = []
    for k, d in enumerate(scenarios):
        path = os.path.join(directory, f"sweep{k}.toml")
        with open(path, "w", encoding="utf-8") as f:
            f.write(perron._perron.toml_from_dict(d))
        files.append(path)
    t0 = time.perf_counter()
    for k, path in enumerate(files):
        subprocess.run([cli, "simulate", path, "--no-plots", "--quiet", "--out",
                        os.path.join(directory, f"out{k}")], check=True, timeout=120)
    return time.perf_counter() - t0


def peer_model(d):
    """The peer's model (simulate_scipy.setup) for a paper-case dict."""
    import common
    import simulate_scipy

    ids = [a["id"] for a in d["agent"]]
    index = {a: k for k, a in enumerate(ids)}
    src = [index[link["from"]] for link in d["link"]]
    tgt = [index[link["to"]] for link in d["link"]]
    g = common.Graph(np.array(ids), src, tgt)
    agents = {c: np.array([float(a.get(c, 0.0)) for a in d["agent"]])
              for c in ("kappa", "droop_q", "inv_capacity", "soc0", "p0", "q0", "v0")}
    agents["leader"] = np.array([1.0 if a.get("leader") else 0.0 for a in d["agent"]])
    model, x0 = simulate_scipy.setup(g, None, 0, "one", agents)
    events = {}
    for e in d["event"]:
        events.setdefault(e["time"], []).append((index[e["agent"]], e["dP"], e["dQ"]))
    return model, x0, events


def peer_run(d):
    """One paper-case run with solve_ivp: segments between events, the paper's load steps
    (P += dP, Q += dQ, Vn unchanged) applied between them."""
    from scipy.integrate import solve_ivp
    import simulate_scipy

    c, s = d["control"], d["scenario"]
    # The peer's gains are module constants: set them to this scenario's.
    simulate_scipy.KV, simulate_scipy.KQG = c["k_voltage"], c["k_reactive"]
    simulate_scipy.KPG, simulate_scipy.KE = c["k_power"], c["k_energy"]
    simulate_scipy.TS, simulate_scipy.E0 = c["time_scale"], c["soc_reference"]
    model, x, events = peer_model(d)
    rhs, _ = simulate_scipy.make_rhs(*model)
    n = len(x) // 4
    grid = np.round(np.arange(0.0, s["duration"] + 1e-9, s["output_interval"]), 10)
    cuts = [0.0] + sorted(t for t in events if 0 < t < s["duration"]) + [s["duration"]]
    samples = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        for k, dp, dq in events.get(a, []):
            x[n + k] += dq
            x[3 * n + k] += dp
        # The grid points of [a, b), and b itself: the state the next event acts on (the
        # row at an event time holds the state after the event, as in perron's output).
        last = b == s["duration"]
        inner = grid[(grid >= a) & (grid < b)]
        t_eval = np.append(inner, b) if not last or inner[-1] < b else inner
        sol = solve_ivp(rhs, (a, b), x, method="RK45", rtol=d["solver"]["rtol"],
                        atol=d["solver"]["atol"], t_eval=t_eval)
        if not sol.success:
            raise SystemExit(f"solve_ivp failed: {sol.message}")
        samples.append(sol.y if last else sol.y[:, :-1])
        x = sol.y[:, -1].copy()
    return x, sum(y.shape[1] for y in samples)


def main():
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--perron", default=os.path.join(HERE, os.pardir, "build", "perron"),
                   help="the CLI of the same build")
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--cli-count", type=int, default=20)
    p.add_argument("--peer-count", type=int, default=10)
    p.add_argument("--json", action="store_true", help="one JSON line instead of the table")
    a = p.parse_args()
    scenarios = sweep(a.count)
    load = os.getloadavg()

    t1, cpu1, runs1 = time_many(scenarios, 1)
    t2, cpu2, runs2 = time_many(scenarios, 2)
    t1_bare, _, _ = time_many(scenarios, 1, traces=False)
    t2_bare, _, bare = time_many(scenarios, 2, traces=False)
    assert all(b.summary == r.summary for b, r in zip(bare[::97], runs1[::97]))
    deterministic = all(r.summary == s.summary and r.timeseries_csv() == s.timeseries_csv()
                        for r, s in zip(runs1[::97], runs2[::97]))
    assert all(r.completed for r in runs1)

    pick = np.linspace(0, a.count - 1, a.cli_count).astype(int)
    with tempfile.TemporaryDirectory(prefix="perron-sweep-") as tmp:
        t_cli = time_cli(a.perron, [scenarios[k] for k in pick], tmp)
    t_cli_full = t_cli * a.count / a.cli_count

    pick = np.linspace(0, a.count - 1, a.peer_count).astype(int)
    t0 = time.perf_counter()
    finals = [peer_run(scenarios[k]) for k in pick]
    t_peer = time.perf_counter() - t0
    t_peer_full = t_peer * a.count / a.peer_count
    # The peer solves the same problem: its final SoC and P agree with perron's summary.
    worst = 0.0
    for (x, samples), k in zip(finals, pick):
        n = len(x) // 4
        s = runs1[k].summary
        worst = max(worst, np.max(np.abs(x[2 * n:3 * n] - s["soc"]["final"])),
                    np.max(np.abs(x[3 * n:] - s["active_power"]["final"])))
        assert samples == len(runs1[k].time)
    assert worst < 1e-6, f"the peer disagrees with perron by {worst}"

    record = {
        "count": a.count, "load_average": load, "cpus": os.cpu_count(),
        "simulate_many_1_thread_s": t1, "simulate_many_2_threads_s": t2,
        "simulate_many_1_thread_cpu_s": cpu1, "simulate_many_2_threads_cpu_s": cpu2,
        "no_traces_1_thread_s": t1_bare, "no_traces_2_threads_s": t2_bare,
        "thread_speedup": t1 / t2, "deterministic_across_threads": deterministic,
        "cli_processes_timed": a.cli_count, "cli_loop_s_extrapolated": t_cli_full,
        "peer_runs_timed": a.peer_count, "scipy_peer_s_extrapolated": t_peer_full,
        "cli_over_python_2_threads": t_cli_full / t2,
        "peer_over_python_2_threads": t_peer_full / t2,
        "peer_over_python_1_thread": t_peer_full / t1,
        "peer_max_final_difference": worst,
    }
    if a.json:
        print(json.dumps(record))
        return
    print(f"{a.count} paper-case runs, k_power in [1, 10]; load average {load[0]:.1f} "
          f"on {os.cpu_count()} CPUs")
    print(f"  perron.simulate_many, 1 thread    {t1:8.2f} s  ({1e3 * t1 / a.count:.1f} ms/run; "
          f"{cpu1:.2f} s of CPU)")
    print(f"  perron.simulate_many, 2 threads   {t2:8.2f} s  (speed-up {t1 / t2:.2f}; "
          f"{cpu2:.2f} s of CPU; same results: {deterministic})")
    print(f"  the same without traces           {t1_bare:8.2f} s (1 thread), {t2_bare:.2f} s "
          f"(2 threads)  (traces=False: summaries only)")
    print(f"  perron simulate processes         {t_cli_full:8.2f} s  (extrapolated from "
          f"{a.cli_count} runs: {t_cli:.2f} s)")
    print(f"  scipy peer (solve_ivp RK45)       {t_peer_full:8.2f} s  (extrapolated from "
          f"{a.peer_count} runs: {t_peer:.2f} s; final state within {worst:.1e})")
    print(f"  ratios: CLI loop / Python (2 threads) {t_cli_full / t2:.1f}, scipy peer / Python "
          f"(2 threads) {t_peer_full / t2:.1f}, scipy peer / Python (1 thread) "
          f"{t_peer_full / t1:.1f}")


if __name__ == "__main__":
    main()
