#!/usr/bin/python3
"""Peer of `perron simulate` on a network scenario: scipy.integrate.solve_ivp(method='BDF') of
the network plant of docs/theory.md section 10 under perron's secondary control, written from
the equations (network_model.py reads the scenario TOML itself).

The index-1 DAE is integrated as an ODE in the differential states: every right-hand side
solves Kirchhoff's current law for the bus voltages (network_model.NetworkSolver: Newton on
the sparse real form with SuperLU, warm-started; one sparse LU solve when every load is a
constant impedance). State, per agent i (agents in file order, inverter i is agent i's):
    x = [delta, Pf, Qf, SoC, Vn, q_set, p_set, rho]   (8 blocks of n)
    |E_i| = Vn_i - n_i (Qf_i - q_set_i),  E_i = |E_i| e^{j delta_i},
    P_i + j Q_i = E_i conj(y_i (E_i - V_b(i))),
    omega_i = 1 - m_i (Pf_i - p_set_i - rho_i),
    delta'  = omega_0 (omega_i - omega_ref)   (omega_ref = 1 grid-connected, omega_1 islanded)
    Pf'     = omega_c (P - Pf),  Qf' = omega_c (Q - Qf)
    SoC'    = -(S_b / 1000) P / (3600 C) * (1/eta if P > 0 else eta)      (S_b in VA, C in kWh)
    with secondary control (V = |V_b(i)|, Ed = (E0 - SoC) / KP, A = W / lambda per loop):
    uQ = kQ (Aq Qf - Qf),  uV = kV (Av V - V + b (kappa Vr - V))
    r_vn = uV + KQ uQ,  r_q = uQ  (the law's two Q-V rates), and one integrator per knob:
    u' = 2 [w uV + (1 - w) (KQ + n) uQ]  (slot 4: the EMF offset u; slot 5: q_set, constant;
    w = [control] priority_voltage, 1/2 the rate r_vn + n r_q of the old sum Vn + n q_set),
    p_set' = kP (Ap Pf - Pf) + kE (Ap Ed - Ed),
    u held in [v_min, v_max] and |p_set| <= rating while the rate points outward
    rho' = k_f (1 - omega) / m - k_c (L rho)    (DAPI; L the in-neighbour Laplacian)
The initial state is the primary-droop steady state at the inverters' own set points (v_set,
q_set, p_set, rho = 0), solved with scipy.optimize.root, and SoC = soc0. A load event adds a
constant-power load dP + j dQ (p.u.) at the agent's bus; a reference event sets the leaders'
V^r. Only solve_ivp (the segments between events) is timed.

usage: network_peer.py SCENARIO.toml [--rtol R] [--atol A] [--trace OUT.csv] [--duration T]
Prints one JSON line: simulate_s, rhs_evaluations, network Newton iterations, final values.
"""

import argparse
import json
import os
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import network_model  # noqa: E402


class Plant:
    def __init__(self, mo: network_model.Model):
        self.mo = mo
        self.net = network_model.NetworkSolver(mo)
        self.n = len(mo.ids)
        self.w0 = 2 * np.pi * mo.f0
        self.vr = np.full(self.n, mo.gains["Vr"])
        self.nfev = 0

    def powers(self, delta, em):
        mo = self.mo
        e = em * np.exp(1j * delta)
        vbus = self.net.solve(e)
        v_all = np.empty(mo.y.shape[0], complex)
        v_all[self.net.unknown] = vbus
        if mo.slack >= 0:
            v_all[mo.slack] = mo.slack_v
        vb = v_all[mo.inv_bus]
        s = e * np.conj(mo.inv_y * (e - vb))
        return s, vb, v_all

    def rhs(self, t, x):
        self.nfev += 1
        mo, n, g = self.mo, self.n, self.mo.gains
        delta, pf, qf, soc, vn, qs, ps, rho = x.reshape(8, n)
        em = vn - mo.n * (qf - qs)
        s, vb, _ = self.powers(delta, em)
        p, q = s.real, s.imag
        omega = 1.0 - mo.m * (pf - ps - rho)
        omega_ref = omega[0] if mo.islanded else 1.0
        d = np.zeros((8, n))
        d[0] = self.w0 * (omega - omega_ref)
        d[1] = mo.wc * (p - pf)
        d[2] = mo.wc * (q - qf)
        cells = np.where(p > 0, p / mo.eta, p * mo.eta)
        d[3] = -(mo.s_base / 1000.0) * cells / (3600.0 * mo.cap_kwh)
        if mo.secondary:
            v = np.abs(vb)
            uq = g["kQ"] * (mo.aq @ qf - qf)
            uv = g["kV"] * (mo.av @ v - v + mo.leader * (mo.kappa * self.vr - v))
            w = g["w"]
            du = 2.0 * (w * uv + (1.0 - w) * (mo.kq + mo.n) * uq)
            ed = (g["E0"] - soc) / mo.kp
            dp = g["kP"] * (mo.ap @ pf - pf) + g["kE"] * (mo.ap @ ed - ed)
            au, ap = self.active(vn, ps, du, dp)
            d[4] = au * du
            d[6] = ap * dp
            if g["restoration"]:
                d[7] = g["kf"] * (1.0 - omega) / mo.m - g["kc"] * (mo.lap @ rho)
        return d.ravel()

    def active(self, u, ps, du, dp):
        """Conditional integration: 0 where a knob sits at a limit and its rate points out."""
        mo = self.mo
        if not mo.limits:
            return np.ones_like(u), np.ones_like(u)
        au = ~(((u >= mo.v_max) & (du > 0)) | ((u <= mo.v_min) & (du < 0)))
        ap = ~(((ps >= mo.p_max) & (dp > 0)) | ((ps <= -mo.p_max) & (dp < 0)))
        return au.astype(float), ap.astype(float)

    def jac(self, t, x):
        """The analytic Jacobian of rhs: the network enters through P, Q and |V_b| as functions
        of the EMFs (delta, |E|), differentiated through the linearised KCL (one sparse LU,
        2n solves); everything else is linear in the state."""
        mo, n, g = self.mo, self.n, self.mo.gains
        delta, pf, qf, soc, vn, qs, ps, rho = x.reshape(8, n)
        em = vn - mo.n * (qf - qs)
        s, vb, _ = self.powers(delta, em)
        e = em * np.exp(1j * delta)
        cur = mo.inv_y * (e - vb)
        # Directions: column k < n is d/d delta_k (dE_k = j E_k), k >= n is d/d|E|_k.
        de = np.zeros((n, 2 * n), complex)
        de[np.arange(n), np.arange(n)] = 1j * e
        de[np.arange(n), n + np.arange(n)] = e / em
        dv_unknown = self.net.sensitivity(de)
        dv_all = np.zeros((self.mo.y.shape[0], 2 * n), complex)
        dv_all[self.net.unknown] = dv_unknown
        dvb = dv_all[mo.inv_bus]
        ds = de * np.conj(cur)[:, None] + e[:, None] * np.conj(mo.inv_y[:, None] * (de - dvb))
        dp, dq = ds.real, ds.imag
        dvm = (np.conj(vb)[:, None] * dvb).real / np.abs(vb)[:, None]
        # Chain to the state: |E| = Vn - n (Qf - q_set).
        def to_state(d):  # d: (n, 2n) in (delta, |E|) -> (n, 8n)
            out = np.zeros((n, 8 * n))
            out[:, 0:n] = d[:, :n]
            out[:, 4 * n:5 * n] += d[:, n:]
            out[:, 2 * n:3 * n] += d[:, n:] * (-mo.n)[None, :]
            out[:, 5 * n:6 * n] += d[:, n:] * mo.n[None, :]
            return out
        jp, jq, jv = to_state(dp), to_state(dq), to_state(dvm)
        J = np.zeros((8 * n, 8 * n))
        blk = lambda r, c: (slice(r * n, (r + 1) * n), slice(c * n, (c + 1) * n))
        eye = np.eye(n)
        # omega = 1 - m (Pf - ps - rho): d omega / d(Pf, ps, rho) = (-m, m, m).
        domega = np.zeros((n, 8 * n))
        domega[:, n:2 * n] = -np.diag(mo.m)
        domega[:, 6 * n:7 * n] = np.diag(mo.m)
        domega[:, 7 * n:8 * n] = np.diag(mo.m)
        dref = domega[0:1] if mo.islanded else np.zeros((1, 8 * n))
        J[0:n] = self.w0 * (domega - dref)
        J[n:2 * n] = mo.wc[:, None] * jp
        J[blk(1, 1)] -= np.diag(mo.wc)
        J[2 * n:3 * n] = mo.wc[:, None] * jq
        J[blk(2, 2)] -= np.diag(mo.wc)
        slope = np.where(s.real > 0, 1.0 / mo.eta, mo.eta)
        J[3 * n:4 * n] = -((mo.s_base / 1000.0) * slope / (3600.0 * mo.cap_kwh))[:, None] * jp
        if mo.secondary:
            aq = mo.aq.toarray()
            av = mo.av.toarray()
            apm = mo.ap.toarray()
            duq = np.zeros((n, 8 * n))
            duq[:, 2 * n:3 * n] = g["kQ"] * (aq - eye)
            duv = g["kV"] * ((av - eye - np.diag(mo.leader)) @ jv)
            w = g["w"]
            J[4 * n:5 * n] = 2.0 * (w * duv + (1.0 - w) * (mo.kq + mo.n)[:, None] * duq)
            J[blk(6, 1)] = g["kP"] * (apm - eye)
            J[blk(6, 3)] = g["kE"] * (apm - eye) @ np.diag(-1.0 / mo.kp)
            # Knobs held at a limit have rate 0 (rows zeroed, as in the rhs).
            uv = g["kV"] * (mo.av @ np.abs(vb) - np.abs(vb) +
                            mo.leader * (mo.kappa * self.vr - np.abs(vb)))
            uq = g["kQ"] * (mo.aq @ qf - qf)
            ed = (g["E0"] - soc) / mo.kp
            au, ap = self.active(vn, ps, 2.0 * (w * uv + (1.0 - w) * (mo.kq + mo.n) * uq),
                                 g["kP"] * (mo.ap @ pf - pf) + g["kE"] * (mo.ap @ ed - ed))
            J[4 * n:5 * n] *= au[:, None]
            J[6 * n:7 * n] *= ap[:, None]
            if g["restoration"]:
                J[7 * n:8 * n] = -g["kf"] * domega / mo.m[:, None]
                J[blk(7, 7)] -= g["kc"] * mo.lap.toarray()
        return J

    def initial_state(self):
        """Primary droop steady state at the set points: P_i = p_set + (1 - omega)/m_i,
        |E_i| = v_set - n_i (Q_i - q_set), delta_1 = 0 islanded (omega unknown), omega = 1
        grid-connected."""
        mo, n = self.mo, self.n

        def unpack(z):
            if mo.islanded:
                return np.concatenate([[0.0], z[:n - 1]]), z[n - 1:2 * n - 1], z[-1]
            return z[:n], z[n:2 * n], 1.0

        def f(z):
            delta, em, omega = unpack(z)
            s, _, _ = self.powers(delta, em)
            return np.concatenate([s.real - mo.p_set - (1 - omega) / mo.m,
                                   em - mo.v_set + mo.n * (s.imag - mo.q_set)])

        z0 = (np.concatenate([np.zeros(n - 1), mo.v_set, [1.0]]) if mo.islanded
              else np.concatenate([np.zeros(n), mo.v_set]))
        sol = root(f, z0, method="hybr", options={"xtol": 1e-14})
        if np.max(np.abs(f(sol.x))) > 1e-10:
            raise SystemExit(f"initial droop power flow did not converge: {sol.message}")
        delta, em, _ = unpack(sol.x)
        s, _, _ = self.powers(delta, em)
        return np.concatenate([delta, s.real, s.imag, mo.soc0, mo.v_set, mo.q_set, mo.p_set,
                               np.zeros(n)])

    def outputs(self, x):
        mo, n = self.mo, self.n
        delta, pf, qf, soc, vn, qs, ps, rho = x.reshape(8, n)
        s, vb, v_all = self.powers(delta, vn - mo.n * (qf - qs))
        omega = 1.0 - mo.m * (pf - ps - rho)
        return dict(v=np.abs(vb), q=qf, p=pf, soc=soc, vn=vn, f=omega * mo.f0, p_inst=s.real,
                    q_inst=s.imag)


def simulate(mo, rtol, atol, duration):
    plant = Plant(mo)
    x = plant.initial_state()
    dt = mo.output_interval
    grid = np.round(np.arange(0.0, duration + 0.5 * dt, dt) / dt) * dt
    # Outputs are computed segment by segment: the network's loads change at events.
    times, states, outputs = [0.0], [x.copy()], [plant.outputs(x)]
    events = [e for e in mo.events if e[0] <= duration]
    bounds = sorted({e[0] for e in events if 0.0 < e[0] < duration}) + [duration]
    t0, elapsed, ei = 0.0, 0.0, 0
    for t1 in bounds:
        applied = False
        while ei < len(events) and events[ei][0] <= t0:
            apply_event(plant, events[ei])
            ei += 1
            applied = True
        if applied:  # the sample at an event's time is taken after the event (as perron's)
            outputs[-1] = plant.outputs(x)
        t_eval = grid[(grid > t0 + 1e-12) & (grid <= t1 + 1e-12)]
        start = time.perf_counter()
        sol = solve_ivp(plant.rhs, (t0, t1), x, method="BDF", rtol=rtol, atol=atol, t_eval=t_eval,
                        jac=plant.jac)
        elapsed += time.perf_counter() - start
        if not sol.success:
            raise SystemExit(f"solve_ivp failed at t = {sol.t[-1]}: {sol.message}")
        x = sol.y[:, -1].copy()
        times += list(sol.t)
        states += list(sol.y.T)
        outputs += [plant.outputs(y) for y in sol.y.T]
        t0 = t1
    return plant, np.array(times), np.array(states), outputs, elapsed


def apply_event(plant, e):
    t, kind, agent, dp, dq, value = e
    mo = plant.mo
    if kind == "load":
        plant.net.add_power_load(int(mo.inv_bus[agent]), dp, dq)
    elif kind == "reference":
        if agent >= 0:
            plant.vr[agent] = value
        else:
            plant.vr[mo.leader > 0] = value


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario")
    ap.add_argument("--rtol", type=float)
    ap.add_argument("--atol", type=float)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--trace", help="write the sampled trajectory (CSV)")
    a = ap.parse_args()
    mo = network_model.read_scenario(a.scenario)
    rtol = a.rtol or mo.rtol
    atol = a.atol or mo.atol
    duration = a.duration or mo.duration
    plant, times, states, outputs, elapsed = simulate(mo, rtol, atol, duration)
    final = outputs[-1]
    if a.trace:
        cols = ["time"]
        for key in ("V", "Q", "P", "E", "Vn", "f"):
            cols += [f"{key}[{i}]" for i in mo.ids]
        with open(a.trace, "w") as f:
            f.write(",".join(cols) + "\n")
            for t, o in zip(times, outputs):
                row = [t] + [float(v) for key in ("v", "q", "p", "soc", "vn", "f") for v in o[key]]
                f.write(",".join(repr(v) for v in row) + "\n")
    kq_q = mo.kq * final["q"]
    kp_p = mo.kp * final["p"]
    print(json.dumps({
        "peer": "network_peer", "scenario": os.path.basename(a.scenario),
        "agents": len(mo.ids), "buses": int(mo.y.shape[0]), "simulate_s": elapsed,
        "simulated_time_s": float(times[-1]), "rtol": rtol, "atol": atol,
        "rhs_evaluations": plant.nfev, "network_newton_iterations": plant.net.newton_iterations,
        "network_solve_failures": plant.net.failures,
        "final_frequency_hz": final["f"].tolist(),
        "final_max_voltage_error": float(np.max(np.abs(final["v"] - mo.kappa * plant.vr))),
        "final_reactive_spread": float(kq_q.max() - kq_q.min()),
        "final_active_spread": float(kp_p.max() - kp_p.min()),
        "final_soc_spread": float(final["soc"].max() - final["soc"].min()),
    }))


if __name__ == "__main__":
    main()
