#!/usr/bin/python3
"""Convergence time of each loop of the paper's case against loss rate and delay (issue 8).

Runs `perron simulate` on examples/paper_case.toml with a [communication] table (agents
sampling every 20 ms, zero-order hold; Bernoulli loss; constant delay) for every loss in
0, 10, 30, 50 % and delay in 0, 10, 50, 200 ms, and prints a Markdown table of the settling
time of each loop after the last load step (t = 40 s): the time from 40 s after which the
loop's measure stays within the settling tolerance (1e-3) to the end (80 s); "-" when it
never settles.

    /usr/bin/python3 examples/faults/paper_table.py build/perron
"""
import json
import pathlib
import subprocess
import sys
import tempfile

LOSSES = (0.0, 0.1, 0.3, 0.5)
DELAYS = (0.0, 0.01, 0.05, 0.2)
LOOPS = (("voltage", "V"), ("reactive_power", "Q"), ("soc", "E"), ("active_power", "P"))
LAST_EVENT = 40.0


def main():
    perron = sys.argv[1] if len(sys.argv) > 1 else "build/perron"
    root = pathlib.Path(__file__).resolve().parents[2]
    base = (root / "examples" / "paper_case.toml").read_text()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for loss in LOSSES:
            cells = []
            for delay in DELAYS:
                scenario = pathlib.Path(tmp) / "case.toml"
                scenario.write_text(base + f"\n[communication]\nperiod = 0.02\ndelay = {delay}\n"
                                    f"loss = {loss}\nseed = 1\n")
                out = pathlib.Path(tmp) / "out"
                subprocess.run([perron, "simulate", str(scenario), "--no-plots", "--quiet",
                                "--allow-unstable", "--out", str(out)], check=False)
                try:
                    summary = json.loads((out / "summary.json").read_text())
                except FileNotFoundError:
                    cells.append("diverged")
                    continue
                parts = []
                for key, short in LOOPS:
                    t = summary[key]["settling_time"] if summary["run"]["completed"] else None
                    parts.append(f"{short} {t - LAST_EVENT:.1f}" if t is not None else f"{short} -")
                cells.append(" / ".join(parts))
            rows.append((loss, cells))
    print("| loss \\ delay | " + " | ".join(f"{1000 * d:g} ms" for d in DELAYS) + " |")
    print("|---|" + "---|" * len(DELAYS))
    for loss, cells in rows:
        print(f"| {100 * loss:g} % | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
