"""Shared helpers for the peer benchmarks (numpy/scipy reference implementations).

Reading files is never timed: every peer loads its inputs first, then times only the kernel.

Conventions (same as perron, include/perron/graph_io.hpp):
- edges CSV, header `source,target`; link j -> i means i receives j's state, Z[i, j] = 1.
- node order is the order of first appearance in the edge file (source before target).
- targets CSV, header `node,value`, every node exactly once, value finite and > 0.
"""

from __future__ import annotations

import csv
import json
import os
import re
import resource
import statistics
import sys
import time

import numpy as np
import scipy
import scipy.sparse as sp


class InputError(Exception):
    pass


# ------------------------------------------------------------------------------------------
# Reading

_INT_ONLY = re.compile(rb"^[0-9,\s]*$")
_LEADING_ZERO = re.compile(rb"(^|[,\s])0[0-9]")


def _read_bytes(path):
    with open(path, "rb") as f:
        data = f.read()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    return data


def _split_header(data, path, expected):
    nl = data.find(b"\n")
    header = (data if nl < 0 else data[:nl]).strip()
    fields = [h.strip() for h in header.split(b",")]
    if fields != [e.encode() for e in expected]:
        raise InputError(f"{path}: expected header {','.join(expected)!r}, got {header!r}")
    return b"" if nl < 0 else data[nl + 1:]


def _first_appearance(flat_keys):
    """Map keys (array, in file order) to node indices in order of first appearance.

    Returns (ids in node order, node index of each key)."""
    uniq, first, inv = np.unique(flat_keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[order] = np.arange(len(uniq), dtype=np.int64)
    return uniq[order], rank[inv]


class Graph:
    """Directed graph with n nodes, m links; src[k] -> tgt[k] (node indices)."""

    def __init__(self, ids, src, tgt):
        self.ids = ids  # numpy array (int64 or str) in node order
        self.src = np.ascontiguousarray(src, dtype=np.int64)
        self.tgt = np.ascontiguousarray(tgt, dtype=np.int64)
        self.n = len(ids)
        self.m = len(self.src)
        self._index = None

    def index_of(self, keys):
        """Node indices of ids `keys` (same kind as self.ids); -1 for unknown ids."""
        if self._index is None:
            order = np.argsort(self.ids, kind="stable")
            self._index = (self.ids[order], order)
        sorted_ids, order = self._index
        pos = np.searchsorted(sorted_ids, keys)
        pos = np.clip(pos, 0, len(sorted_ids) - 1)
        found = sorted_ids[pos] == keys
        return np.where(found, order[pos], -1)

    def adjacency(self):
        """Z as CSR (float64): row i lists the in-neighbours j of i (Z[i, j] = 1)."""
        z = sp.csr_matrix((np.ones(self.m), (self.tgt, self.src)), shape=(self.n, self.n))
        z.sum_duplicates()
        z.sort_indices()
        return z


def read_edges(path) -> Graph:
    data = _split_header(_read_bytes(path), path, ["source", "target"])
    if _INT_ONLY.match(data) and not _LEADING_ZERO.search(data):
        # Fast path: integer ids (e.g. perron generate writes "0".."n-1").
        flat = np.array(data.replace(b",", b" ").split(), dtype=np.int64)
        if len(flat) % 2:
            raise InputError(f"{path}: odd number of fields")
        # Field-count check: every non-blank line must have exactly one comma.
        lines = sum(1 for ln in data.splitlines() if ln.strip())
        if data.count(b",") != lines or 2 * lines != len(flat):
            raise InputError(f"{path}: each line must be `source,target`")
    else:
        rows = [r for r in csv.reader(data.decode("utf-8").splitlines()) if any(f.strip() for f in r)]
        if any(len(r) != 2 for r in rows):
            raise InputError(f"{path}: each line must be `source,target`")
        flat = np.array([f.strip() for r in rows for f in r])
    if len(flat) == 0:
        raise InputError(f"{path}: no links")
    ids, node = _first_appearance(flat)
    src, tgt = node[0::2], node[1::2]
    if np.any(src == tgt):
        raise InputError(f"{path}: self-loop")
    n = len(ids)
    key = tgt * n + src
    if len(np.unique(key)) != len(key):
        raise InputError(f"{path}: duplicate link")
    return Graph(ids, src, tgt)


def read_targets(path, graph: Graph) -> np.ndarray:
    data = _split_header(_read_bytes(path), path, ["node", "value"])
    rows = [r for r in csv.reader(data.decode("utf-8").splitlines()) if any(f.strip() for f in r)]
    if any(len(r) != 2 for r in rows):
        raise InputError(f"{path}: each line must be `node,value`")
    names = [r[0].strip() for r in rows]
    values = np.array([float(r[1]) for r in rows])
    if graph.ids.dtype.kind in "iu":
        try:
            keys = np.array([int(s) for s in names], dtype=np.int64)
        except ValueError as e:
            raise InputError(f"{path}: unknown node ({e})")
    else:
        keys = np.array(names)
    idx = graph.index_of(keys)
    if np.any(idx < 0):
        raise InputError(f"{path}: unknown node {names[int(np.argmax(idx < 0))]!r}")
    if len(np.unique(idx)) != len(idx):
        raise InputError(f"{path}: duplicate node")
    if len(idx) != graph.n:
        raise InputError(f"{path}: {graph.n - len(idx)} nodes missing")
    if not np.all(np.isfinite(values) & (values > 0)):
        raise InputError(f"{path}: values must be finite and > 0")
    v = np.empty(graph.n)
    v[idx] = values
    return v


# ------------------------------------------------------------------------------------------
# Timing and reporting


def median_time(fn, repeats=5, budget_s=30.0):
    """Run fn() `repeats` times (fewer if the budget is used up; always at least once).

    Returns (median seconds, list of seconds, result of the last call)."""
    times = []
    result = None
    start = time.perf_counter()
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget_s:
            break
    return statistics.median(times), times, result


def peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB


def blas_info():
    """BLAS kernel as reported by threadpoolctl, or None when it is not importable."""
    try:
        import threadpoolctl  # noqa: F401
    except ImportError:
        return None
    info = []
    for lib in threadpoolctl.threadpool_info():
        if lib.get("user_api") == "blas":
            info.append({k: lib.get(k) for k in ("internal_api", "architecture", "num_threads", "version")})
    return info


def loaded_blas_libraries():
    """Resolved paths of the BLAS/LAPACK shared objects mapped into this process."""
    libs = set()
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                path = line.split()[-1]
                if "-packages/" not in path and re.search(r"(blas|lapack|mkl|blis)", os.path.basename(path), re.I):
                    libs.add(os.path.realpath(path))
    except OSError:
        return None
    return sorted(libs)


def environment():
    return {
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "blas": blas_info(),
        "blas_libraries": loaded_blas_libraries(),
        "cpus": os.cpu_count(),
    }


def emit(record):
    record.setdefault("peak_rss_bytes", peak_rss_bytes())
    print(json.dumps(record), flush=True)


def add_io_args(parser):
    parser.add_argument("--edges", required=True, help="edge list CSV (source,target)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions (median reported)")
    parser.add_argument("--budget", type=float, default=30.0,
                        help="stop repeating once this many seconds were spent")
    return parser
