#!/usr/bin/python3
"""The over-determination of the paper's Problem 1 on a network (issue 7, item 5), in numbers.

usage: network_overdetermination.py [SCENARIO.toml] [--check] [--json OUT] [--peer-trace CSV]
Default scenario: examples/network/paper_feeder.toml, at its load after both load steps.

On the network plant (docs/theory.md section 10) every inverter has one voltage knob, its EMF
magnitude |E_i|, for two objectives: the preset voltage V_i = kappa_i V^r (u_V,i = 0) and the
proportional reactive sharing K^Q_i Q_i equal (u_Q,i = 0). At an equilibrium of the outputs
(P, Q, V constant; SoC balanced and the frequency restored, so that the P/SoC loop holds
K^P_i P_i equal) the unknowns are the EMF angles delta_2..delta_N (delta_1 = 0) and the
magnitudes |E_1..N|: 2N - 1 numbers. The network fixes P, Q and V from them. The objectives
ask for
    K^P_i P_i = K^P_1 P_1          (N - 1 equations)
    e_V,i = (A_v V - V + b (kappa V^r - V))_i = 0      (N)
    e_Q,i = (A_q Q - Q)_i = 0      (N - 1 independent: xi_q^T e_Q = 0 for every Q)
i.e. 3N - 2 equations: N - 1 too many. The law (control_law.hpp) settles where its knob stops,
    kV e_V,i + (K^Q_i + n_i) kQ e_Q,i = 0,     i = 1..N          (the compromise)
(the plant's EMF offset u_i, |E_i| = u_i - n_i (Qf_i - q_i^set), integrates
u' = 2 [w u_V + (1 - w) (K^Q + n) u_Q] with w = [control] priority_voltage = 1/2 by default,
docs/theory.md 10.4: every set-point rate is 0 there). This script solves
  1. the full system in least squares (scipy.optimize.least_squares): its residual is not 0;
  2. the compromise (scipy.optimize.root): what each objective misses by;
  3. the priority weight: alpha kV e_V + (1 - alpha) (K^Q + n) kQ e_Q = 0 for alpha in (0, 1)
     (alpha is the plant's priority_voltage w);
  4. the remedy: presets kappa* from a power flow at the nominal operating point (the leader
     keeps V_1 = kappa_1 V^r, the others take the voltages that K^Q-proportional sharing gives
     there); both objectives then hold at that point, and the script shows how far they miss
     as every load is scaled by lambda away from it.
With --check it asserts each statement (a test: tests/CMakeLists.txt runs it).
"""

import argparse
import json
import os
import sys

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import least_squares, root

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "peers"))
import network_model  # noqa: E402
import network_peer  # noqa: E402


class Equilibrium:
    def __init__(self, mo, load_scale=1.0, apply_events=True):
        self.mo = mo
        self.plant = network_peer.Plant(mo)
        net = self.plant.net
        if apply_events:
            for e in mo.events:
                if e[1] == "load":
                    net.add_power_load(int(mo.inv_bus[e[2]]), e[3], e[4])
        net.a *= load_scale
        net.b *= load_scale
        net.c *= load_scale
        if net.linear:
            net.lu = spla.splu((net.yu + sp.diags(net.a)).tocsc())
        self.n = len(mo.ids)
        x0 = self.plant.initial_state()
        d = x0.reshape(8, self.n)
        self.z0 = np.concatenate([d[0, 1:], d[4] - mo.n * (d[2] - d[5])])

    def outputs(self, z):
        n = self.n
        delta = np.concatenate([[0.0], z[:n - 1]])
        em = z[n - 1:]
        s, vb, _ = self.plant.powers(delta, em)
        return s.real, s.imag, np.abs(vb)

    def errors(self, z, kappa):
        mo, g = self.mo, self.mo.gains
        p, q, v = self.outputs(z)
        av = network_model.averaging(self.n, mo.links, kappa)
        e_v = av @ v - v + mo.leader * (kappa * g["Vr"] - v)
        e_q = mo.aq @ q - q
        share_p = mo.kp[1:] * p[1:] - mo.kp[0] * p[0]
        return share_p, e_v, e_q, p, q, v

    def compromise(self, kappa, alpha=0.5, p_given=None):
        """The knob's equilibrium; the P side is K^P sharing, or P_2..N = p_given[1:] (the
        active powers a finite run reached, to compare the Q-V side alone)."""
        mo, g = self.mo, self.mo.gains

        def f(z):
            sp_, e_v, e_q, p, *_ = self.errors(z, kappa)
            if p_given is not None:
                sp_ = p[1:] - p_given[1:]
            return np.concatenate([sp_, 2 * alpha * g["kV"] * e_v
                                   + 2 * (1 - alpha) * (mo.kq + mo.n) * g["kQ"] * e_q])

        sol = root(f, self.z0, method="hybr", options={"xtol": 1e-14})
        res = float(np.max(np.abs(f(sol.x))))
        return sol.x, res

    def both(self, kappa):
        """Least squares of all 3N - 2 objective equations (each in its own units: p.u.)."""
        def f(z):
            sp_, e_v, e_q, *_ = self.errors(z, kappa)
            return np.concatenate([sp_, e_v, e_q])

        sol = least_squares(f, self.z0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        return sol.x, float(np.max(np.abs(f(sol.x))))

    def presets(self, kappa):
        """kappa*: the leader at kappa_1 V^r, K^Q-proportional sharing, K^P sharing."""
        mo, g = self.mo, self.mo.gains
        lead = int(np.flatnonzero(mo.leader > 0)[0])

        def f(z):
            sp_, _, e_q, p, q, v = self.errors(z, kappa)
            kq_q = mo.kq * q
            return np.concatenate([sp_, kq_q[1:] - kq_q[0], [v[lead] - kappa[lead] * g["Vr"]]])

        sol = root(f, self.z0, method="hybr", options={"xtol": 1e-14})
        assert np.max(np.abs(f(sol.x))) < 1e-10, "preset power flow did not converge"
        _, _, _, _, _, v = self.errors(sol.x, kappa)
        return v / g["Vr"]

    def objectives(self, z, kappa):
        mo, g = self.mo, self.mo.gains
        _, _, _, p, q, v = self.errors(z, kappa)
        kq_q = mo.kq * q
        return dict(voltage_error=float(np.max(np.abs(v - kappa * g["Vr"]))),
                    reactive_spread=float(kq_q.max() - kq_q.min()),
                    reactive_relative_spread=float((kq_q.max() - kq_q.min()) / np.mean(np.abs(kq_q))),
                    v=v.tolist(), q=q.tolist(), p=p.tolist())


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?",
                    default=os.path.join(HERE, "..", "examples", "network", "paper_feeder.toml"))
    ap.add_argument("--check", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--peer-trace", help="a network_peer.py --trace CSV of the same scenario: "
                                         "its final V and Q must be the compromise")
    ap.add_argument("--perron", help="perron binary: `perron simulate` on the scenario must end "
                                     "at the compromise")
    a = ap.parse_args()
    mo = network_model.read_scenario(a.scenario)
    if not mo.islanded:
        raise SystemExit("the study solves islanded equilibria (delta_1 = 0 is the reference)")
    n = len(mo.ids)
    out = {"scenario": os.path.basename(a.scenario), "agents": n}
    eq = Equilibrium(mo)
    kappa = mo.kappa

    z_ls, ls_res = eq.both(kappa)
    out["least_squares_max_residual"] = ls_res
    print(f"{out['scenario']}: {n} inverters; unknowns 2N-1 = {2 * n - 1}, objective equations "
          f"3N-2 = {3 * n - 2}")
    print(f"1. all objectives at once, least squares: max residual {ls_res:.3e} p.u. (not 0: "
          f"over-determined)")

    z_c, res_c = eq.compromise(kappa)
    comp = eq.objectives(z_c, kappa)
    out["compromise"] = dict(comp, residual=res_c)
    print(f"2. the law's compromise (residual {res_c:.1e}): max |V_i - kappa_i V^r| = "
          f"{comp['voltage_error']:.4f} p.u., K^Q Q spread = {comp['reactive_spread']:.4f} p.u. "
          f"({100 * comp['reactive_relative_spread']:.0f} % of the mean)")
    print("   V =", np.round(comp["v"], 4), " kappa V^r =", kappa * mo.gains["Vr"])
    print("   K^Q Q =", np.round(mo.kq * np.array(comp["q"]), 4))

    sweep = []
    print("3. priority weight alpha (voltage) vs 1 - alpha (sharing):")
    print("   alpha   max|V - kappa V^r|   K^Q Q spread")
    for alpha in (0.05, 0.2, 0.5, 0.8, 0.95, 0.99):
        z, res = eq.compromise(kappa, alpha)
        o = eq.objectives(z, kappa)
        sweep.append(dict(alpha=alpha, residual=res, voltage_error=o["voltage_error"],
                          reactive_spread=o["reactive_spread"]))
        print(f"   {alpha:5.2f}   {o['voltage_error']:.5f}              {o['reactive_spread']:.5f}")
    out["priority_weight"] = sweep

    kstar = eq.presets(kappa)
    out["kappa_star"] = kstar.tolist()
    print("4. presets kappa* from the power flow at the nominal point:", np.round(kstar, 5),
          "(paper:", kappa, ")")
    _, ls_star = eq.both(kstar)
    out["kappa_star_least_squares_max_residual"] = ls_star
    print(f"   all objectives with kappa*: least-squares residual {ls_star:.1e} (consistent)")
    moves = []
    print("   load scale   kappa*: max|V - kappa* V^r|  K^Q Q spread | paper kappa: same")
    for lam in (0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5):
        e2 = Equilibrium(mo, load_scale=lam)
        zs, rs = e2.compromise(kstar)
        os_ = e2.objectives(zs, kstar)
        zp, rp = e2.compromise(kappa)
        op = e2.objectives(zp, kappa)
        moves.append(dict(load_scale=lam, kappa_star=dict(voltage_error=os_["voltage_error"],
                                                          reactive_spread=os_["reactive_spread"],
                                                          residual=rs),
                          paper_kappa=dict(voltage_error=op["voltage_error"],
                                           reactive_spread=op["reactive_spread"], residual=rp)))
        print(f"   {lam:5.2f}        {os_['voltage_error']:.5f}             "
              f"{os_['reactive_spread']:.5f}      | {op['voltage_error']:.5f}  "
              f"{op['reactive_spread']:.5f}")
    out["load_moves"] = moves

    if a.peer_trace:
        d = np.genfromtxt(a.peer_trace, delimiter=",", names=True)
        v_sim = np.array([d[f"V{i}"][-1] for i in mo.ids])
        q_sim = np.array([d[f"Q{i}"][-1] for i in mo.ids])
        dv = float(np.max(np.abs(v_sim - comp["v"])))
        dq = float(np.max(np.abs(q_sim - comp["q"])))
        out["peer_final_vs_compromise"] = dict(v=dv, q=dq)
        print(f"5. simulated final state vs the compromise: |dV| {dv:.1e}, |dQ| {dq:.1e} p.u.")

    if a.perron:
        import subprocess
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run([a.perron, "simulate", a.scenario, "--out", tmp, "--no-plots",
                            "--quiet"], check=True)
            d = np.genfromtxt(os.path.join(tmp, "timeseries.csv"), delimiter=",", names=True)
        v_sim = np.array([d[f"V{i}"][-1] for i in mo.ids])
        q_sim = np.array([d[f"Q{i}"][-1] for i in mo.ids])
        p_sim = np.array([d[f"P{i}"][-1] for i in mo.ids])
        soc = np.array([d[f"E{i}"][-1] for i in mo.ids])
        dv = float(np.max(np.abs(v_sim - comp["v"])))
        dq = float(np.max(np.abs(q_sim - comp["q"])))
        # The same compromise at the active powers the run reached: the Q-V side alone.
        z_p, res_p = eq.compromise(kappa, p_given=p_sim)
        at_p = eq.objectives(z_p, kappa)
        dv_p = float(np.max(np.abs(v_sim - at_p["v"])))
        dq_p = float(np.max(np.abs(q_sim - at_p["q"])))
        out["perron_final_vs_compromise"] = dict(v=dv, q=dq, soc_spread=float(np.ptp(soc)),
                                                 v_at_its_p=dv_p, q_at_its_p=dq_p)
        print(f"6. perron simulate's final state vs the compromise: |dV| {dv:.1e}, |dQ| {dq:.1e} "
              f"p.u. (its SoC spread {np.ptp(soc):.1e}, which the compromise takes as 0); at the "
              f"run's own P: |dV| {dv_p:.1e}, |dQ| {dq_p:.1e}")

    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    if a.check:
        assert ls_res > 1e-3, "the objectives are consistent here: no over-determination"
        assert res_c < 1e-10 and ls_star < 1e-9
        assert comp["voltage_error"] > 1e-3 and comp["reactive_relative_spread"] > 1e-2
        ve = [s["voltage_error"] for s in sweep]
        rs = [s["reactive_spread"] for s in sweep]
        assert all(s["residual"] < 1e-10 for s in sweep)
        assert all(x > y for x, y in zip(ve, ve[1:])), "voltage error must fall as alpha rises"
        assert all(x < y for x, y in zip(rs, rs[1:])), "sharing spread must grow as alpha rises"
        nominal = [m for m in moves if m["load_scale"] == 1.0][0]["kappa_star"]
        assert nominal["voltage_error"] < 1e-8 and nominal["reactive_spread"] < 1e-8
        off = [m["kappa_star"] for m in moves if m["load_scale"] != 1.0]
        assert all(o["voltage_error"] > 1e-6 and o["reactive_spread"] > 1e-6 for o in off)
        if a.perron:
            assert out["perron_final_vs_compromise"]["v"] < 1e-3
            assert out["perron_final_vs_compromise"]["q"] < 1e-3
            # What remains is the lag behind P, still moving with the SoCs at 80 s.
            assert out["perron_final_vs_compromise"]["v_at_its_p"] < 1e-5
            assert out["perron_final_vs_compromise"]["q_at_its_p"] < 1e-5
        if a.peer_trace:
            # The compromise assumes SoC balanced (K^P P shared); a finite run is close to it.
            assert out["peer_final_vs_compromise"]["v"] < 1e-3
            assert out["peer_final_vs_compromise"]["q"] < 1e-3
        print("over-determination checks: OK")


if __name__ == "__main__":
    main()
