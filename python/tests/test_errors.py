"""Bad input raises perron.InputError (a ValueError) with the CLI's message, never a crash:
the CLI is run on the same input written as files, and its one stderr line compared."""

import networkx as nx
import numpy as np
import pytest
import scipy.sparse
import tomllib

import perron
from conftest import EXAMPLES, edge_csv, ring_with_chords, target_csv

EDGES = ring_with_chords(6, 4, seed=2)
GOOD = [1.0, 2.0, 0.5, 1.5, 1.0, 3.0]


def cli_weights_error(cli, edges, target_text):
    cli.write("edges.csv", edge_csv(edges))
    cli.write("target.csv", target_text)
    return cli.error("weights", "--graph", "edges.csv", "--target", "target.csv")


def strip_location(message, file):
    """The CLI's message without its 'FILE:LINE: ' or 'FILE: ' prefix."""
    assert message.startswith(file + ":"), message
    rest = message[len(file) + 1:]
    head, _, tail = rest.partition(": ")
    return tail if head.strip().isdigit() else rest.lstrip()


def test_input_error_is_a_value_error():
    assert issubclass(perron.InputError, ValueError)
    assert issubclass(perron.RunFailure, RuntimeError)


@pytest.mark.parametrize("bad", [np.nan, -1.0, 0.0, np.inf, -0.25])
def test_bad_targets_give_the_cli_message(cli, bad):
    target = list(GOOD)
    target[3] = bad
    # The CLI reads what Python's repr writes for these values ('nan', '-1.0', 'inf').
    text = target_csv(target).replace("-1.0\n", "-1\n").replace(",0.0\n", ",0\n")
    expected = strip_location(cli_weights_error(cli, EDGES, text), "target.csv")
    for call in (lambda: perron.design_weights(EDGES, target, n=6),
                 lambda: perron.analyze(graph=EDGES, target=target, n=6)):
        with pytest.raises(perron.InputError) as e:
            call()
        assert e.value.message == expected
        assert "for agent '3' must be finite and > 0" in expected


def test_a_graph_that_is_not_strongly_connected_gives_the_cli_message(cli):
    edges = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [3, 4], [4, 3]])
    expected = strip_location(cli_weights_error(cli, edges, target_csv([1.0] * 5)), "edges.csv")
    assert expected.startswith("graph is not strongly connected: ")
    g = nx.DiGraph()
    g.add_nodes_from(range(5))
    g.add_edges_from(map(tuple, edges))
    z = scipy.sparse.csr_matrix((np.ones(6), (edges[:, 1], edges[:, 0])), shape=(5, 5))
    for graph, kw in ((edges, {"n": 5}), (g, {}), (z, {})):
        for call in (perron.design_weights, lambda gr, t, **k: perron.analyze(
                graph=gr, target=t, **k)):
            with pytest.raises(perron.InputError) as e:
                call(graph, [1.0] * 5, **kw)
            assert e.value.message == expected
        with pytest.raises(perron.InputError) as e:
            perron.centrality(graph, **kw)
        assert e.value.message == expected


def test_self_loops_and_out_of_range_indices(cli):
    loop = np.array([[0, 1], [1, 1], [1, 0]])
    expected = strip_location(cli_weights_error(cli, loop, target_csv([1.0, 1.0])), "edges.csv")
    with pytest.raises(perron.InputError) as e:
        perron.design_weights(loop, [1.0, 1.0], n=2)
    assert e.value.message == expected
    with pytest.raises(perron.InputError, match=r"out of range \[0, 3\)"):
        perron.design_weights(np.array([[0, 1], [1, 2], [2, 5]]), [1.0] * 3, n=3)
    with pytest.raises(perron.InputError, match=r"out of range"):
        perron.design_weights(np.array([[0, 1], [1, 2], [2, -1]]), [1.0] * 3, n=3)


def test_a_non_square_matrix_gives_the_matrix_market_message(cli):
    cli.write("z.mtx", "%%MatrixMarket matrix coordinate pattern general\n3 4 2\n1 2\n2 1\n")
    cli.write("t.csv", target_csv([1.0] * 3))
    expected = strip_location(cli.error("weights", "--graph", "z.mtx", "--target", "t.csv"),
                              "z.mtx")
    with pytest.raises(perron.InputError) as e:
        perron.design_weights(scipy.sparse.csr_matrix((3, 4)), [1.0] * 3)
    assert e.value.message == expected


@pytest.mark.parametrize("graph,target,kw,pattern", [
    (EDGES[:, :1], GOOD, {"n": 6}, r"shape \(m, 2\).*got shape \(10, 1\)"),
    (np.hstack([EDGES, EDGES[:, :1]]), GOOD, {"n": 6}, r"got shape \(10, 3\)"),
    (EDGES.ravel(), GOOD, {"n": 6}, r"got shape \(20,\)"),
    (EDGES, GOOD[:5], {"n": 6}, r"target has 5 values but the graph has 6 agents"),
    (EDGES, np.array([GOOD]), {"n": 6}, r"1-D array.*got shape \(1, 6\)"),
    (EDGES.astype(float), GOOD, {"n": 6}, r"integer dtype, got float64"),
    (EDGES.astype(str), GOOD, {"n": 6}, r"integer dtype, got <U"),
    (EDGES, [str(x) for x in GOOD], {"n": 6}, r"real numbers, got dtype <U"),
    (EDGES, np.array(GOOD) * 1j, {"n": 6}, r"real numbers, got dtype complex128"),
    (EDGES, [1.0, None, 1.0, 1.0, 1.0, 1.0], {"n": 6}, r"real numbers, got dtype object"),
    (EDGES, GOOD, {"n": 2.5}, r"n must be an integer"),
    (EDGES, GOOD, {"n": 6, "ids": ["a"] * 6}, r"duplicate agent id 'a'"),
    (scipy.sparse.csr_matrix(np.full((6, 6), 2.0)), GOOD, {}, r"0 or 1, got 2.0"),
    (nx.Graph([(0, 1)]), [1.0, 1.0], {}, r"must be directed"),
    ("edges.csv", GOOD, {}, r"edge array, a scipy.sparse"),
])
def test_wrong_shapes_and_dtypes(graph, target, kw, pattern):
    with pytest.raises(perron.InputError, match=pattern):
        perron.design_weights(graph, target, **kw)


def test_bad_eigenvalue_and_method():
    with pytest.raises(perron.InputError, match=r"eigenvalue lambda must be finite and > 0, "
                                                r"got nan"):
        perron.design_weights(EDGES, GOOD, float("nan"), n=6)
    with pytest.raises(perron.InputError, match="eigenvalue must be a number"):
        perron.design_weights(EDGES, GOOD, "2", n=6)
    with pytest.raises(perron.InputError, match="method must be 'min-norm' or 'pinv'"):
        perron.design_weights(EDGES, GOOD, method="lsq", n=6)


def paper_dict():
    with open(f"{EXAMPLES}/paper_case.toml", "rb") as f:
        return tomllib.load(f)


@pytest.mark.parametrize("edit", ["unknown_key", "negative_gain", "bad_agent"])
def test_scenario_errors_are_the_files(cli, edit):
    d = paper_dict()
    if edit == "unknown_key":
        d["control"]["k_pwr"] = 3.0
    elif edit == "negative_gain":
        d["control"]["k_power"] = -4.0
    else:
        d["link"][0]["to"] = "B9"
    text = perron._perron.toml_from_dict(d)
    path = cli.write("bad.toml", text)
    cli_message = cli.error("simulate", "bad.toml", "--no-plots", "--quiet")
    for scenario, file in ((path, path), (text, "<string>"), (d, None)):
        with pytest.raises(perron.InputError) as e:
            perron.simulate(scenario)
        assert e.value.message == strip_location(cli_message, "bad.toml")
        assert e.value.file == file
        if file == path:  # a file: FILE:LINE as the CLI prints it, but with the path given
            assert str(e.value) == cli_message.replace("bad.toml", path, 1)


def test_unstable_gains_are_refused_unless_allowed(cli):
    d = paper_dict()
    d["control"]["k_power"] = 0.2  # below the second-order bound for kE = 10, T = 10
    d["scenario"]["duration"] = 50.0
    path = cli.write("unstable.toml", perron._perron.toml_from_dict(d))
    cli_message = cli.error("simulate", "unstable.toml", "--no-plots", "--quiet")
    with pytest.raises(perron.InputError) as e:
        perron.simulate(d)
    assert e.value.message == strip_location(cli_message, "unstable.toml").replace(
        "--allow-unstable", "allow_unstable=True")
    with pytest.warns(RuntimeWarning, match="simulating anyway"):
        r = perron.simulate(path, allow_unstable=True)
    assert r.summary["stability"]["stable"] is False


def test_scenario_dict_values_toml_cannot_hold():
    d = paper_dict()
    d["control"]["k_power"] = object()
    with pytest.raises(perron.InputError, match=r"control\.k_power has a value of type object"):
        perron.simulate(d)
    with pytest.raises(perron.InputError, match="a scenario is a path, TOML text or a dict"):
        perron.simulate(42)
