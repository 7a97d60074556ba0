#!/usr/bin/env python3
"""Tests for python/perron_plot.py (run: /usr/bin/python3 tests/plot_test.py).

The script is run as a subprocess with the interpreter in PERRON_PYTHON
(default /usr/bin/python3), exactly as the CLI invokes it.
"""

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import unittest
import xml.etree.ElementTree as ET

HERE = os.path.dirname(os.path.abspath(__file__))
SCRIPT = os.path.join(HERE, os.pardir, "python", "perron_plot.py")
PYTHON = os.environ.get("PERRON_PYTHON", "/usr/bin/python3")
FIGURES = ("voltage_reactive.png", "voltage_reactive.svg",
           "soc_power.png", "soc_power.svg")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SVG_NS = "{http://www.w3.org/2000/svg}"


def write_run(directory, ids, groups=("V", "Q", "Vn", "E", "P"), rows=81):
    """Synthesize timeseries.csv and summary.json in `directory`."""
    kappa = [1.0 + 0.03 * k for k in range(len(ids))]
    header = ["time"] + [f"{g}[{a}]" for g in groups for a in ids]
    lines = [",".join(header)]
    for r in range(rows):
        t = 0.25 * r
        vals = [t]
        for g in groups:
            for k, _ in enumerate(ids):
                decay = math.exp(-0.5 * t)
                if g == "V":
                    vals.append(kappa[k] * (1 - 0.05 * decay * math.cos(t + k)))
                elif g == "Q":
                    vals.append(0.2 + 0.1 * decay * math.sin(t + k))
                elif g == "Vn":
                    vals.append(1.0 + 0.01 * k)
                elif g == "E":
                    vals.append(0.9 - 0.1 * k * decay - 0.002 * t)
                else:
                    vals.append(0.3 + 0.05 * k * decay + (0.1 if t >= 10 else 0.0))
        lines.append(",".join(f"{v:.10g}" for v in vals))
    ts = os.path.join(directory, "timeseries.csv")
    with open(ts, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    summary = {
        "scenario": "plot-test",
        "agents": list(ids),
        "reference_voltage": 1.0,
        "events": [{"time": 10.0, "kind": "load", "agent": ids[0]},
                   {"time": 15.0, "kind": "reference", "agent": None}],
        "voltage": {"target": kappa, "final": kappa, "max_abs_error": 1e-4,
                    "settling_time": 4.5},
        "reactive_power": {"final": [0.2] * len(ids)},
    }
    sj = os.path.join(directory, "summary.json")
    with open(sj, "w", encoding="utf-8") as fh:
        json.dump(summary, fh)
    return ts, sj


def run_plot(ts, sj, out, *extra):
    return subprocess.run(
        [PYTHON, SCRIPT, "--timeseries", ts, "--summary", sj, "--out-dir", out,
         *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=300)


def svg_text(path):
    root = ET.parse(path).getroot()  # raises if not well-formed XML
    assert root.tag == SVG_NS + "svg", root.tag
    return ["".join(el.itertext()) for el in root.iter(SVG_NS + "text")]


def read_all(out):
    result = {}
    for name in FIGURES:
        with open(os.path.join(out, name), "rb") as fh:
            result[name] = fh.read()
    return result


class PlotTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.mkdtemp(prefix="perron_plot_test_")

    def tearDown(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def _check_success(self, ids):
        ts, sj = write_run(self.tmp, ids)
        out = os.path.join(self.tmp, "nested", "figures")  # created by the script
        proc = run_plot(ts, sj, out)
        self.assertEqual(proc.returncode, 0, proc.stderr)
        self.assertEqual(proc.stderr, "")
        self.assertEqual(sorted(os.listdir(out)), sorted(FIGURES),
                         "exactly the four figures, no temp files")
        first = read_all(out)
        for name, data in first.items():
            if name.endswith(".png"):
                self.assertTrue(data.startswith(PNG_SIGNATURE), name)
                self.assertGreater(len(data), 20 * 1024, name)
            else:
                texts = svg_text(os.path.join(out, name))
                for agent in ids:
                    self.assertIn(agent, texts, f"{name}: legend entry {agent!r}")
                for label in ("load step", "reference change"):
                    self.assertEqual(texts.count(label), 1, f"{name}: {label!r}")
        proc = run_plot(ts, sj, out)
        self.assertEqual(proc.returncode, 0, proc.stderr)
        self.assertEqual(sorted(os.listdir(out)), sorted(FIGURES))
        second = read_all(out)
        for name in FIGURES:
            self.assertEqual(first[name], second[name], f"{name} not reproducible")

    def test_four_agents(self):
        self._check_success(["B1", "B2", "B3", "B4"])

    def test_odd_ids(self):
        self._check_success(["a b", "x-1", "c]d", "$e", "<f&g>"])

    def test_many_agents_legend_truncated(self):
        ids = [f"n{k:02d}" for k in range(25)]
        ts, sj = write_run(self.tmp, ids, rows=21)
        out = os.path.join(self.tmp, "fig")
        proc = run_plot(ts, sj, out)
        self.assertEqual(proc.returncode, 0, proc.stderr)
        texts = svg_text(os.path.join(out, "soc_power.svg"))
        legend_agents = [t for t in texts if t in ids]
        self.assertLessEqual(len(legend_agents), 12)
        self.assertTrue(any("more agents" in t for t in texts))

    def test_warnings_are_one_line_each(self):
        # DejaVu Sans has no CJK glyphs: matplotlib warns while drawing the legend.
        ts, sj = write_run(self.tmp, ["B1", "\u4e2d\u6587"], rows=21)
        proc = run_plot(ts, sj, os.path.join(self.tmp, "fig"))
        self.assertEqual(proc.returncode, 0, proc.stderr)
        lines = proc.stderr.splitlines()
        self.assertTrue(lines, "expected matplotlib's missing-glyph warnings")
        for line in lines:
            self.assertTrue(line.startswith("perron: warning: "), line)
        self.assertTrue(any("Glyph" in line for line in lines), proc.stderr)

    def test_quiet_suppresses_warnings(self):
        ts, sj = write_run(self.tmp, ["B1", "\u4e2d\u6587"], rows=21)
        out = os.path.join(self.tmp, "fig")
        proc = run_plot(ts, sj, out, "--quiet")
        self.assertEqual(proc.returncode, 0, proc.stderr)
        self.assertEqual(proc.stderr, "")
        self.assertEqual(sorted(os.listdir(out)), sorted(FIGURES))

    def _check_error(self, ts, sj, expect_in_message):
        out = os.path.join(self.tmp, "figures")
        proc = run_plot(ts, sj, out)
        self.assertEqual(proc.returncode, 2, proc.stderr)
        lines = proc.stderr.splitlines()
        self.assertEqual(len(lines), 1, proc.stderr)
        self.assertTrue(lines[0].startswith("perron: error:"), lines[0])
        self.assertIn(expect_in_message, lines[0])
        self.assertNotIn("Traceback", proc.stderr)
        if os.path.isdir(out):
            self.assertEqual(os.listdir(out), [])

    def test_missing_timeseries(self):
        _, sj = write_run(self.tmp, ["B1", "B2"])
        missing = os.path.join(self.tmp, "does-not-exist.csv")
        self._check_error(missing, sj, missing)

    def test_missing_e_columns(self):
        ts, sj = write_run(self.tmp, ["B1", "B2", "B3", "B4"],
                           groups=("V", "Q", "Vn", "P"))
        self._check_error(ts, sj, "E[")

    def test_ragged_row(self):
        ts, sj = write_run(self.tmp, ["B1", "B2"])
        with open(ts, "a", encoding="utf-8") as fh:
            fh.write("99,1,2\n")
        self._check_error(ts, sj, "line")

    def test_not_a_number(self):
        ts, sj = write_run(self.tmp, ["B1", "B2"])
        with open(ts, encoding="utf-8") as fh:
            text = fh.read().splitlines()
        fields = text[3].split(",")
        fields[2] = "abc"
        text[3] = ",".join(fields)
        with open(ts, "w", encoding="utf-8") as fh:
            fh.write("\n".join(text) + "\n")
        self._check_error(ts, sj, "not a number")

    def test_bad_summary(self):
        ts, sj = write_run(self.tmp, ["B1", "B2"])
        with open(sj, "w", encoding="utf-8") as fh:
            fh.write('{"scenario": "s", "agents": ["B1", "B2"], "events": []}')
        self._check_error(ts, sj, "voltage.target")

    def test_matplotlib_missing(self):
        # -S drops site-packages/dist-packages, so matplotlib cannot be imported
        ts, sj = write_run(self.tmp, ["B1", "B2"])
        out = os.path.join(self.tmp, "figures")
        proc = subprocess.run(
            [PYTHON, "-S", SCRIPT, "--timeseries", ts, "--summary", sj,
             "--out-dir", out],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=60)
        self.assertEqual(proc.returncode, 2, proc.stderr)
        self.assertEqual(len(proc.stderr.splitlines()), 1, proc.stderr)
        self.assertTrue(proc.stderr.startswith("perron: error:"), proc.stderr)
        self.assertIn("matplotlib", proc.stderr)
        self.assertFalse(os.path.exists(out))

    def test_missing_argument(self):
        proc = subprocess.run([PYTHON, SCRIPT, "--timeseries", "x.csv"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, timeout=60)
        self.assertEqual(proc.returncode, 2)
        self.assertEqual(len(proc.stderr.splitlines()), 1, proc.stderr)
        self.assertTrue(proc.stderr.startswith("perron: error:"))


if __name__ == "__main__":
    if not os.path.isfile(SCRIPT):
        sys.stderr.write(f"plot_test: script not found: {SCRIPT}\n")
        sys.exit(1)
    unittest.main()
