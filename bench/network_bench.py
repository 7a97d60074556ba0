#!/usr/bin/python3
"""Benchmark: `perron simulate` on the network plant against the scipy peer, same inputs.

usage: network_bench.py PERRON [--buses 1000] [--bess 200] [--seed 1] [--skip-large-peer]
Cases (each 60 s of simulated time, rtol 1e-6, atol 1e-9 for both):
  * examples/network/case33bw.toml: the Baran-Wu 33-bus feeder, 6 BESSs, grid-connected;
  * examples/network/case33bw_islanded.toml: the same, islanded;
  * a synthetic radial feeder (network_feeder_gen.py --buses 1000 --bess 200 --seed 1).
perron's time is the wall time of the whole `perron simulate` process (reading, power-flow
start, IDA + KLU integration, writing timeseries.csv and summary.json; --no-plots); the peer's
is its solve_ivp calls alone (peers/network_peer.py: BDF with its analytic Jacobian; reading,
the initial power flow and output excluded), so the ratio is conservative for perron. Each
is run once (they take seconds to minutes); the table gives both times, the ratio peer/perron,
and the largest difference of the final V, Q, SoC between the two.
"""

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def with_solver(text, duration=60.0):
    """The scenario with duration 60 s and rtol 1e-6, atol 1e-9."""
    text = re.sub(r"(?m)^duration = .*$", f"duration = {duration}", text, count=1)
    if "[solver]" in text:
        text = re.sub(r"(?m)^rtol = .*$", "rtol = 1e-6", text, count=1)
        text = re.sub(r"(?m)^atol = .*$", "atol = 1e-9", text, count=1)
    else:
        text += "\n[solver]\nrtol = 1e-6\natol = 1e-9\n"
    return text


def final_row(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return dict(zip(rows[0], (float(x) for x in rows[-1])))


def run_case(perron, name, scenario, tmp, run_peer=True):
    out = os.path.join(tmp, name + "-out")
    start = time.perf_counter()
    subprocess.run([perron, "simulate", scenario, "--out", out, "--no-plots", "--quiet"],
                   check=True)
    perron_s = time.perf_counter() - start
    summary = json.load(open(os.path.join(out, "summary.json")))
    row = dict(case=name, perron_s=perron_s, peer_s=None, ratio=None, max_final_diff=None,
               agents=len(summary["agents"]) if isinstance(summary.get("agents"), list)
               else summary.get("agents"))
    if run_peer:
        trace = os.path.join(tmp, name + "-peer.csv")
        res = subprocess.run([sys.executable, os.path.join(HERE, "peers", "network_peer.py"),
                              scenario, "--trace", trace], check=True, capture_output=True,
                             text=True)
        peer = json.loads(res.stdout.strip().splitlines()[-1])
        row["peer_s"] = peer["simulate_s"]
        row["ratio"] = peer["simulate_s"] / perron_s
        a, b = final_row(os.path.join(out, "timeseries.csv")), final_row(trace)
        keys = [k for k in b if k.split("[")[0] in ("V", "Q", "E")]
        row["max_final_diff"] = max(abs(a[k] - b[k]) for k in keys)
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("perron")
    ap.add_argument("--buses", type=int, default=1000)
    ap.add_argument("--bess", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--skip-large-peer", action="store_true",
                    help="time only perron on the synthetic feeder (the peer takes minutes)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    examples = os.path.join(HERE, "..", "examples", "network")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("case33bw", "case33bw_islanded"):
            text = with_solver(open(os.path.join(examples, name + ".toml")).read())
            path = os.path.join(tmp, name + ".toml")
            with open(path, "w") as f:
                f.write(text)
            if not os.path.exists(os.path.join(tmp, "case33bw.m")):
                os.symlink(os.path.abspath(os.path.join(examples, "case33bw.m")),
                           os.path.join(tmp, "case33bw.m"))
            rows.append(run_case(a.perron, name, path, tmp))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        gen = subprocess.run([sys.executable, os.path.join(HERE, "network_feeder_gen.py"),
                              "--buses", str(a.buses), "--bess", str(a.bess), "--seed",
                              str(a.seed), "--out", os.path.join(tmp, "feeder")],
                             check=True, capture_output=True, text=True).stdout.strip()
        rows.append(run_case(a.perron, f"feeder-{a.buses}-{a.bess}", gen, tmp,
                             run_peer=not a.skip_large_peer))
    if a.json:
        print(json.dumps(rows))
        return
    print(f"{'case':<22} {'agents':>6} {'perron s':>9} {'peer s':>9} {'ratio':>7} "
          f"{'max |final diff|':>17}")
    for r in rows:
        peer = "-" if r["peer_s"] is None else f"{r['peer_s']:.2f}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.1f}x"
        diff = "-" if r["max_final_diff"] is None else f"{r['max_final_diff']:.1e}"
        print(f"{r['case']:<22} {r['agents']:>6} {r['perron_s']:>9.2f} {peer:>9} {ratio:>7} "
              f"{diff:>17}")


if __name__ == "__main__":
    main()
