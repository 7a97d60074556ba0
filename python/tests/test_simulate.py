"""simulate() and simulate_many() against `perron simulate` on the same scenarios: summary ==
summary.json, traces == timeseries.csv; every scenario form gives the same run; batches are
deterministic for any thread count; the GIL is released while the simulator runs."""

import io
import json
import os
import threading
import time

import numpy as np
import pytest
import tomllib

import perron
from conftest import EXAMPLES

PAPER = f"{EXAMPLES}/paper_case.toml"


def cli_run(cli, *args):
    cli.run("simulate", *args, "--out", "out", "--no-plots", "--quiet")
    out = os.path.join(cli.workdir, "out")
    with open(os.path.join(out, "summary.json"), encoding="utf-8") as f:
        summary = json.load(f)
    with open(os.path.join(out, "timeseries.csv"), encoding="utf-8") as f:
        csv = f.read()
    return summary, csv


def traces_from_csv(csv):
    header = csv.split("\n", 1)[0].split(",")
    data = np.loadtxt(io.StringIO(csv), delimiter=",", skiprows=1, ndmin=2)
    return header, data


@pytest.mark.parametrize("args", [(), (PAPER,), (f"{EXAMPLES}/containment.toml",)])
def test_simulation_equals_the_cli(cli, args):
    summary, csv = cli_run(cli, *args)
    r = perron.simulate(*args)
    assert r.summary == summary
    assert r.timeseries_csv() == csv
    header, data = traces_from_csv(csv)
    # The arrays are the CSV's numbers (shortest round-trip text: equal as doubles).
    assert np.array_equal(r.time, data[:, 0])
    k = len(r.agents)
    for g, group in enumerate(perron.TRACE_GROUPS):
        cols = slice(1 + g * k, 1 + (g + 1) * k)
        assert header[cols] == [f"{group}[{a}]" for a in r.agents]
        assert np.array_equal(r.traces[group], data[:, cols])
        assert r.traces[group].shape == (len(r.time), k)


def test_record_selects_the_trace_columns(cli):
    summary, csv = cli_run(cli, PAPER, "--record", "B3,B1")
    r = perron.simulate(PAPER, record=["B3", "B1"])
    assert r.agents == ["B3", "B1"] and r.timeseries_csv() == csv and r.summary == summary
    with pytest.raises(perron.InputError, match="record lists agent 'B1' twice"):
        perron.simulate(PAPER, record=["B1", "B1"])


def test_a_run_without_traces_has_the_same_summary():
    full, bare = perron.simulate(), perron.simulate(traces=False)
    assert bare.summary == full.summary
    assert bare.agents == [] and bare.traces["E"].shape == (len(full.time), 0)
    assert np.array_equal(bare.time, full.time)


def test_path_text_and_dict_give_the_same_run():
    with open(PAPER, encoding="utf-8") as f:
        text = f.read()
    runs = [perron.simulate(s) for s in (PAPER, text, tomllib.loads(text), perron.paper_case())]
    for r in runs[1:]:
        assert r.summary == runs[0].summary
        for g in perron.TRACE_GROUPS:
            assert np.array_equal(r.traces[g], runs[0].traces[g])


def test_the_paper_case_reaches_its_objectives():
    # Independent of the solver: the steady state the paper proves. V_i -> kappa_i V^r for the
    # pinned loop, KQ_i Q_i equal, SoC balanced, KP_i P_i equal.
    r = perron.simulate()
    with open(PAPER, "rb") as f:
        agents = tomllib.load(f)["agent"]
    kappa = np.array([a["kappa"] for a in agents])
    kq = np.array([a["droop_q"] for a in agents])
    kp = np.array([a["inv_capacity"] for a in agents])
    v, q, e, p = (r.traces[g][-1] for g in ("V", "Q", "E", "P"))
    np.testing.assert_allclose(v, kappa * 1.0, atol=1e-4)
    assert np.ptp(kq * q) < 1e-4 and np.ptp(e) < 1e-4 and np.ptp(kp * p) < 1e-4
    # The traces' groups are the state's: V = Vn - KQ Q (the droop, eq. of the plant).
    np.testing.assert_allclose(r.traces["V"], r.traces["Vn"] - kq * r.traces["Q"], rtol=0,
                               atol=1e-14)


def gain_sweep(count):
    with open(PAPER, "rb") as f:
        base = tomllib.load(f)
    base["scenario"]["duration"] = 30.0  # the load steps at 20 s stay; the one at 40 s goes
    base["event"] = [e for e in base["event"] if e["time"] < 30.0]
    out = []
    for k in np.linspace(3.0, 8.0, count):
        d = json.loads(json.dumps(base))
        d["control"]["k_power"] = float(k)
        out.append(d)
    return out


def test_simulate_many_is_deterministic_across_thread_counts():
    sweep = gain_sweep(6)
    runs = {t: perron.simulate_many(sweep, threads=t) for t in (1, 2, 3)}
    singles = [perron.simulate(s) for s in sweep]
    for t, rs in runs.items():
        assert len(rs) == len(sweep)
        for r, s in zip(rs, singles):
            assert r.summary == s.summary, t
            assert r.timeseries_csv() == s.timeseries_csv(), t
    # Different gains are different runs, in the given order.
    spreads = [r.summary["soc"]["balance_spread"] for r in runs[2]]
    assert len(set(spreads)) == len(spreads)


def test_simulate_many_reports_the_first_failing_scenario():
    sweep = gain_sweep(4)
    sweep[1]["control"]["k_power"] = -1.0
    sweep[3]["control"]["k_energy"] = -1.0
    with pytest.raises(perron.InputError) as e:
        perron.simulate_many(sweep, threads=2)
    assert e.value.index == 1 and "k_power" in e.value.message
    with pytest.raises(perron.InputError, match="threads must be an integer >= 1"):
        perron.simulate_many(sweep, threads=0)
    assert perron.simulate_many([], threads=2) == []


def test_the_gil_is_released_while_simulating():
    sweep = gain_sweep(8)
    sources = [perron._source(s) for s in sweep]
    options = perron._run_options(None, False)
    ticks, stop = [], threading.Event()

    def count():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    t = threading.Thread(target=count)
    t.start()
    try:
        time.sleep(0.01)
        begin = time.perf_counter()
        perron._perron.simulate_many(sources, options, 1)  # the native call alone
        end = time.perf_counter()
    finally:
        stop.set()
        t.join(timeout=10)
    assert end - begin > 0.02, "too short to tell"
    inside = [x for x in ticks if begin + 0.005 < x < end - 0.005]
    assert inside, "no Python thread ran during the native simulation: the GIL was held"


def test_plot_writes_the_cli_files_and_figures(tmp_path, cli):
    summary, csv = cli_run(cli)
    r = perron.simulate()
    figures = perron.plot(r, tmp_path / "run", quiet=True)
    names = sorted(os.path.basename(f) for f in figures)
    assert names == ["soc_power.png", "soc_power.svg", "voltage_reactive.png",
                     "voltage_reactive.svg"]
    for f in figures:
        assert os.path.getsize(f) > 1000
    with open(tmp_path / "run" / "timeseries.csv", encoding="utf-8") as f:
        assert f.read() == csv
    with open(tmp_path / "run" / "summary.json", encoding="utf-8") as f:
        assert json.load(f) == summary
    with pytest.raises(perron.InputError, match="plot needs a Simulation"):
        perron.plot(summary, tmp_path)
