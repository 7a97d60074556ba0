"""Graphs from Python objects: an (m, 2) integer edge array, a scipy.sparse 0/1 matrix or a
networkx DiGraph, turned into the library's Graph (perron._perron.Graph).

Convention (the CLI's): a link j -> i means agent i receives agent j's state, z_ij = 1. An
edge-array row is (source j, target i); a sparse matrix Z has Z[i, j] = 1; a networkx edge
u -> v means v receives u's state. Node ids are str(index) (str(node) for networkx) unless
``ids`` is given; validation beyond shapes and dtypes (range, self-loops, duplicate links,
strong connectivity) is the library's, with the CLI's messages.
"""

import numpy as np

from ._errors import InputError
from . import _perron


def _check_ids(ids, n):
    ids = [str(i) for i in ids]
    if len(ids) != n:
        raise InputError(f"ids has {len(ids)} entries but the graph has {n} agents")
    return ids


def _from_edges(edges, n, ids):
    a = np.asarray(edges)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError("an edge array must have shape (m, 2), one (source, target) row per "
                         f"link, got shape {a.shape}")
    if a.dtype.kind not in "iu":
        raise InputError(f"an edge array must have an integer dtype, got {a.dtype}")
    if a.shape[0] == 0:
        raise InputError("no links (the edge array is empty)")
    if n is None:
        n = max(int(a.max()) + 1, 1)  # out-of-range rows are the library's to report
    n = _count(n)
    ids = _check_ids(range(n) if ids is None else ids, n)
    if a.dtype.kind == "u" and a.max() > np.iinfo(np.int64).max:
        a = np.where(a > np.iinfo(np.int64).max, -1, a).astype(np.int64)
    return _perron.Graph(ids, np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1]))


def _count(n):
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
        raise InputError(f"n must be an integer, got {type(n).__name__}")
    if n < 1:
        raise InputError(f"n must be >= 1, got {n}")
    return int(n)


def _from_sparse(z, ids):
    if z.ndim != 2 or z.shape[0] != z.shape[1]:
        raise InputError(f"an adjacency matrix must be square, got {z.shape[0]} x {z.shape[1]}")
    if z.dtype.kind not in "biuf":
        raise InputError(f"an adjacency matrix must have a 0/1 numeric dtype, got {z.dtype}")
    coo = z.tocoo()
    coo.sum_duplicates()  # a repeated (i, j) entry sums to a value other than 1: refused below
    keep = coo.data != 0  # stored zeros are not links
    data, rows, cols = coo.data[keep], coo.row[keep], coo.col[keep]
    bad = np.flatnonzero(data != 1)
    if bad.size:
        k = bad[0]
        raise InputError(f"an adjacency matrix must hold 0 or 1, got {data[k]!r} at "
                         f"({rows[k]}, {cols[k]})")
    n = z.shape[0]
    ids = _check_ids(range(n) if ids is None else ids, n)
    # Z[i, j] = 1 is the link j -> i: source = column, target = row.
    return _perron.Graph(ids, cols.astype(np.int64), rows.astype(np.int64))


def _from_networkx(g, ids):
    if not g.is_directed():
        raise InputError("a networkx graph must be directed (a DiGraph: edge u -> v means v "
                         "receives u's state); use G.to_directed() for links both ways")
    if g.is_multigraph():
        raise InputError("a networkx MultiDiGraph has parallel links; use a DiGraph")
    nodes = list(g.nodes)
    index = {u: k for k, u in enumerate(nodes)}
    if ids is None:
        ids = nodes
    ids = _check_ids(ids, len(nodes))
    m = g.number_of_edges()
    src = np.fromiter((index[u] for u, _ in g.edges), dtype=np.int64, count=m)
    dst = np.fromiter((index[v] for _, v in g.edges), dtype=np.int64, count=m)
    if len(nodes) == 0:
        raise InputError("graph has no agents")
    return _perron.Graph(ids, src, dst)


def as_graph(graph, n=None, ids=None):
    """A new library Graph for an edge array (with ``n``), a scipy.sparse matrix or a networkx
    DiGraph."""
    if hasattr(graph, "tocoo") and hasattr(graph, "shape"):  # scipy.sparse, without importing it
        return _from_sparse(graph, ids)
    if hasattr(graph, "is_directed") and hasattr(graph, "edges"):  # networkx, soft dependency
        return _from_networkx(graph, ids)
    if isinstance(graph, (str, bytes)) or not hasattr(graph, "__len__") and not hasattr(
            graph, "__array__"):
        raise InputError("graph must be an (m, 2) integer edge array, a scipy.sparse 0/1 "
                         "matrix or a networkx DiGraph, got " + type(graph).__name__)
    return _from_edges(graph, n, ids)


def as_target(target, n):
    """A 1-D float64 array of n targets in node order (values are checked by the library)."""
    a = np.asarray(target)
    if a.dtype.kind not in "iuf":
        raise InputError(f"target must be an array of real numbers, got dtype {a.dtype}")
    if a.ndim != 1:
        raise InputError(f"target must be a 1-D array (one value per agent), got shape {a.shape}")
    if a.shape[0] != n:
        raise InputError(f"target has {a.shape[0]} values but the graph has {n} agents")
    return np.ascontiguousarray(a, dtype=np.float64)
