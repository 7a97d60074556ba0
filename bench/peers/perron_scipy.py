#!/usr/bin/python3
"""Peer for perron's Perron root: scipy.sparse.linalg.eigs(Z, k=1, which='LM', tol=TOL).

Times eigs alone (the CSR matrix Z is built before timing). Reports rho = |lambda|, the
Collatz-Wielandt bounds min/max (Z x)_i / x_i of the returned eigenvector (|x|), their
relative gap (perron certifies gap <= 1e-10), and, separately, scipy.sparse.csgraph strongly
connected components (peer of perron's scc_s).
"""

import argparse

import numpy as np
import scipy.sparse.linalg as sla
from scipy.sparse.csgraph import connected_components

import common


def perron_root(z, tol):
    # v0 = ones: deterministic (ARPACK otherwise starts from a random vector).
    vals, vecs = sla.eigs(z, k=1, which="LM", tol=tol, v0=np.ones(z.shape[0]))
    return vals[0], vecs[:, 0]


def collatz_wielandt(z, x):
    x = np.abs(x)
    zx = z @ x
    with np.errstate(divide="ignore", invalid="ignore"):
        r = zx / x
    if np.any(x == 0):
        return 0.0, float("inf")
    return float(r.min()), float(r.max())


def main():
    p = common.add_io_args(argparse.ArgumentParser(description=__doc__))
    p.add_argument("--tol", type=float, default=1e-10, help="ARPACK relative tolerance")
    p.add_argument("--match-certificate", type=float, metavar="GAP",
                   help="first (untimed) tighten --tol by 10x until the Collatz-Wielandt relative "
                        "gap of the eigenvector is <= GAP (perron's certificate: 1e-10)")
    a = p.parse_args()
    g = common.read_edges(a.edges)
    z = g.adjacency()

    t_scc, scc_times, (ncomp, _) = common.median_time(
        lambda: connected_components(z, directed=True, connection="strong"), a.repeats, a.budget)
    tol = a.tol
    if a.match_certificate is not None:
        while tol > 1e-15:
            lam, x = perron_root(z, tol)
            lo, hi = collatz_wielandt(z, x)
            if (hi - lo) / abs(lam) <= a.match_certificate:
                break
            tol /= 10
    t, times, (lam, x) = common.median_time(lambda: perron_root(z, tol), a.repeats, a.budget)
    lo, hi = collatz_wielandt(z, x)
    rho = float(abs(lam))
    common.emit({
        "peer": "perron_scipy", "kernel": "perron_root", "nodes": g.n, "links": g.m,
        "tol": tol, "perron_root_s": t, "times_s": times, "scc_s": t_scc,
        "scc_components": int(ncomp),
        "rho": rho, "eigenvalue": [float(lam.real), float(lam.imag)],
        "collatz_wielandt": [lo, hi], "relative_gap": (hi - lo) / rho,
        "env": common.environment(),
    })


if __name__ == "__main__":
    main()
