"""examples/notebooks/paper_case.py runs headless (matplotlib Agg) into a temporary
directory and writes the CLI's files and figures and the sweep figure."""

import json
import os
import subprocess
import sys

import perron
from conftest import SOURCE_DIR

NOTEBOOK = os.path.join(SOURCE_DIR, "examples", "notebooks", "paper_case.py")


def test_the_paper_case_notebook_runs(tmp_path):
    # The package under test, by absolute path (the script runs in the temporary directory).
    package_parent = os.path.dirname(os.path.dirname(os.path.abspath(perron.__file__)))
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=package_parent)
    env.pop("DISPLAY", None)
    p = subprocess.run([sys.executable, NOTEBOOK, "--out", str(tmp_path), "--count", "12"],
                       capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "stability boundary kP = 0.6499" in p.stdout
    for name in ("gain_sweep.png", "gain_sweep.svg", "paper_case/summary.json",
                 "paper_case/timeseries.csv", "paper_case/figures/soc_power.png",
                 "paper_case/figures/voltage_reactive.svg"):
        assert os.path.getsize(tmp_path / name) > 0, name
    with open(tmp_path / "paper_case" / "summary.json", encoding="utf-8") as f:
        assert json.load(f)["scenario"] == "paper-case"
    with open(tmp_path / "gain_sweep.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
