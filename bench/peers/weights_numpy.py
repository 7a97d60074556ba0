#!/usr/bin/python3
"""Peer for perron's weight design: vectorised closed form, min-norm.

For each link j -> i: w_ij = lam v_i v_j / s_i, s_i = sum_{k in N_i} v_k^2 (N_i in-neighbours).
Times the construction of W (CSR, same pattern as Z) from Z, v and lam. lam = rho(Z) comes
from --rho (e.g. perron's spectral_radius) or, if absent, from eigs (not timed).
Checksums: max |W v - lam v| / (lam max v), sum of weights, min weight.
"""

import argparse

import numpy as np
import scipy.sparse as sp

import common
import perron_scipy


def design_weights(z, v, lam):
    # z: CSR, rows = receivers i, columns = senders j.
    s = z @ (v * v)
    row = np.repeat(np.arange(z.shape[0]), np.diff(z.indptr))
    data = (lam * v / s)[row] * v[z.indices]
    return sp.csr_matrix((data, z.indices, z.indptr), shape=z.shape)


def design_weights_fast(z, v, lam):
    # Same result; avoids the row-index array: scale columns by v, then rows by lam v / s.
    s = z @ (v * v)
    data = v[z.indices] * np.repeat(lam * v / s, np.diff(z.indptr))
    return sp.csr_matrix((data, z.indices, z.indptr), shape=z.shape, copy=False)


def main():
    p = common.add_io_args(argparse.ArgumentParser(description=__doc__))
    p.add_argument("--target", required=True, help="target CSV (node,value)")
    p.add_argument("--rho", type=float, help="Perron root of Z (default: eigs, untimed)")
    a = p.parse_args()
    g = common.read_edges(a.edges)
    v = common.read_targets(a.target, g)
    z = g.adjacency()
    lam = a.rho if a.rho is not None else float(abs(perron_scipy.perron_root(z, 1e-10)[0]))

    t, times, w = common.median_time(lambda: design_weights_fast(z, v, lam), a.repeats, a.budget)
    resid = float(np.max(np.abs(w @ v - lam * v)) / (lam * v.max()))
    common.emit({
        "peer": "weights_numpy", "kernel": "design_weights", "nodes": g.n, "links": g.m,
        "lambda": lam, "design_weights_s": t, "times_s": times,
        "max_relative_residual": resid, "weight_sum": float(w.data.sum()),
        "min_weight": float(w.data.min()), "env": common.environment(),
    })


if __name__ == "__main__":
    main()
