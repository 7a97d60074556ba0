#!/usr/bin/python3
"""Stand-in for `perron generate --family random` (peers only; NOT byte-identical to perron).

Hamiltonian cycle 0 -> 1 -> ... -> n-1 -> 0 plus degree-1 random out-links per node (no
self-loops, no duplicates), so every node has out-degree `degree` and m = n * degree.
Targets v uniform in [0.5, 2] (as perron's generated capacities). Writes DIR/edges.csv and
DIR/target.csv.
"""

import argparse
import os

import numpy as np


def generate(n, degree, seed, out_degree="fixed"):
    if n < 2 or not 1 <= degree < n:
        raise SystemExit("need n >= 2 and 1 <= degree < n")
    rng = np.random.default_rng(seed)
    src = [np.arange(n)]
    tgt = [(np.arange(n) + 1) % n]
    extra = degree - 1
    if extra:
        # Offsets r in [2, n-1]: target (i + r) % n is neither i nor the cycle successor.
        if n - 2 < extra:
            raise SystemExit("degree too large for n")
        off = rng.integers(2, n, size=(n, extra))
        while True:
            off.sort(axis=1)
            dup = np.zeros_like(off, dtype=bool)
            dup[:, 1:] = off[:, 1:] == off[:, :-1]
            k = int(dup.sum())
            if k == 0:
                break
            off[dup] = rng.integers(2, n, size=k)
        if out_degree == "random":
            # Same number of links, senders drawn at random: out-degrees vary, rho != degree.
            off = off.ravel()
            i = rng.integers(0, n, size=n * extra)
            key = np.unique(i * n + (i + off) % n)
            while len(key) < n * extra:
                k = n * extra - len(key)
                i2 = rng.integers(0, n, size=k)
                key = np.unique(np.concatenate([key, i2 * n + (i2 + rng.integers(2, n, size=k)) % n]))
            i, t = key // n, key % n
            src.append(i)
            tgt.append(t)
            return np.concatenate(src), np.concatenate(tgt), rng.uniform(0.5, 2.0, size=n)
        i = np.repeat(np.arange(n), extra)
        src.append(i)
        tgt.append((i + off.ravel()) % n)
    src = np.concatenate(src)
    tgt = np.concatenate(tgt)
    v = rng.uniform(0.5, 2.0, size=n)
    return src, tgt, v


def write(out, src, tgt, v):
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "edges.csv"), "w") as f:
        f.write("source,target\n")
        np.savetxt(f, np.column_stack([src, tgt]), fmt="%d", delimiter=",")
    with open(os.path.join(out, "target.csv"), "w") as f:
        f.write("node,value\n")
        f.write("".join(f"{i},{x!r}\n" for i, x in enumerate(v.tolist())))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nodes", type=int, required=True)
    p.add_argument("--degree", type=int, default=5)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out-degree", choices=["fixed", "random"], default="fixed",
                   help="fixed: every node has out-degree `degree` (then rho(Z) = degree exactly); "
                        "random: same link count, random senders")
    p.add_argument("--out", required=True)
    a = p.parse_args()
    write(a.out, *generate(a.nodes, a.degree, a.seed, a.out_degree))


if __name__ == "__main__":
    main()
