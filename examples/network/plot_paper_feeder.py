#!/usr/bin/python3
"""The paper's fleet on the abstract plant and on the 4-bus feeder, one figure.

usage: plot_paper_feeder.py PERRON OUT.png
Runs `perron simulate` on examples/paper_case.toml (abstract plant) and on
examples/network/paper_feeder.toml (network plant: the same fleet, gains, graph and load
steps) and plots, for both, the voltages V_i against their presets kappa_i V^r, the shares
K^Q_i Q_i, the SoCs and (network only) the frequencies. The network plant ends at the
compromise of docs/theory.md section 11: neither the presets nor the reactive sharing hold.
"""

import csv
import os
import subprocess
import sys
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
KAPPA = {"B1": 1.12, "B2": 1.05, "B3": 1.01, "B4": 1.1}
KQ = {"B1": 0.9, "B2": 0.45, "B3": 0.8, "B4": 0.66}


def run(perron, scenario, out):
    subprocess.run([perron, "simulate", scenario, "--out", out, "--no-plots", "--quiet"],
                   check=True)
    with open(os.path.join(out, "timeseries.csv")) as f:
        rows = list(csv.reader(f))
    data = np.array([[float(x) for x in r] for r in rows[1:]])
    return {h: data[:, k] for k, h in enumerate(rows[0])}


def main():
    perron, png = sys.argv[1], sys.argv[2]
    with tempfile.TemporaryDirectory() as tmp:
        ab = run(perron, os.path.join(HERE, "..", "paper_case.toml"), os.path.join(tmp, "a"))
        nw = run(perron, os.path.join(HERE, "paper_feeder.toml"), os.path.join(tmp, "n"))
    fig, ax = plt.subplots(2, 4, figsize=(15, 6.5), sharex=True)
    colors = dict(zip(KAPPA, ["C0", "C1", "C2", "C3"]))
    for row, (name, d) in enumerate((("abstract plant", ab), ("network plant (4-bus feeder)", nw))):
        t = d["time"]
        for a, c in colors.items():
            ax[row, 0].plot(t, d[f"V[{a}]"], color=c, label=a)
            ax[row, 0].axhline(KAPPA[a], color=c, ls=":", lw=0.8)
            ax[row, 1].plot(t, KQ[a] * d[f"Q[{a}]"], color=c)
            ax[row, 2].plot(t, d[f"E[{a}]"], color=c)
            if f"f[{a}]" in d:
                ax[row, 3].plot(t, d[f"f[{a}]"], color=c)
        ax[row, 0].set_ylabel(f"{name}\nV (p.u.); dotted: kappa V^r")
        ax[row, 1].set_ylabel("K^Q Q (p.u.)")
        ax[row, 2].set_ylabel("SoC")
        ax[row, 3].set_ylabel("f (Hz)")
    ax[0, 3].text(0.5, 0.5, "no frequency\non the abstract plant", ha="center", va="center",
                  transform=ax[0, 3].transAxes)
    ax[0, 0].legend(loc="lower right", fontsize=8)
    for a in ax[1]:
        a.set_xlabel("t (s)")
    fig.suptitle("The paper's fleet: abstract plant vs 4-bus islanded LV feeder (load steps at "
                 "20 s and 40 s)")
    fig.tight_layout()
    fig.savefig(png, dpi=90)


if __name__ == "__main__":
    main()
