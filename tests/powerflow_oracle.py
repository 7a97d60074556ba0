#!/usr/bin/python3
"""Independent oracle for `perron powerflow`: a dense Newton power flow in numpy.

usage: powerflow_oracle.py PERRON_BINARY [CASE.m]   (default: examples/network/case33bw.m)

Written from the equations, sharing nothing with the C++ code: its own reader of the MATPOWER
matrices (regular expressions), the complex form of the power balance
    S(V) = diag(V) conj(Y V),  F = [Re, Im](S(V) + S_load)  at every non-slack bus,
and the full dense Jacobian from the complex derivatives (V = Vm e^{j Va}, I = Y V)
    dS/dVa = j diag(V) conj(diag(I) - Y diag(V)),
    dS/dVm = diag(V) conj(Y diag(V / |V|)) + conj(diag(I)) diag(V / |V|),
solved with numpy.linalg.solve. It then runs the CLI on the same file and asserts that every
bus voltage agrees to 1e-8 p.u. (magnitude, and angle in radians), that the losses and the
slack power agree, and, for case33bw, the published figures of Baran & Wu (1989): losses
202.7 kW and the lowest voltage 0.9131 p.u. at bus 18, to the published precision.
"""
import json
import os
import re
import subprocess
import sys

import numpy as np


def read_matrix(text, name):
    m = re.search(r"mpc\." + name + r"\s*=\s*\[(.*?)\]\s*;", text, re.S)
    assert m, f"no mpc.{name}"
    rows = []
    for line in m.group(1).split("\n"):
        line = line.split("%")[0]
        for part in line.split(";"):
            vals = part.replace(",", " ").split()
            if vals:
                rows.append([float(v) for v in vals])
    return np.array(rows)


def read_case(path, units):
    text = open(path).read()
    base_mva = float(re.search(r"mpc\.baseMVA\s*=\s*([0-9.eE+-]+)", text).group(1))
    bus = read_matrix(text, "bus")
    branch = read_matrix(text, "branch")
    branch = branch[branch[:, 10] > 0]
    if units == "ohm-kw":
        zb = bus[0, 9] ** 2 / base_mva
        assert np.all(bus[:, 9] == bus[0, 9])
        branch = branch.copy()
        branch[:, 2:4] /= zb
        bus = bus.copy()
        bus[:, 2:4] /= 1000.0
    return base_mva, bus, branch


def newton(base_mva, bus, branch, tol=1e-12, max_iter=30):
    n = len(bus)
    idx = {int(b): i for i, b in enumerate(bus[:, 0])}
    y = np.zeros((n, n), dtype=complex)
    for br in branch:
        f, t = idx[int(br[0])], idx[int(br[1])]
        ys = 1.0 / complex(br[2], br[3])
        y[f, f] += ys + 0.5j * br[4]
        y[t, t] += ys + 0.5j * br[4]
        y[f, t] -= ys
        y[t, f] -= ys
    y += np.diag((bus[:, 4] + 1j * bus[:, 5]) / base_mva)  # shunts Gs + jBs, MW at V = 1
    s_load = (bus[:, 2] + 1j * bus[:, 3]) / base_mva
    slack = int(np.flatnonzero(bus[:, 1] == 3)[0])
    pq = [i for i in range(n) if i != slack]
    vm = np.ones(n)
    vm[slack] = bus[slack, 7]
    va = np.zeros(n) + np.deg2rad(bus[slack, 8])
    for it in range(max_iter + 1):
        v = vm * np.exp(1j * va)
        i_bus = y @ v
        mis = v * np.conj(i_bus) + s_load
        f = np.concatenate([mis.real[pq], mis.imag[pq]])
        if np.max(np.abs(f)) < tol:
            return v, y, s_load, slack, it
        dva = 1j * np.diag(v) @ np.conj(np.diag(i_bus) - y @ np.diag(v))
        dvm = np.diag(v) @ np.conj(y @ np.diag(v / np.abs(v))) + np.conj(np.diag(i_bus)) @ np.diag(
            v / np.abs(v)
        )
        jac = np.block(
            [
                [dva.real[np.ix_(pq, pq)], dvm.real[np.ix_(pq, pq)]],
                [dva.imag[np.ix_(pq, pq)], dvm.imag[np.ix_(pq, pq)]],
            ]
        )
        dx = np.linalg.solve(jac, -f)
        m = len(pq)
        va[pq] += dx[:m]
        vm[pq] += dx[m:]
    raise AssertionError("oracle Newton did not converge")


def main():
    perron = sys.argv[1]
    here = os.path.dirname(os.path.abspath(__file__))
    case = sys.argv[2] if len(sys.argv) > 2 else os.path.join(here, "..", "examples", "network",
                                                              "case33bw.m")
    units = "ohm-kw" if os.path.basename(case) == "case33bw.m" else "pu"
    base_mva, bus, branch = read_case(case, units)
    v, y, s_load, slack, iters = newton(base_mva, bus, branch)
    out = subprocess.run([perron, "powerflow", case, "--units", units, "--format", "json"],
                         capture_output=True, text=True, check=True)
    j = json.loads(out.stdout)
    assert j["converged"] is True, j
    assert j["mode"] == "grid-connected"
    assert [b["id"] for b in j["buses"]] == [str(int(b)) for b in bus[:, 0]]
    vm = np.array([b["vm_pu"] for b in j["buses"]])
    va = np.deg2rad([b["va_deg"] for b in j["buses"]])
    dv = np.max(np.abs(vm - np.abs(v)))
    da = np.max(np.abs(np.angle(np.exp(1j * (va - np.angle(v))))))
    assert dv < 1e-8, f"voltage magnitudes differ by {dv}"
    assert da < 1e-8, f"voltage angles differ by {da} rad"
    volts = np.array([b["vm"] for b in j["buses"]])
    assert np.allclose(volts, vm * bus[:, 9] * 1e3, rtol=1e-12)
    s_base = base_mva * 1e6
    s_slack = (v * np.conj(y @ v))[slack] + s_load[slack]
    loss = s_slack - np.sum(s_load)  # constant-power loads: consumption does not move with V
    assert abs(j["losses"]["p"] - loss.real * s_base) < 1e-6 * s_base, (j["losses"], loss)
    assert abs(j["losses"]["q"] - loss.imag * s_base) < 1e-6 * s_base, (j["losses"], loss)
    assert abs(j["slack"]["p"] - s_slack.real * s_base) < 1e-6 * s_base
    assert abs(j["slack"]["q"] - s_slack.imag * s_base) < 1e-6 * s_base
    print(f"agreement: |dV| {dv:.2e} p.u., |dtheta| {da:.2e} rad (oracle {iters} iterations, "
          f"perron {j['iterations']})")
    if os.path.basename(case) == "case33bw.m":
        assert abs(np.sum(bus[:, 2]) * 1000 - 3715) < 1e-9 and abs(np.sum(bus[:, 3]) * 1000 - 2300) < 1e-9
        # Published (Baran & Wu 1989): 202.7 kW, V_min 0.9131 p.u. at bus 18.
        assert round(j["losses"]["p"] / 1e3, 1) == 202.7, j["losses"]
        lowest = min(j["buses"], key=lambda b: b["vm_pu"])
        assert lowest["id"] == "18" and round(lowest["vm_pu"], 4) == 0.9131, lowest
        print(f"case33bw: losses {j['losses']['p'] / 1e3:.3f} kW, {j['losses']['q'] / 1e3:.3f} "
              f"kvar; lowest voltage {lowest['vm_pu']:.5f} p.u. at bus {lowest['id']}")
    print("powerflow oracle: OK")


if __name__ == "__main__":
    main()
