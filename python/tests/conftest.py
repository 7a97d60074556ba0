"""Shared fixtures of the Python suite: the CLI of the same build (PERRON_CLI, set by ctest;
else build/perron beside the package on PYTHONPATH), run as a subprocess with its output
captured, and small helpers to write its input files."""

import json
import os
import subprocess

import numpy as np
import pytest

import perron

SOURCE_DIR = os.environ.get(
    "PERRON_SOURCE_DIR", os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))
EXAMPLES = os.path.join(SOURCE_DIR, "examples")


def _default_cli():
    # PYTHONPATH=build/python: the package is build/python/perron, the CLI build/perron.
    package = os.path.dirname(os.path.abspath(perron.__file__))
    return os.path.join(os.path.dirname(os.path.dirname(package)), "perron")


CLI = os.environ.get("PERRON_CLI", _default_cli())


class Cli:
    def __init__(self, workdir):
        self.workdir = workdir

    def run(self, *args, check=True):
        """(exit status, stdout, stderr) of `perron ARGS` in the test's directory (bounded)."""
        p = subprocess.run([CLI, *map(str, args)], cwd=self.workdir, capture_output=True,
                           text=True, timeout=120)
        if check and p.returncode != 0:
            raise AssertionError(f"perron {' '.join(map(str, args))} -> {p.returncode}: "
                                 f"{p.stderr}")
        return p.returncode, p.stdout, p.stderr

    def json(self, *args):
        return json.loads(self.run(*args)[1])

    def error(self, *args):
        """The message of a refused command: its one stderr line without 'perron: error: '."""
        code, _, err = self.run(*args, check=False)
        assert code == 2, (code, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("perron: error: "), err
        return lines[0][len("perron: error: "):]

    def write(self, name, text):
        path = os.path.join(self.workdir, name)
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
        return path


@pytest.fixture
def cli(tmp_path):
    if not os.access(CLI, os.X_OK):
        pytest.skip(f"no perron CLI at {CLI}")
    return Cli(str(tmp_path))


def ring_with_chords(n, chords, seed):
    """A strongly connected graph: the ring 0 -> 1 -> ... -> n-1 -> 0 first (so that node ids
    appear in index order in its edge CSV, the order the CSV reader numbers them in), then
    `chords` distinct seeded random links."""
    rng = np.random.default_rng(seed)
    edges = [(i, (i + 1) % n) for i in range(n)]
    seen = set(edges)
    while len(edges) < n + chords:
        s, t = (int(x) for x in rng.integers(0, n, size=2))
        if s != t and (s, t) not in seen:
            seen.add((s, t))
            edges.append((s, t))
    return np.array(edges, dtype=np.int64)


def edge_csv(edges, ids=None):
    name = (lambda k: str(k)) if ids is None else (lambda k: ids[k])
    return "source,target\n" + "".join(f"{name(s)},{name(t)}\n" for s, t in edges)


def target_csv(values, ids=None):
    ids = [str(k) for k in range(len(values))] if ids is None else ids
    return "node,value\n" + "".join(f"{i},{v!r}\n" for i, v in zip(ids, values))


def located_message(error):
    """What follows 'perron: error: ' for a perron.InputError, built from its parts."""
    return str(error)
