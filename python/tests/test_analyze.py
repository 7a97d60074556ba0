"""analyze() against `perron analyze` on the same scenario or graph and target."""

import numpy as np
import pytest
import tomllib

import perron
from conftest import EXAMPLES, edge_csv, ring_with_chords, target_csv


@pytest.mark.parametrize("name", ["paper_case.toml", "consensus.toml", "containment.toml"])
def test_scenario_analysis_equals_the_cli(cli, name):
    path = f"{EXAMPLES}/{name}"
    doc = cli.json("analyze", path)
    assert perron.analyze(path) == doc
    with open(path, encoding="utf-8") as f:
        text = f.read()
    assert perron.analyze(text) == doc  # TOML text
    assert perron.analyze(tomllib.loads(text)) == doc  # a dict with the file's keys


def test_graph_analysis_equals_the_cli(cli):
    n = 12
    edges = ring_with_chords(n, 15, seed=5)
    target = np.random.default_rng(6).uniform(0.5, 2.0, n)
    cli.write("e.csv", edge_csv(edges))
    cli.write("t.csv", target_csv(target))
    doc = cli.json("analyze", "--graph", "e.csv", "--target", "t.csv", "--leader", "3",
                   "--kP", "3", "--kE", "2.5", "--time-scale", "4", "--gain", "1.5")
    got = perron.analyze(graph=edges, target=target, n=n, leader="3", k_power=3, k_energy=2.5,
                         time_scale=4, gain=1.5)
    assert got == doc
    assert got["pinned"]["leader"] == "3"
    assert perron.analyze(graph=edges, target=target, n=n) == cli.json(
        "analyze", "--graph", "e.csv", "--target", "t.csv")


def test_the_verdict_follows_the_gain_bound():
    # The second-order loop is stable iff kP^2 T / kE exceeds the gain bound (docs/theory.md):
    # on each side of min_power_gain the verdict flips.
    with open(f"{EXAMPLES}/paper_case.toml", "rb") as f:
        d = tomllib.load(f)
    kmin = perron.analyze(d)["soc"]["min_power_gain"]
    assert kmin > 0
    for factor, stable in ((0.9, False), (1.1, True)):
        d["control"]["k_power"] = factor * kmin
        a = perron.analyze(d)
        assert a["soc"]["condition_holds"] is stable and a["stable"] is stable


def test_analyze_arguments():
    with pytest.raises(perron.InputError, match="not both"):
        perron.analyze(f"{EXAMPLES}/paper_case.toml", graph=np.array([[0, 1], [1, 0]]))
    with pytest.raises(perron.InputError, match="needs a scenario"):
        perron.analyze(graph=np.array([[0, 1], [1, 0]]))
    with pytest.raises(perron.InputError, match="must be finite and > 0"):
        perron.analyze(graph=np.array([[0, 1], [1, 0]]), target=[1, 1], k_power=-1)
    with pytest.raises(perron.InputError, match="leader"):
        perron.analyze(graph=np.array([[0, 1], [1, 0]]), target=[1, 1], leader="9")
