"""design_weights and centrality against `perron weights` / `perron centrality` on the same
inputs, from every graph form, and the mathematics of the result (W v = lambda v, the
certificate's bracket, rho(W))."""

import networkx as nx
import numpy as np
import pytest
import scipy.sparse

import perron
from conftest import edge_csv, ring_with_chords, target_csv


def cli_weights(cli, edges, target, *extra):
    cli.write("edges.csv", edge_csv(edges))
    cli.write("target.csv", target_csv(target))
    return cli.json("weights", "--graph", "edges.csv", "--target", "target.csv", *extra)


def as_dict(doc):
    return {(int(w["source"]), int(w["target"])): w["weight"] for w in doc["weights"]}


def graph_forms(edges, n):
    """The same graph as an edge array, a scipy CSR matrix Z (Z[i, j] = 1 for j -> i), a COO
    matrix with an explicitly stored zero (not a link), and a networkx DiGraph."""
    z = scipy.sparse.csr_matrix((np.ones(len(edges)), (edges[:, 1], edges[:, 0])), shape=(n, n))
    rows = np.append(edges[:, 1], 0)
    cols = np.append(edges[:, 0], 0)
    vals = np.append(np.ones(len(edges), dtype=np.int8), 0)
    zero_stored = scipy.sparse.coo_matrix((vals, (rows, cols)), shape=(n, n))
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    g.add_edges_from(map(tuple, edges))
    return {"edges": (edges, {"n": n}), "csr": (z, {}), "coo": (zero_stored, {}),
            "networkx": (g, {})}


@pytest.mark.parametrize("method,extra", [("min-norm", ()), ("pinv", ("--eigenvalue", "2.5"))])
def test_every_graph_form_gives_the_cli_weights(cli, method, extra):
    n = 30
    edges = ring_with_chords(n, 60, seed=7)
    target = np.random.default_rng(8).uniform(0.5, 2.0, n)
    doc = cli_weights(cli, edges, target, "--method", method, *extra)
    expected = as_dict(doc)
    eigenvalue = float(extra[1]) if extra else None
    for form, (graph, kw) in graph_forms(edges, n).items():
        d = perron.design_weights(graph, target, eigenvalue, method, **kw)
        w = d.weights
        assert isinstance(w, scipy.sparse.csr_matrix), form
        got = {(int(j), int(i)): w[i, j] for i, j in zip(*w.nonzero())}
        assert got == expected, form  # bit for bit: same graph, same order, same arithmetic
        assert d.eigenvalue == doc["eigenvalue"]
        assert d.spectral_radius == doc["spectral_radius"]
        assert d.certificate == doc["certificate"]
        assert d.nodes == doc["nodes"]


def test_weights_have_the_prescribed_perron_vector():
    n = 40
    edges = ring_with_chords(n, 80, seed=3)
    v = np.random.default_rng(4).uniform(0.2, 3.0, n)
    d = perron.design_weights(edges, v, n=n)
    w = d.weights.toarray()
    z = np.zeros((n, n))
    z[edges[:, 1], edges[:, 0]] = 1
    assert np.array_equal(w > 0, z > 0)  # the pattern of Z, every weight positive
    np.testing.assert_allclose(w @ v, d.eigenvalue * v, rtol=1e-13)
    # rho(W) = lambda (an independent dense eigen-solve) and lambda = rho(Z) by default.
    assert max(abs(np.linalg.eigvals(w))) == pytest.approx(d.eigenvalue, rel=1e-10)
    assert max(abs(np.linalg.eigvals(z))) == pytest.approx(d.spectral_radius, rel=1e-10)
    lo, hi = d.certificate["perron_bounds"]
    assert lo <= d.eigenvalue * (1 + 1e-15) and d.eigenvalue <= hi * (1 + 1e-15)
    u = np.array(d.certificate["left_vector"])
    np.testing.assert_allclose(u @ w, d.eigenvalue * u, rtol=1e-9)
    assert u @ v == pytest.approx(1.0, rel=1e-12)


def test_weights_share_the_library_arrays():
    edges = ring_with_chords(50, 100, seed=1)
    d = perron.design_weights(edges, np.ones(50), n=50)
    # W.data is the design's array and W.indices the graph's, adopted without a copy: numpy
    # arrays that do not own their memory (their base holds the C++ owner alive).
    assert not d.weights.data.flags.owndata and d.weights.data.base is not None
    assert not d.weights.indices.flags.owndata
    assert d.weights.data.dtype == np.float64 and d.weights.indices.dtype == np.int32
    w = d.weights
    dense = w.toarray()
    del d
    assert np.array_equal(w.toarray(), dense)  # alive after the Design is gone
    # The matrix is the user's: scipy's in-place operations work on the adopted arrays.
    rows = np.repeat(np.arange(50), np.diff(w.indptr))
    expected = dense.copy()
    expected[rows[:3], w.indices[:3]] = 0.0
    w.data[:3] = 0.0
    w.eliminate_zeros()
    w.sort_indices()
    assert w.nnz == 147 and np.array_equal(w.toarray(), expected)


def test_centrality_equals_the_cli(cli):
    n = 25
    edges = ring_with_chords(n, 40, seed=11)
    cli.write("edges.csv", edge_csv(edges))
    doc = cli.json("centrality", "--graph", "edges.csv")
    c = perron.centrality(edges, n=n)
    assert c.vector.tolist() == doc["vector"]
    assert c.spectral_radius == doc["spectral_radius"]
    assert list(c.bounds) == doc["bounds"]
    assert c.primitive == doc["primitive"] and c.period == doc["period"]
    assert c.iterations == doc["iterations"] and c.nodes == doc["nodes"]
    z = np.zeros((n, n))
    z[edges[:, 1], edges[:, 0]] = 1
    np.testing.assert_allclose(z @ c.vector, c.spectral_radius * c.vector, rtol=1e-11)


def test_a_directed_ring_is_imprimitive():
    c = perron.centrality(np.array([[0, 1], [1, 2], [2, 3], [3, 0]]), n=4)
    assert not c.primitive and c.period == 4
    assert c.spectral_radius == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(c.vector, 0.5, rtol=1e-12)


def test_networkx_node_labels_are_the_ids():
    g = nx.DiGraph([("B1", "B2"), ("B2", "B3"), ("B3", "B4"), ("B4", "B1"), ("B1", "B3")])
    d = perron.design_weights(g, [1.12, 1.05, 1.01, 1.1])
    assert d.nodes == ["B1", "B2", "B3", "B4"]
    # B3 receives from B2 and B1: row 2, columns 0 and 1.
    assert d.weights[2, 0] > 0 and d.weights[2, 1] > 0 and d.weights[2, 3] == 0
