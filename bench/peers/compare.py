#!/usr/bin/python3
"""Compare perron's kernels with numpy/scipy peers on the same generated graph.

    /usr/bin/python3 bench/peers/compare.py --nodes 100000 --degree 5 --seed 1 --perron build/perron

Runs, in a temporary directory:
    perron generate --family random --nodes N --degree D --seed S --out DIR
    perron bench --family random --nodes N --degree D --seed S --duration 10 --rtol 1e-6
    perron centrality --graph DIR/edges.csv            (spectral_radius for the rho check)
then each peer on DIR/edges.csv and DIR/target.csv, and prints
    kernel | perron s | peer s | ratio (peer/perron)
Timings on both sides exclude file I/O. Exit status 1 if a peer's rho differs from perron's
spectral_radius by more than --rho-rtol (relative) or a peer fails.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))


def run(cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}:\n{p.stderr.strip()}")
    return p.stdout


def last_json(text):
    """The whole output as JSON (perron pretty-prints), else its last line that parses."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    for line in reversed(text.strip().splitlines()):
        try:
            return json.loads(line)
        except ValueError:
            continue
    raise ValueError(f"no JSON in output: {text[:200]!r}")


def peer(python, script, *args):
    return last_json(run([python, os.path.join(HERE, script), *map(str, args)]))


def ratio(peer_s, perron_s):
    if peer_s is None or perron_s is None:
        return None
    return math.inf if perron_s == 0 else peer_s / perron_s


def fmt_s(x):
    return "-" if x is None else f"{x:.4g}"


def fmt_ratio(x):
    return "-" if x is None else ("inf" if math.isinf(x) else f"{x:.3g}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", type=int, required=True)
    ap.add_argument("--degree", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--perron", default="build/perron", help="path of the perron binary")
    ap.add_argument("--skip-pinv", action="store_true", help="do not run the dense pinv peer")
    ap.add_argument("--json", action="store_true", help="print machine-readable JSON instead of a table")
    ap.add_argument("--python", default=sys.executable, help="interpreter for the peers")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the cheap peers (median)")
    ap.add_argument("--rho-rtol", type=float, default=1e-8)
    ap.add_argument("--scenario", action="store_true",
                    help="add --scenario to `perron generate` and simulate the peer with the generated "
                         "agents.csv (kappa, KQ, KP, leader, initial state) instead of its own defaults")
    ap.add_argument("--keep", metavar="DIR", help="generate into DIR and keep it")
    a = ap.parse_args()
    exe = os.path.abspath(a.perron)
    common_args = ["--family", "random", "--nodes", str(a.nodes), "--degree", str(a.degree),
                   "--seed", str(a.seed)]

    tmp = None
    if a.keep:
        out = a.keep
        os.makedirs(out, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="perron-peers-")
        out = tmp.name
    try:
        run([exe, "generate", *common_args, "--out", out] + (["--scenario"] if a.scenario else []))
        edges, target = os.path.join(out, "edges.csv"), os.path.join(out, "target.csv")
        bench = last_json(run([exe, "bench", *common_args, "--duration", "10", "--rtol", "1e-6"]))
        rho = float(last_json(run([exe, "centrality", "--graph", edges]))["spectral_radius"])

        errors = []
        peers = {}

        def try_peer(name, script, *args):
            try:
                peers[name] = peer(a.python, script, *args)
            except (RuntimeError, ValueError) as e:
                errors.append(f"{name}: {e}")
                peers[name] = None

        try_peer("perron_root", "perron_scipy.py", "--edges", edges, "--repeats", a.repeats)
        try_peer("weights", "weights_numpy.py", "--edges", edges, "--target", target, "--rho", repr(rho),
                 "--repeats", a.repeats)
        try_peer("simulate", "simulate_scipy.py", "--edges", edges, "--target", target,
                 "--duration", 10, "--rtol", "1e-6", "--atol", "1e-9", "--seed", a.seed,
                 *(["--agents", os.path.join(out, "agents.csv")] if a.scenario else []))
        if not a.skip_pinv:
            try_peer("pinv", "weights_pinv.py", "--edges", edges, "--target", target, "--rho", repr(rho))
    finally:
        if tmp is not None:
            tmp.cleanup()

    def get(name, key):
        r = peers.get(name)
        return None if r is None or r.get("skipped") else r.get(key)

    # perron's design_weights_s covers the three loops (v = kappa, 1/KQ, 1/KP); the numpy peer
    # designs one, so compare per loop.
    per_loop = bench.get("design_weights_s")
    per_loop = None if per_loop is None else per_loop / 3.0
    rows = [
        ("scc", bench.get("scc_s"), get("perron_root", "scc_s"), "scipy.sparse.csgraph.connected_components"),
        ("weights/loop", per_loop, get("weights", "design_weights_s"), "numpy closed form (one loop)"),
        ("perron root", bench.get("perron_root_s"), get("perron_root", "perron_root_s"), "scipy eigs"),
        ("simulation", bench.get("simulate_s"), get("simulate", "simulate_s"), "solve_ivp RK45"),
    ]
    if not a.skip_pinv:
        pinv = peers.get("pinv")
        note = "numpy.linalg.pinv"
        if pinv and pinv.get("skipped"):
            note += f" (skipped: {pinv.get('reason')})"
        rows.append(("weights (pinv)", per_loop, get("pinv", "pinv_s"), note))

    checks = {}
    peer_rho = get("perron_root", "rho")
    if peer_rho is not None:
        rel = abs(peer_rho - rho) / abs(rho)
        checks["rho"] = {"perron": rho, "peer": peer_rho, "relative_difference": rel, "ok": rel <= a.rho_rtol}
    else:
        checks["rho"] = {"perron": rho, "peer": None, "ok": False}
    res = get("weights", "max_relative_residual")
    checks["weights_residual"] = {"peer": res, "ok": res is not None and res <= 1e-12}
    if get("pinv", "max_relative_deviation_from_closed_form") is not None:
        dev = get("pinv", "max_relative_deviation_from_closed_form")
        checks["pinv_vs_closed_form"] = {"peer": dev, "ok": dev <= 1e-8}
    ok = all(c["ok"] for c in checks.values()) and not errors

    result = {
        "nodes": a.nodes, "degree": a.degree, "seed": a.seed, "perron": bench,
        "peers": peers, "checks": checks, "errors": errors, "ok": ok,
        "table": [{"kernel": k, "perron_s": p, "peer_s": q, "ratio": ratio(q, p), "peer": note}
                  for k, p, q, note in rows],
    }
    if a.json:
        print(json.dumps(result, indent=2, default=str))
    else:
        print(f"random graph: nodes {bench.get('nodes', a.nodes)}, links {bench.get('links')}, "
              f"seed {a.seed}; perron threads {bench.get('threads')}; timings exclude I/O")
        header = ("kernel", "perron s", "peer s", "ratio (peer/perron)", "peer")
        table = [header] + [(k, fmt_s(p), fmt_s(q), fmt_ratio(ratio(q, p)), note) for k, p, q, note in rows]
        widths = [max(len(r[i]) for r in table) for i in range(len(header))]
        for i, r in enumerate(table):
            print(" | ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip())
            if i == 0:
                print("-+-".join("-" * w for w in widths))
        sim = peers.get("simulate") or {}
        print(f"simulation: perron {bench.get('rhs_evaluations')} rhs evals / {bench.get('steps')} steps; "
              f"solve_ivp {sim.get('rhs_evaluations')} / {sim.get('steps')}")
        c = checks["rho"]
        print(f"rho: perron {rho!r}, eigs {c.get('peer')!r}, relative difference "
              f"{c.get('relative_difference', float('nan')):.3g} ({'ok' if c['ok'] else 'FAIL'})")
        for name, c in checks.items():
            if name != "rho":
                print(f"{name}: {c['peer']} ({'ok' if c['ok'] else 'FAIL'})")
        for e in errors:
            print(f"error: {e}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
