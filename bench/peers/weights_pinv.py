#!/usr/bin/python3
"""Peer for the paper's weight route: w = pinv(M) (lam v), numpy.linalg.pinv (dense SVD).

M is n x m, M[i, k] = v_j for link k = (j -> i). Times pinv(M) @ (lam v) (building the dense M
is not timed). pinv costs O(min(n,m)^2 max(n,m)) flops and 8 n m bytes for M (more for the
SVD workspace), so before running it calibrates the machine on a small instance and refuses
(prints {"skipped": true, ...}) when the estimated time exceeds --max-seconds (default 60) or
M would exceed --max-bytes. Checksum: max relative deviation from the closed form.
"""

import argparse
import time

import numpy as np

import common
import perron_scipy
import weights_numpy


def dense_m(g, v):
    m = np.zeros((g.n, g.m))
    m[g.tgt, np.arange(g.m)] = v[g.src]
    return m


def pinv_weights(m, rhs):
    return np.linalg.pinv(m) @ rhs


def flops(n, m):
    a, b = min(n, m), max(n, m)
    return a * a * b


_calibration = None


def seconds_per_flop():
    """Measured on a random 400 x 2000 instance (same shape class as a degree-5 graph)."""
    global _calibration
    if _calibration is None:
        rng = np.random.default_rng(0)
        n0, m0 = 400, 2000
        a = rng.random((n0, m0))
        np.linalg.pinv(a)  # warm-up
        t0 = time.perf_counter()
        np.linalg.pinv(a)
        _calibration = (time.perf_counter() - t0) / flops(n0, m0)
    return _calibration


def estimate_seconds(n, m):
    return seconds_per_flop() * flops(n, m)


def largest_feasible_nodes(degree, max_seconds):
    n = 2
    while estimate_seconds(2 * n, 2 * n * degree) <= max_seconds:
        n *= 2
    lo, hi = n, 2 * n
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if estimate_seconds(mid, mid * degree) <= max_seconds else (lo, mid)
    return lo


def main():
    p = common.add_io_args(argparse.ArgumentParser(description=__doc__))
    p.add_argument("--target", required=True, help="target CSV (node,value)")
    p.add_argument("--rho", type=float, help="Perron root of Z (default: eigs, untimed)")
    p.add_argument("--max-seconds", type=float, default=60.0)
    p.add_argument("--max-bytes", type=float, default=4e9, help="limit for the dense M")
    p.set_defaults(repeats=1)
    a = p.parse_args()
    g = common.read_edges(a.edges)
    est = estimate_seconds(g.n, g.m)
    nbytes = 8.0 * g.n * g.m
    deg = g.m / g.n
    base = {"peer": "weights_pinv", "kernel": "pinv", "nodes": g.n, "links": g.m,
            "estimated_s": est, "dense_bytes": nbytes,
            "largest_feasible_nodes_at_this_degree": largest_feasible_nodes(deg, a.max_seconds)}
    if est > a.max_seconds or nbytes > a.max_bytes:
        base.update(skipped=True, reason=f"estimated {est:.0f} s > {a.max_seconds:g} s"
                    if est > a.max_seconds else f"dense M needs {nbytes:.3g} B > {a.max_bytes:.3g} B")
        common.emit(base)
        return
    v = common.read_targets(a.target, g)
    z = g.adjacency()
    lam = a.rho if a.rho is not None else float(abs(perron_scipy.perron_root(z, 1e-10)[0]))
    m = dense_m(g, v)
    rhs = lam * v
    t, times, w = common.median_time(lambda: pinv_weights(m, rhs), a.repeats, a.budget)
    # Closed form in link order: w_k = lam v_i v_j / s_i for link k = (j -> i).
    s = np.bincount(g.tgt, weights=v[g.src] ** 2, minlength=g.n)
    w_closed = lam * v[g.tgt] * v[g.src] / s[g.tgt]
    base.update(skipped=False, pinv_s=t, times_s=times, **{"lambda": lam},
                max_relative_deviation_from_closed_form=float(np.max(np.abs(w - w_closed)) / np.max(np.abs(w_closed))),
                max_relative_residual=float(np.max(np.abs(m @ w - rhs)) / np.max(rhs)),
                env=common.environment())
    common.emit(base)


if __name__ == "__main__":
    main()
