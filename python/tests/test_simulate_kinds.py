"""simulate() on the other two kinds of run of `perron simulate`'s pipeline (run_scenario):
the AC network plant ([plant] model = "network") and the agent-level simulator with faults (a
[communication] table). Each equals the CLI on the same file: summary == summary.json,
timeseries_csv() == timeseries.csv byte for byte, and the arrays are the CSV's columns
(including the network's f[id], traces["f"])."""

import numpy as np
import pytest
import tomllib

import perron
from conftest import EXAMPLES
from test_simulate import cli_run, traces_from_csv

NETWORK = f"{EXAMPLES}/network/bidram_4der.toml"
FAULT = f"{EXAMPLES}/faults/link_failure.toml"


def columns(header, data, name, agents):
    idx = [header.index(f"{name}[{a}]") for a in agents]
    return data[:, idx]


@pytest.mark.parametrize("path, kind", [(NETWORK, "network"), (FAULT, "agents")])
def test_the_run_equals_the_cli(cli, path, kind):
    summary, csv = cli_run(cli, path)
    r = perron.simulate(path)
    assert r.kind == kind and r.completed
    assert r.summary == summary
    assert r.timeseries_csv() == csv
    header, data = traces_from_csv(csv)
    assert np.array_equal(r.time, data[:, 0])
    for group in perron.TRACE_GROUPS:
        assert np.array_equal(r.traces[group], columns(header, data, group, r.agents))
    if kind == "network":
        assert summary["plant"] == "network"
        f = r.traces["f"]
        assert f.shape == (len(r.time), len(r.agents))
        assert np.array_equal(f, columns(header, data, "f", r.agents))
        # Hz, not per unit: near the nominal frequency the summary names.
        nominal = summary["frequency"]["nominal_hz"]
        assert np.all(np.abs(f - nominal) < 0.05 * nominal)
        assert f[-1].max() - f[-1].min() <= summary["frequency"]["final_max_deviation_hz"] * 2
    else:
        assert "f" not in r.traces
        assert "communication" in summary and summary["events"]


def test_a_fault_scenario_as_a_dict_is_the_same_run():
    with open(FAULT, "rb") as f:
        d = tomllib.load(f)
    a, b = perron.simulate(FAULT), perron.simulate(d)
    assert b.kind == "agents"
    assert a.summary == b.summary and a.timeseries_csv() == b.timeseries_csv()


def test_record_and_no_traces_on_the_network_plant(cli):
    summary, csv = cli_run(cli, NETWORK, "--record", "DER3,DER1")
    r = perron.simulate(NETWORK, record=["DER3", "DER1"])
    assert r.agents == ["DER3", "DER1"] and r.timeseries_csv() == csv and r.summary == summary
    header, data = traces_from_csv(csv)
    assert np.array_equal(r.traces["f"], columns(header, data, "f", r.agents))
    bare = perron.simulate(NETWORK, traces=False)
    assert bare.summary == perron.simulate(NETWORK).summary
    assert bare.traces["f"].shape[1] == 0


def test_simulate_many_mixes_the_kinds_deterministically():
    sources = [NETWORK, FAULT, f"{EXAMPLES}/paper_case.toml"]
    singles = [perron.simulate(s) for s in sources]
    batch = perron.simulate_many(sources, threads=2)
    assert [r.kind for r in batch] == ["network", "agents", "continuous"]
    for r, s in zip(batch, singles):
        assert r.summary == s.summary and r.timeseries_csv() == s.timeseries_csv()
