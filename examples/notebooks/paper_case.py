#!/usr/bin/python3
# %% [markdown]
# # The paper's case study from Python
#
# Zhang, Liu and Chen's four-BESS case (examples/paper_case.toml, built into perron): the
# simulation and the CLI's figures, the designed weights and the Perron vector, and a sweep
# of the power gain kP across the stability boundary of the SoC loop, with analyze's
# verdicts. A plain script in "percent" cells (opens as a notebook in Jupyter/VS Code):
#
#     PYTHONPATH=build/python /usr/bin/python3 examples/notebooks/paper_case.py --out paper-out
#
# Writes OUT/paper_case/{timeseries.csv, summary.json, figures/} (the CLI's files) and
# OUT/gain_sweep.{png,svg}.

# %%
import argparse
import copy
import os
import tomllib
import warnings

import matplotlib

if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt
import networkx as nx
import numpy as np

import perron

parser = argparse.ArgumentParser(description="The paper's case and a kP sweep")
parser.add_argument("--out", default="paper-out")
parser.add_argument("--count", type=int, default=60, help="gains in the sweep")
args, _ = parser.parse_known_args()
os.makedirs(args.out, exist_ok=True)

# %% [markdown]
# ## The case: simulation and the CLI's figures

# %%
case = tomllib.loads(perron.paper_case())
run = perron.simulate(case)
s = run.summary
print(f"{s['scenario']}: {len(run.agents)} agents, {len(run.time)} samples; "
      f"SoC spread {s['soc']['balance_spread']:.2e}, settled at {s['soc']['settling_time']} s")
print("final SoC:", np.round(run.traces["E"][-1], 6))
figures = perron.plot(run, os.path.join(args.out, "paper_case"), quiet=True)
print("figures:", ", ".join(os.path.basename(f) for f in figures))

# %% [markdown]
# ## Weights with the prescribed Perron vector (Lemma 1)
#
# The voltage loop's target is kappa: W kappa = rho(Z) kappa, W[i, j] = w_ij for j -> i.

# %%
graph = nx.DiGraph()
graph.add_nodes_from(a["id"] for a in case["agent"])  # node order = the agents' order
graph.add_edges_from((link["from"], link["to"]) for link in case["link"])  # u -> v: v receives
kappa = np.array([a["kappa"] for a in case["agent"]])
design = perron.design_weights(graph, kappa)
print("nodes:", design.nodes)
print("W =\n", np.round(design.weights.toarray(), 6))
print("max |W kappa - lambda kappa| / (lambda kappa):", design.certificate["max_residual"])
c = perron.centrality(graph)
print(f"rho(Z) = {c.spectral_radius:.6f}, Perron vector {np.round(c.vector, 6)}")

# %% [markdown]
# ## Sweep of kP across the stability boundary
#
# The SoC loop is stable iff kP^2 T / kE exceeds the gain bound of the graph's Laplacian
# spectrum (docs/theory.md), i.e. kP > min_power_gain. analyze() gives the verdict and the
# decay rate for each kP; simulate_many() runs every gain (the unstable ones too, with
# allow_unstable; a diverging run stops when a state exceeds 1e6) on worker threads.

# %%
gains = np.geomspace(0.2, 20.0, args.count)
sweep = []
for k in gains:
    d = copy.deepcopy(case)
    d["control"]["k_power"] = float(k)
    sweep.append(d)
verdicts = [perron.analyze(d) for d in sweep]
boundary = verdicts[0]["soc"]["min_power_gain"]
stable = np.array([v["stable"] for v in verdicts])
decay = np.array([v["soc"]["decay_rate"] for v in verdicts])
with warnings.catch_warnings():
    warnings.simplefilter("ignore", RuntimeWarning)  # "simulating anyway" for unstable gains
    runs = perron.simulate_many(sweep, allow_unstable=True, traces=False)
spread = np.array([r.summary["soc"]["balance_spread"] or np.nan for r in runs])
print(f"stability boundary kP = {boundary:.4f} (kE = {case['control']['k_energy']}, "
      f"T = {case['control']['time_scale']}): {stable.sum()} of {len(gains)} gains stable")
assert all(stable == (gains > boundary)), "analyze's verdicts follow the gain bound"

# %%
fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(7, 6), constrained_layout=True)
for ax in (top, bottom):
    ax.axvspan(gains[0], boundary, color="0.92", label="unstable (analyze)")
    ax.axvline(boundary, color="k", linestyle="--", linewidth=1,
               label=f"boundary kP = {boundary:.3f}")
    ax.set_xscale("log")
top.plot(gains, decay, "o-", markersize=3, color="C0")
top.axhline(0.0, color="0.5", linewidth=0.8)
top.set_ylabel("SoC loop decay rate (1/s)")
top.legend(loc="lower right")
bottom.semilogy(gains[stable], spread[stable], "o", markersize=3, color="C2", label="stable")
bottom.semilogy(gains[~stable], spread[~stable], "x", markersize=4, color="C3",
                label="unstable")
bottom.set_ylabel("SoC spread at the end of the run")
bottom.set_xlabel("power gain kP")
bottom.legend(loc="upper right")
fig.suptitle("Paper case: kP sweep (kE = 10, T = 10 s)")
for ext in ("png", "svg"):
    fig.savefig(os.path.join(args.out, f"gain_sweep.{ext}"), dpi=120)
print("wrote", os.path.join(args.out, "gain_sweep.png"))
