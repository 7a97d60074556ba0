#!/usr/bin/python3
"""Independent oracle for `perron powerflow`: a dense Newton power flow in numpy.

usage: powerflow_oracle.py PERRON_BINARY [CASE.m | SCENARIO.toml]
  without a file: examples/network/case33bw.m (data in ohm and kW), a seeded random meshed
  case in p.u. (line charging, shunts at the slack and elsewhere, Vg = 1.03), written to a
  temporary file, and the islanded droop equilibrium of every islanded example scenario
  (examples/network/*.toml).

Written from the equations, sharing nothing with the C++ code: its own reader of the MATPOWER
matrices (regular expressions), the complex form of the power balance
    S(V) = diag(V) conj(Y V),  F = [Re, Im](S(V) + S_load)  at every non-slack bus,
and the full dense Jacobian from the complex derivatives (V = Vm e^{j Va}, I = Y V)
    dS/dVa = j diag(V) conj(diag(I) - Y diag(V)),
    dS/dVm = diag(V) conj(Y diag(V / |V|)) + conj(diag(I)) diag(V / |V|),
solved with numpy.linalg.solve. For an islanded scenario it reads the TOML itself (tomllib), converts SI to p.u. from the
definitions (Z_base = V_base^2 / S_base, m_pu = m S_base / omega_0, n_pu = n S_base / V_base,
an impedance load as the admittance 1 / z_pu in Y), adds one EMF node per inverter behind its
coupling impedance, and solves, with scipy.optimize.root (MINPACK's hybrid method, no Jacobian
given), the droop equilibrium at one frequency omega (p.u.):
    S(V) + S_load(V) = 0 at every bus,
    P_j = p_set,j + (1 - omega) / m_j,   E_j = v_set,j - n_j (Q_j - q_set,j),
with the first inverter's angle as the reference.
It then runs the CLI on the same file and asserts that every
bus voltage agrees to 1e-8 p.u. (magnitude, and angle in radians), that the losses and the
slack power agree, and, for case33bw, the published figures of Baran & Wu (1989): losses
202.7 kW and the lowest voltage 0.9131 p.u. at bus 18, to the published precision.
"""
import json
import os
import re
import random
import subprocess
import sys
import tempfile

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
    gen = read_matrix(text, "gen")
    gen = gen[gen[:, 7] > 0]
    if units == "ohm-kw":
        zb = bus[0, 9] ** 2 / base_mva
        assert np.all(bus[:, 9] == bus[0, 9])
        branch = branch.copy()
        branch[:, 2:4] /= zb
        bus = bus.copy()
        bus[:, 2:4] /= 1000.0
    return base_mva, bus, branch, gen


def newton(base_mva, bus, branch, gen, tol=1e-12, max_iter=30):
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
    at_slack = gen[gen[:, 0] == bus[slack, 0]]
    vm[slack] = at_slack[0, 5] if len(at_slack) else bus[slack, 7]  # MATPOWER: Vg sets it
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


def random_meshed_case(path, n=120, chords=15, seed=3):
    rng = random.Random(seed)
    out = ["function mpc = mesh", "mpc.version = '2';", "mpc.baseMVA = 10;", "mpc.bus = ["]
    for i in range(1, n + 1):
        pd, qd = (0, 0) if i == 1 else (rng.uniform(0, 0.15), rng.uniform(0, 0.08))
        bs = 0.05 if i == 1 else rng.choice([0, 0, 0.05])
        out.append(f"{i} {3 if i == 1 else 1} {pd} {qd} 0 {bs} 1 1 0 0.4 1 1.1 0.9;")
    out += ["];", "mpc.gen = [1 0 0 10 -10 1.03 100 1 10 0];", "mpc.branch = ["]
    for i in range(2, n + 1):
        p = rng.randint(max(1, i - 10), i - 1)
        r, x, b = rng.uniform(0.001, 0.01), rng.uniform(0.001, 0.01), rng.choice([0, 0.002])
        out.append(f"{p} {i} {r} {x} {b} 0 0 0 0 0 1 -360 360;")
    for _ in range(chords):
        a, b = rng.sample(range(1, n + 1), 2)
        out.append(f"{a} {b} 0.01 0.01 0 0 0 0 0 0 1 -360 360;")
    out.append("];")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def check(perron, case):
    units = "ohm-kw" if os.path.basename(case) == "case33bw.m" else "pu"
    base_mva, bus, branch, gen = read_case(case, units)
    v, y, s_load, slack, iters = newton(base_mva, bus, branch, gen)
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
    # Y holds the shunts: the sum of all injections is the line losses plus the shunts' power.
    s_inj = v * np.conj(y @ v)
    shunt = (bus[:, 4] - 1j * bus[:, 5]) / base_mva * np.abs(v) ** 2
    loss = np.sum(s_inj) - np.sum(shunt)
    s_slack = s_inj[slack] + s_load[slack]  # the source also serves the loads at its bus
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
    print(f"powerflow oracle: {os.path.basename(case)} OK")


def read_islanded_scenario(path):
    """The network of a scenario file in p.u.: Y (lines, couplings, impedance loads), the
    constant-power and ZIP loads, the inverters, and the SI bases of every bus."""
    import tomllib

    with open(path, "rb") as f:
        sc = tomllib.load(f)
    net = sc["network"]
    assert net["mode"] == "islanded"
    si = net["units"] == "si"
    w0 = 2 * np.pi * net.get("frequency", 60.0)
    loads = []  # (bus index, p, q, zip_p, zip_q)
    lines = []  # (from, to, r, x) p.u.
    if "case" in net:
        case = os.path.join(os.path.dirname(path), net["case"])
        base_mva, bus, branch, gen = read_case(case, net.get("case_units", "pu"))
        ids = [str(int(b)) for b in bus[:, 0]]
        s_base = base_mva * 1e6
        v_base = bus[:, 9] * 1e3
        index = {b: i for i, b in enumerate(ids)}
        for br in branch:
            lines.append((index[str(int(br[0]))], index[str(int(br[1]))], br[2], br[3]))
        for i, row in enumerate(bus):
            if row[2] or row[3]:
                loads.append((i, row[2] / base_mva, row[3] / base_mva, (0, 0, 1), (0, 0, 1)))
            assert row[4] == 0 and row[5] == 0, "shunts not handled by this oracle"
    else:
        ids = [b["id"] for b in sc["bus"]]
        s_base = net["base_power"]
        v_base = np.full(len(ids), net["base_voltage"])
        index = {b: i for i, b in enumerate(ids)}
        zb = v_base[0] ** 2 / s_base if si else 1.0
        for ln in sc.get("line", []):
            lines.append((index[ln["from"]], index[ln["to"]], ln["r"] / zb, ln["x"] / zb))
    n_bus = len(ids)
    zbase = v_base**2 / s_base if si else np.ones(n_bus)
    sbase = s_base if si else 1.0
    invs = sc.get("inverter", [])
    n = n_bus + len(invs)
    y = np.zeros((n, n), dtype=complex)

    def branch(f, t, z):
        yy = 1.0 / z
        y[f, f] += yy
        y[t, t] += yy
        y[f, t] -= yy
        y[t, f] -= yy

    for f, t, r, x in lines:
        branch(f, t, complex(r, x))
    for ld in sc.get("load", []):
        b = index[ld["bus"]]
        if ld["model"] == "impedance":
            y[b, b] += 1.0 / (complex(ld["r"], ld["x"]) / zbase[b])
        else:
            zp = tuple(ld.get("zip_p", (0, 0, 1)))
            loads.append((b, ld["p"] / sbase, ld.get("q", 0.0) / sbase, zp,
                          tuple(ld.get("zip_q", zp))))
    inv = []
    for j, v in enumerate(invs):
        b = index[v["bus"]]
        branch(n_bus + j, b, complex(v["r"], v["x"]) / zbase[b])
        m, nq = v["droop_p"], v["droop_q"]
        if si:
            m, nq = m * s_base / w0, nq * s_base / v_base[b]
        vb = v_base[b] if si else 1.0
        inv.append(dict(agent=v["agent"], m=m, n=nq, p_set=v.get("p_set", 0.0) / sbase,
                        q_set=v.get("q_set", 0.0) / sbase, v_set=v.get("v_set", vb) / vb))
    return dict(ids=ids, y=y, loads=loads, inv=inv, n_bus=n_bus, s_base=s_base,
                v_base=v_base, f0=net.get("frequency", 60.0))


def droop_equilibrium(model):
    from scipy.optimize import root

    y, nb, inv = model["y"], model["n_bus"], model["inv"]
    n = y.shape[0]

    def unpack(x):
        va = np.concatenate([x[:nb], [0.0], x[nb:n - 1]])  # first EMF angle = 0
        vm = x[n - 1:2 * n - 1]
        return va, vm, x[-1]

    def residual(x):
        va, vm, omega = unpack(x)
        v = vm * np.exp(1j * va)
        s = v * np.conj(y @ v)
        for b, p, q, zp, zq in model["loads"]:
            a = abs(v[b])
            s[b] += p * (zp[0] * a * a + zp[1] * a + zp[2]) + 1j * q * (zq[0] * a * a + zq[1] * a + zq[2])
        f = list(s.real[:nb]) + list(s.imag[:nb])
        for j, d in enumerate(inv):
            k = nb + j
            f.append(s[k].real - d["p_set"] - (1 - omega) / d["m"])
            f.append(vm[k] - d["v_set"] + d["n"] * (s[k].imag - d["q_set"]))
        return np.array(f)

    x0 = np.concatenate([np.zeros(n - 1), np.ones(n), [1.0]])
    x0[n - 1 + nb:2 * n - 1] = [d["v_set"] for d in inv]
    sol = root(residual, x0, method="hybr", options={"xtol": 1e-14, "maxfev": 100000})
    res = np.max(np.abs(residual(sol.x)))
    assert res < 1e-10, f"oracle did not converge: {sol.message}, |F| = {res}"
    va, vm, omega = unpack(sol.x)
    v = vm * np.exp(1j * va)
    return v, v * np.conj(y @ v), omega


def check_islanded(perron, path):
    model = read_islanded_scenario(path)
    v, s, omega = droop_equilibrium(model)
    out = subprocess.run([perron, "powerflow", path, "--format", "json"], capture_output=True,
                         text=True, check=True)
    j = json.loads(out.stdout)
    assert j["converged"] is True and j["mode"] == "islanded", j
    nb = model["n_bus"]
    assert [b["id"] for b in j["buses"]] == model["ids"]
    vm = np.array([b["vm_pu"] for b in j["buses"]])
    # perron's reference is the first inverter's EMF angle, as the oracle's.
    va = np.deg2rad([b["va_deg"] for b in j["buses"]])
    dv = np.max(np.abs(vm - np.abs(v[:nb])))
    da = np.max(np.abs(np.angle(np.exp(1j * (va - np.angle(v[:nb]))))))
    df = abs(j["frequency_hz"] - omega * model["f0"])
    assert dv < 1e-8, f"voltage magnitudes differ by {dv}"
    assert da < 1e-8, f"voltage angles differ by {da} rad"
    assert df < 1e-8 * model["f0"], f"frequency differs by {df} Hz"
    by_agent = {x["agent"]: x for x in j["inverters"]}
    sb = model["s_base"]
    for k, d in enumerate(model["inv"]):
        got = by_agent[d["agent"]]
        sk = s[nb + k]
        assert abs(got["p"] - sk.real * sb) < 1e-8 * sb, (d["agent"], got["p"], sk.real * sb)
        assert abs(got["q"] - sk.imag * sb) < 1e-8 * sb, (d["agent"], got["q"], sk.imag * sb)
    print(f"islanded droop oracle: {os.path.basename(path)} OK (|dV| {dv:.1e} p.u., "
          f"|dtheta| {da:.1e} rad, |df| {df:.1e} Hz, f = {j['frequency_hz']:.6f} Hz)")


def main():
    perron = sys.argv[1]
    if len(sys.argv) > 2:
        if sys.argv[2].endswith(".toml"):
            check_islanded(perron, sys.argv[2])
        else:
            check(perron, sys.argv[2])
        return
    here = os.path.dirname(os.path.abspath(__file__))
    examples = os.path.join(here, "..", "examples", "network")
    check(perron, os.path.join(examples, "case33bw.m"))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "mesh.m")
        random_meshed_case(path)
        check(perron, path)
    import tomllib

    islanded = 0
    for name in sorted(os.listdir(examples)):
        if name.endswith(".toml"):
            with open(os.path.join(examples, name), "rb") as f:
                if tomllib.load(f)["network"]["mode"] == "islanded":
                    check_islanded(perron, os.path.join(examples, name))
                    islanded += 1
    assert islanded >= 3, islanded


if __name__ == "__main__":
    main()
