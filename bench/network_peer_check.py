#!/usr/bin/python3
"""perron simulate and the scipy peer (peers/network_peer.py) agree on a network trajectory.

usage: network_peer_check.py PERRON [SCENARIO.toml] [--duration T] [--rtol R] [--tol X]
Default: examples/network/paper_feeder.toml over its first 25 s (the first load step at 20 s),
both integrators at rtol 1e-8, atol 1e-10 (perron: IDA, BDF with the KLU sparse solver on the
DAE; the peer: scipy BDF on the ODE with the network solved inside). A copy of the scenario
with that duration and tolerance is written to a temporary directory; both runs sample the
same output grid (a sample at an event's time is taken after the event). Every sampled V, Q,
P, SoC (E), Vn and f of every agent must agree to --tol (default 1e-6, i.e. 100 rtol in the
p.u. quantities; the frequency in Hz is compared relative to the nominal).
"""

import argparse
import csv
import os
import re
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def read_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(x) for x in r] for r in rows[1:]])


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("perron")
    ap.add_argument("scenario", nargs="?",
                    default=os.path.join(HERE, "..", "examples", "network", "paper_feeder.toml"))
    ap.add_argument("--duration", type=float, default=25.0)
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--atol", type=float, default=1e-10)
    ap.add_argument("--tol", type=float, default=1e-6)
    a = ap.parse_args()
    text = open(a.scenario).read()
    text = re.sub(r"(?m)^duration = .*$", f"duration = {a.duration}", text, count=1)
    text = re.sub(r"(?m)^rtol = .*$", f"rtol = {a.rtol}", text, count=1)
    text = re.sub(r"(?m)^atol = .*$", f"atol = {a.atol}", text, count=1)
    # Events after the horizon would be refused; drop them.
    blocks = text.split("\n[[event]]\n")
    keep = [blocks[0]] + [b for b in blocks[1:]
                          if float(re.search(r"(?m)^time = (.*)$", b).group(1)) <= a.duration]
    text = "\n[[event]]\n".join(keep)
    with tempfile.TemporaryDirectory() as tmp:
        scen = os.path.join(tmp, "scenario.toml")
        # A case file is read relative to the scenario.
        for name in os.listdir(os.path.dirname(os.path.abspath(a.scenario))):
            if name.endswith(".m"):
                os.symlink(os.path.join(os.path.dirname(os.path.abspath(a.scenario)), name),
                           os.path.join(tmp, name))
        with open(scen, "w") as f:
            f.write(text)
        out = os.path.join(tmp, "out")
        subprocess.run([a.perron, "simulate", scen, "--out", out, "--no-plots", "--quiet"],
                       check=True)
        trace = os.path.join(tmp, "peer.csv")
        subprocess.run([sys.executable, os.path.join(HERE, "peers", "network_peer.py"), scen,
                        "--trace", trace], check=True, stdout=subprocess.DEVNULL)
        hc, dc = read_csv(os.path.join(out, "timeseries.csv"))
        hp, dp = read_csv(trace)
    assert dc.shape[0] == dp.shape[0], (dc.shape, dp.shape)
    assert np.max(np.abs(dc[:, 0] - dp[:, 0])) < 1e-9, "different output grids"
    f0 = float(re.search(r"(?m)^frequency = (.*)$", text).group(1))
    worst = {}
    for col in hp[1:]:
        key = col.split("[")[0]
        diff = np.abs(dp[:, hp.index(col)] - dc[:, hc.index(col)])
        if key == "f":
            diff = diff / f0
        worst[key] = max(worst.get(key, 0.0), float(diff.max()))
    print("max |perron - peer| over", dc.shape[0], "samples:",
          ", ".join(f"{k} {v:.2e}" for k, v in worst.items()), "(f relative to nominal)")
    bad = {k: v for k, v in worst.items() if not v <= a.tol}
    assert not bad, f"disagree beyond {a.tol}: {bad}"
    print("network peer agreement: OK")


if __name__ == "__main__":
    main()
