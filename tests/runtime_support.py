"""Helpers of the runtime tests: free loopback ports, fleet files, bounded processes."""
import os
import pathlib
import socket
import subprocess
import random

SOURCE = pathlib.Path(__file__).resolve().parent.parent
PAPER = (SOURCE / "examples" / "paper_case.toml").read_text()


def free_base_port(count, seed=None):
    """A base port b such that b .. b + count are all free on 127.0.0.1 (checked by binding)."""
    rng = random.Random(seed if seed is not None else os.getpid())
    for _ in range(200):
        base = rng.randrange(20000, 60000 - count)
        socks = []
        try:
            for p in range(base, base + count + 1):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.bind(("127.0.0.1", p))
                socks.append(s)
            return base
        except OSError:
            pass
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port range")


def write_fleet(directory, scenario_text, **runtime):
    lines = [scenario_text, "", "[runtime]"]
    for k, v in runtime.items():
        if isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        else:
            lines.append(f"{k} = {v!r}")
    path = pathlib.Path(directory) / "fleet.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def run(cmd, timeout):
    """Runs a command bounded in time; returns the CompletedProcess (raises on timeout)."""
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)
