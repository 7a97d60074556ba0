#!/usr/bin/python3
"""Peer for perron's closed-loop simulation: scipy.integrate.solve_ivp(method='RK45').

State x = [Vn, Q, E, P] (4n). Per-loop weights (closed form, divided by lambda so each W/lambda
has Perron vector v with eigenvalue 1): Av for v = kappa, Aq for v = 1/KQ, Ap for v = 1/KP.
    V   = Vn - KQ o Q
    dQ  = kQ (Aq Q - Q)
    dVn = kV (Av V - V + b o (kappa Vr - V)) + KQ o dQ
    dE  = -KP o P / T
    Ed  = (E0 - E) / KP
    dP  = kP (Ap P - P) + kE (Ap Ed - Ed)   [evaluated as Ap (kP P + kE Ed) - kP P - kE Ed]
kV = kQ = 2, kP = 4, kE = 10, T = 10, E0 = 1, Vr = 1, b = 1 on agent 0 only.
KQ = KP = 1/v from the target file; kappa = 1 (or v with --kappa target).
Initial state (seeded): V ~ 1 + U(-0.05, 0.05), Q ~ U(-0.1, 0.1), Vn = V + KQ Q,
E ~ U(0.2, 0.9), P ~ U(-0.1, 0.1).
With --agents AGENTS.csv (written by `perron generate --scenario`; columns id, kappa, droop_q,
inv_capacity, soc0, p0, q0, v0, leader) kappa, KQ = droop_q, KP = inv_capacity, b = leader and
the initial state (V = v0, Q = q0, Vn = V + KQ Q, E = soc0, P = p0) come from that file instead.
Times the solve_ivp call only (weights and initial state are built before). Reports nfev,
accepted steps and checksums of the final state (norm, spread of E, max |V - kappa Vr|).
"""

import argparse

import numpy as np
from scipy.integrate import solve_ivp

import common
import weights_numpy

KV, KQG, KPG, KE, TS, E0, VR = 2.0, 2.0, 4.0, 10.0, 10.0, 1.0, 1.0


def make_rhs(av, aq, ap, kappa, kq, kp, b):
    n = len(kappa)
    bk = b * kappa * VR
    inv_kp = 1.0 / kp
    counter = {"nfev": 0}

    def rhs(t, x):
        counter["nfev"] += 1
        vn, q, e, p = x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:]
        dx = np.empty_like(x)
        dq = dx[n:2 * n]
        np.subtract(aq @ q, q, out=dq)
        dq *= KQG
        v = vn - kq * q
        dvn = dx[:n]
        np.subtract(av @ v, v, out=dvn)
        dvn += bk - b * v
        dvn *= KV
        dvn += kq * dq
        np.multiply(kp, p, out=dx[2 * n:3 * n])
        dx[2 * n:3 * n] *= -1.0 / TS
        u = KPG * p + KE * ((E0 - e) * inv_kp)
        np.subtract(ap @ u, u, out=dx[3 * n:])
        return dx

    return rhs, counter


def read_agents(path, g):
    import csv
    with open(path, newline="", encoding="utf-8-sig") as f:
        rows = [r for r in csv.DictReader(f)]
    keys = [r["id"].strip() for r in rows]
    keys = np.array([int(k) for k in keys]) if g.ids.dtype.kind in "iu" else np.array(keys)
    idx = g.index_of(keys)
    if np.any(idx < 0) or len(np.unique(idx)) != g.n or len(idx) != g.n:
        raise SystemExit(f"{path}: ids do not match the graph's nodes")
    cols = {}
    for c in ("kappa", "droop_q", "inv_capacity", "soc0", "p0", "q0", "v0", "leader"):
        a = np.empty(g.n)
        a[idx] = [float(r[c]) for r in rows]
        cols[c] = a
    return cols


def setup(g, v, seed, kappa_mode, agents=None):
    z = g.adjacency()
    n = g.n
    if agents is not None:
        kappa, kq, kp, b = agents["kappa"], agents["droop_q"], agents["inv_capacity"], agents["leader"]
        av = weights_numpy.design_weights_fast(z, kappa, 1.0)
        aq = weights_numpy.design_weights_fast(z, 1.0 / kq, 1.0)
        ap = aq if np.array_equal(kp, kq) else weights_numpy.design_weights_fast(z, 1.0 / kp, 1.0)
        x0 = np.concatenate([agents["v0"] + kq * agents["q0"], agents["q0"], agents["soc0"], agents["p0"]])
        return (av, aq, ap, kappa, kq, kp, b), x0
    kq = kp = 1.0 / v
    kappa = np.ones(n) if kappa_mode == "one" else v.copy()
    b = np.zeros(n)
    b[0] = 1.0
    # W/lambda: closed form with lambda = 1 (each has eigenvalue 1 and Perron vector v).
    av = weights_numpy.design_weights_fast(z, kappa, 1.0)
    aq = weights_numpy.design_weights_fast(z, 1.0 / kq, 1.0)
    ap = aq if kp is kq else weights_numpy.design_weights_fast(z, 1.0 / kp, 1.0)
    rng = np.random.default_rng(seed)
    v0 = 1.0 + rng.uniform(-0.05, 0.05, n)
    q0 = rng.uniform(-0.1, 0.1, n)
    e0 = rng.uniform(0.2, 0.9, n)
    p0 = rng.uniform(-0.1, 0.1, n)
    x0 = np.concatenate([v0 + kq * q0, q0, e0, p0])
    return (av, aq, ap, kappa, kq, kp, b), x0


def main():
    p = common.add_io_args(argparse.ArgumentParser(description=__doc__,
                                                   formatter_class=argparse.RawDescriptionHelpFormatter))
    p.add_argument("--target", required=True, help="target CSV (node,value); KQ = KP = 1/value")
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--atol", type=float, default=1e-9)
    p.add_argument("--seed", type=int, default=1, help="seed of the initial state")
    p.add_argument("--kappa", choices=["one", "target"], default="one")
    p.add_argument("--agents", help="agents.csv of `perron generate --scenario` (parameters and "
                                    "initial state; overrides --kappa and --seed)")
    p.set_defaults(repeats=1)
    a = p.parse_args()
    g = common.read_edges(a.edges)
    v = common.read_targets(a.target, g)
    agents = read_agents(a.agents, g) if a.agents else None
    model, x0 = setup(g, v, a.seed, a.kappa, agents)
    rhs, counter = make_rhs(*model)
    steps = {"accepted": -1}

    def count_steps(t, x):  # an event that never fires: called once per accepted step (+1)
        steps["accepted"] += 1
        return 1.0

    def run():
        counter["nfev"] = 0
        steps["accepted"] = -1
        return solve_ivp(rhs, (0.0, a.duration), x0, method="RK45", rtol=a.rtol, atol=a.atol,
                         t_eval=[a.duration], events=count_steps)

    t, times, sol = common.median_time(run, a.repeats, a.budget)
    if not sol.success:
        raise SystemExit(f"solve_ivp failed: {sol.message}")
    n = g.n
    xf = sol.y[:, -1]
    kappa, kq = model[3], model[4]
    vf = xf[:n] - kq * xf[n:2 * n]
    ef = xf[2 * n:3 * n]
    common.emit({
        "peer": "simulate_scipy", "kernel": "simulate", "nodes": n, "links": g.m,
        "simulate_s": t, "times_s": times, "simulated_time_s": float(sol.t[-1]),
        "rhs_evaluations": int(sol.nfev), "steps": steps["accepted"],
        "step_attempts": (int(sol.nfev) - 2) // 6,
        "rtol": a.rtol, "atol": a.atol, "kappa": a.kappa, "seed": a.seed, "agents": a.agents,
        "final_state_norm": float(np.linalg.norm(xf)),
        "final_soc_spread": float(ef.max() - ef.min()),
        "final_max_voltage_error": float(np.max(np.abs(vf - kappa * VR))),
        "env": common.environment(),
    })


if __name__ == "__main__":
    main()
