"""A scenario file's network plant in numpy, written from docs/theory.md section 10 and the
README's network tables (nothing shared with the C++ code). Used by network_peer.py (the
scipy peer of `perron simulate` on a network) and bench/network_overdetermination.py.

read_scenario(path) returns a Model: the agents (kappa, KQ, KP, leader, soc0), the
communication graph and the three per-loop averaging matrices A = W / lambda (closed form of
Lemma 1, A v = v), the gains, and the network in per unit:
  * Y (n_bus x n_bus, complex, sparse): lines (pi model) plus every inverter's coupling
    admittance y_i on the diagonal of its bus;
  * per bus the ZIP load current coefficients a, b, c of
        I_load(V) = a V + b V/|V| + c V/|V|^2,  a = p z_p - j q z_q, b = p i_p - j q i_q,
        c = p c_p - j q c_q  (constant impedance: z = 1);
  * per inverter: bus, y_i, m_i, n_i, v_set, q_set, p_set, omega_c, C_i (kWh), eta_i.
SI values are converted on the bases: Z_base = V_base^2 / S_base, m_pu = m S_base / omega_0,
n_pu = n S_base / V_base, an impedance load r + jx as the admittance 1 / z_pu.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg  # noqa: F401  (sp.linalg)


def read_matpower(path, units):
    """mpc.baseMVA, bus, branch of a MATPOWER case (data rows only)."""
    text = open(path).read()

    def matrix(name):
        m = re.search(r"mpc\." + name + r"\s*=\s*\[(.*?)\]\s*;", text, re.S)
        rows = []
        for line in m.group(1).split("\n"):
            for part in line.split("%")[0].split(";"):
                vals = part.replace(",", " ").split()
                if vals:
                    rows.append([float(v) for v in vals])
        return np.array(rows)

    base_mva = float(re.search(r"mpc\.baseMVA\s*=\s*([0-9.eE+-]+)", text).group(1))
    bus, branch = matrix("bus"), matrix("branch")
    branch = branch[branch[:, 10] > 0].copy()
    bus = bus.copy()
    if units == "ohm-kw":
        zb = bus[0, 9] ** 2 / base_mva
        branch[:, 2:5] *= [1 / zb, 1 / zb, zb]
        bus[:, 2:6] /= 1000.0
    bus[:, 2:6] /= base_mva  # MW -> p.u.
    return base_mva, bus, branch


@dataclass
class Model:
    ids: list
    leader: np.ndarray
    kappa: np.ndarray
    kq: np.ndarray
    kp: np.ndarray
    soc0: np.ndarray
    links: list  # (sender, receiver) agent indices
    av: sp.csr_matrix
    aq: sp.csr_matrix
    ap: sp.csr_matrix
    lap: sp.csr_matrix  # Laplacian over in-neighbours: (L rho)_i = sum_j (rho_i - rho_j)
    gains: dict
    secondary: bool
    islanded: bool
    f0: float
    s_base: float  # VA
    bus_ids: list
    y: sp.csr_matrix
    slack: int
    slack_v: complex
    load_a: np.ndarray
    load_b: np.ndarray
    load_c: np.ndarray
    inv_bus: np.ndarray
    inv_y: np.ndarray
    m: np.ndarray
    n: np.ndarray
    v_set: np.ndarray
    q_set: np.ndarray
    p_set: np.ndarray
    wc: np.ndarray
    cap_kwh: np.ndarray
    eta: np.ndarray
    duration: float
    output_interval: float
    # Set-point limits (theory 10.4): u in [v_min, v_max], |p_set| <= p_max (inf: unrated).
    limits: bool = True
    v_min: float = 0.8
    v_max: float = 1.2
    p_max: np.ndarray = None
    events: list = field(default_factory=list)  # (time, kind, agent index or -1, dP, dQ, value)
    rtol: float = 1e-6
    atol: float = 1e-9


def averaging(n, links, v):
    """A = W / lambda, w_ij = v_i v_j / sum_{k in N_i} v_k^2 (Lemma 1 with lambda = 1)."""
    s = np.zeros(n)
    for j, i in links:
        s[i] += v[j] ** 2
    rows = [i for j, i in links]
    cols = [j for j, i in links]
    data = [v[i] * v[j] / s[i] for j, i in links]
    return sp.csr_matrix((data, (rows, cols)), shape=(n, n))


def read_scenario(path):
    with open(path, "rb") as f:
        sc = tomllib.load(f)
    here = os.path.dirname(os.path.abspath(path))
    agents = sc["agent"]
    ids = [a["id"] for a in agents]
    index = {a: k for k, a in enumerate(ids)}
    n_ag = len(ids)
    leader = np.array([a.get("pinning_gain", 1.0) if a.get("leader", False) else 0.0 for a in agents])
    kappa = np.array([a.get("kappa", 1.0) for a in agents])
    kq = np.array([a["droop_q"] for a in agents], dtype=float)
    kp = np.array([a["inv_capacity"] for a in agents], dtype=float)
    soc0 = np.array([a.get("soc0", 0.5) for a in agents])
    links = [(index[l["from"]], index[l["to"]]) for l in sc["link"]]
    ctl = sc.get("control", {})
    gains = dict(kV=ctl.get("k_voltage", 1.0), kQ=ctl.get("k_reactive", 1.0),
                 kP=ctl.get("k_power", 1.0), kE=ctl.get("k_energy", 1.0),
                 E0=ctl.get("soc_reference", 1.0), kf=ctl.get("k_frequency", 1.0),
                 kc=ctl.get("k_frequency_consensus", 1.0),
                 restoration=ctl.get("frequency_restoration", True),
                 w=ctl.get("priority_voltage", 0.5),
                 Vr=sc.get("grid", {}).get("reference_voltage", 1.0))
    deg = np.zeros(n_ag)
    lap_r, lap_c, lap_d = [], [], []
    for j, i in links:
        deg[i] += 1
        lap_r.append(i), lap_c.append(j), lap_d.append(-1.0)
    lap = sp.csr_matrix((lap_d + list(deg), (lap_r + list(range(n_ag)), lap_c + list(range(n_ag)))),
                        shape=(n_ag, n_ag))

    net = sc["network"]
    if net.get("frequency_dependent_reactance", False):
        raise SystemExit(f"{path}: the peer keeps reactances at the nominal frequency")
    islanded = net["mode"] == "islanded"
    si = net["units"] == "si"
    f0 = net.get("frequency", 60.0)
    w0 = 2 * np.pi * f0
    lines = []  # (from, to, r, x, b) p.u.
    slack, slack_v = -1, 1.0 + 0j
    if "case" in net:
        base_mva, bus, branch = read_matpower(os.path.join(here, net["case"]),
                                              net.get("case_units", "pu"))
        bus_ids = [str(int(b)) for b in bus[:, 0]]
        bindex = {b: k for k, b in enumerate(bus_ids)}
        s_base = base_mva * 1e6
        v_base = bus[:, 9] * 1e3
        for br in branch:
            lines.append((bindex[str(int(br[0]))], bindex[str(int(br[1]))], br[2], br[3], br[4]))
        case_loads = [(k, bus[k, 2], bus[k, 3], (0, 0, 1), (0, 0, 1)) for k in range(len(bus))
                      if bus[k, 2] or bus[k, 3]]
        case_shunts = [(k, bus[k, 4], -bus[k, 5]) for k in range(len(bus)) if bus[k, 4] or bus[k, 5]]
        if not islanded:
            slack = int(np.flatnonzero(bus[:, 1] == 3)[0])
            slack_v = bus[slack, 7] * np.exp(1j * np.deg2rad(bus[slack, 8]))
    else:
        bus_ids = [b["id"] for b in sc["bus"]]
        bindex = {b: k for k, b in enumerate(bus_ids)}
        s_base = net["base_power"]
        v_base = np.full(len(bus_ids), float(net["base_voltage"]))
        zb0 = v_base[0] ** 2 / s_base if si else 1.0
        for l in sc.get("line", []):
            lines.append((bindex[l["from"]], bindex[l["to"]], l["r"] / zb0, l["x"] / zb0,
                          l.get("b", 0.0) * zb0))
        case_loads, case_shunts = [], []
        if not islanded:
            slack = bindex[net["pcc"]] if "pcc" in net else 0
    nb = len(bus_ids)
    zbase = v_base**2 / s_base if si else np.ones(nb)
    sb = s_base if si else 1.0
    load_a = np.zeros(nb, complex)
    load_b = np.zeros(nb, complex)
    load_c = np.zeros(nb, complex)

    def add_zip(k, p, q, zp, zq):
        load_a[k] += p * zp[0] - 1j * q * zq[0]
        load_b[k] += p * zp[1] - 1j * q * zq[1]
        load_c[k] += p * zp[2] - 1j * q * zq[2]

    for k, p, q, zp, zq in case_loads:
        add_zip(k, p, q, zp, zq)
    for k, p, q in case_shunts:  # G + jB as a constant-impedance load p = G, q = -B
        add_zip(k, p, q, (1, 0, 0), (1, 0, 0))
    for ld in sc.get("load", []):
        k = bindex[ld["bus"]]
        if ld["model"] == "impedance":
            z = complex(ld["r"], ld["x"]) / zbase[k]
            s = 1.0 / np.conj(z)
            add_zip(k, s.real, s.imag, (1, 0, 0), (1, 0, 0))
        else:
            zp = tuple(ld.get("zip_p", (0, 0, 1))) if ld["model"] == "zip" else (0, 0, 1)
            zq = tuple(ld.get("zip_q", zp)) if ld["model"] == "zip" else (0, 0, 1)
            add_zip(k, ld["p"] / sb, ld.get("q", 0.0) / sb, zp, zq)

    invs = {v["agent"]: v for v in sc["inverter"]}
    inv = [invs[a] for a in ids]  # agent order
    inv_bus = np.array([bindex[v["bus"]] for v in inv])
    inv_y = np.array([1.0 / (complex(v["r"], v["x"]) / zbase[b]) for v, b in zip(inv, inv_bus)])
    m = np.array([v["droop_p"] for v in inv], float)
    nq = np.array([v["droop_q"] for v in inv], float)
    vb = v_base[inv_bus] if si else np.ones(n_ag)
    if si:
        m = m * s_base / w0
        nq = nq * s_base / vb
    v_set = np.array([v.get("v_set", vb[k]) for k, v in enumerate(inv)]) / vb
    q_set = np.array([v.get("q_set", 0.0) for v in inv]) / sb
    p_set = np.array([v.get("p_set", 0.0) for v in inv]) / sb

    rows, cols, data = [], [], []
    for f, t, r, x, b in lines:
        ys = 1.0 / complex(r, x)
        rows += [f, t, f, t]
        cols += [f, t, t, f]
        data += [ys + 0.5j * b, ys + 0.5j * b, -ys, -ys]
    for b, yy in zip(inv_bus, inv_y):
        rows.append(b), cols.append(b), data.append(yy)
    y = sp.csr_matrix((data, (rows, cols)), shape=(nb, nb), dtype=complex)

    scen = sc.get("scenario", {})
    solver = sc.get("solver", {})
    events = []
    for e in sc.get("event", []):
        a = index[e["agent"]] if "agent" in e else -1
        events.append((e["time"], e["kind"], a, e.get("dP", 0.0), e.get("dQ", 0.0), e.get("value", 0.0)))
    events.sort(key=lambda e: e[0])
    return Model(
        ids=ids, leader=leader, kappa=kappa, kq=kq, kp=kp, soc0=soc0, links=links,
        av=averaging(n_ag, links, kappa), aq=averaging(n_ag, links, 1.0 / kq),
        ap=averaging(n_ag, links, 1.0 / kp), lap=lap, gains=gains,
        secondary=ctl.get("secondary", True), islanded=islanded, f0=f0, s_base=s_base,
        bus_ids=bus_ids, y=y, slack=slack, slack_v=slack_v, load_a=load_a, load_b=load_b,
        load_c=load_c, inv_bus=inv_bus, inv_y=inv_y, m=m, n=nq, v_set=v_set, q_set=q_set,
        p_set=p_set, wc=np.array([v.get("filter_cutoff", 0.0) for v in inv], float),
        cap_kwh=np.array([v.get("capacity_kwh", 0.0) for v in inv], float),
        eta=np.array([v.get("efficiency", 1.0) for v in inv], float),
        limits=net.get("setpoint_limits", True), v_min=net.get("v_min", 0.8),
        v_max=net.get("v_max", 1.2),
        p_max=np.array([v.get("rating_va", 0.0) / s_base
                        if v.get("rating_va", 0.0) > 0 and net.get("setpoint_limits", True)
                        else np.inf for v in inv], float),
        duration=scen.get("duration", 10.0), output_interval=scen.get("output_interval", 0.01),
        events=events, rtol=solver.get("rtol", 1e-6), atol=solver.get("atol", 1e-9))


class NetworkSolver:
    """Kirchhoff's current law at every non-slack bus for given EMFs E (complex, per inverter):
        0 = (Y V)_k - sum_{i at k} y_i E_i + I_load,k(V_k),
    solved by Newton's method in real coordinates (e, f) with scipy's sparse LU (SuperLU),
    warm-started from the previous solution."""

    def __init__(self, model: Model):
        self.mo = model
        nb = model.y.shape[0]
        self.unknown = np.array([k for k in range(nb) if k != model.slack])
        self.nu = len(self.unknown)
        yu = model.y[self.unknown][:, self.unknown].tocsr()
        self.yu = yu
        self.ys = (model.y[self.unknown][:, [model.slack]].toarray().ravel()
                   if model.slack >= 0 else np.zeros(self.nu, complex))
        g, b = yu.real, yu.imag
        self.jac_lin = sp.bmat([[g, -b], [b, g]], format="csr")
        # Inverter injections into the unknown buses: sum_{i at k} y_i E_i.
        pos = {int(k): u for u, k in enumerate(self.unknown)}
        ni = len(model.inv_bus)
        rows = [pos.get(int(b), -1) for b in model.inv_bus]
        keep = [i for i in range(ni) if rows[i] >= 0]
        self.inj = sp.csr_matrix(([model.inv_y[i] for i in keep], ([rows[i] for i in keep], keep)),
                                 shape=(self.nu, ni), dtype=complex)
        self.a = model.load_a[self.unknown].copy()
        self.b = model.load_b[self.unknown].copy()
        self.c = model.load_c[self.unknown].copy()
        self.linear = not (np.any(self.b) or np.any(self.c))
        if self.linear:
            self.lu = sp.linalg.splu((yu + sp.diags(self.a)).tocsc())
        self.v = np.full(self.nu, model.slack_v if model.slack >= 0 else 1.0 + 0j, complex)
        self.newton_iterations = 0
        self.failures = 0

    def add_power_load(self, bus, dp, dq):
        u = int(np.flatnonzero(self.unknown == bus)[0])
        self.c[u] += dp - 1j * dq
        self.linear = False

    def residual(self, v, e_emf):
        vm = np.abs(v)
        return (self.yu @ v + self.ys * self.mo.slack_v - self.inj @ e_emf + self.a * v
                + self.b * v / vm + self.c * v / vm**2)

    def solve(self, e_emf, tol=1e-10, max_iter=40):
        """Newton until the update is below tol (p.u.; quadratic convergence leaves an error of
        order tol^2 after it): a residual test would stall at the
        round-off of large admittances."""
        rhs = self.inj @ e_emf - self.ys * self.mo.slack_v
        if self.linear:
            self.v = self.lu.solve(rhs)
            return self.v
        v = self.v.copy()
        for start in (v, np.ones(self.nu, complex)):
            out = self._newton(start, e_emf, tol, max_iter)
            if out is not None:
                self.v = out
                return out
        # No solution from the warm or the flat start (a trial state of the integrator beyond
        # voltage collapse): NaN makes solve_ivp's BDF reject the step and shrink it.
        self.failures += 1
        return np.full(self.nu, np.nan, complex)

    def jacobian(self, v):
        """d KCL / d(e, f) in real form [[dRe/de, dRe/df], [dIm/de, dIm/df]] at V."""
        vm = np.abs(v)
        e, ff = v.real, v.imag
        # d/de and d/df of a V + b V/|V| + c V/|V|^2 (complex), per bus.
        dde = self.a + self.b * (1 / vm - v * e / vm**3) + self.c * (1 / vm**2 - 2 * v * e / vm**4)
        ddf = (1j * self.a + self.b * (1j / vm - v * ff / vm**3)
               + self.c * (1j / vm**2 - 2 * v * ff / vm**4))
        return (self.jac_lin + sp.bmat([[sp.diags(dde.real), sp.diags(ddf.real)],
                                        [sp.diags(dde.imag), sp.diags(ddf.imag)]])).tocsc()

    def sensitivity(self, de):
        """dV (complex, unknown buses) for EMF changes dE (complex, n_inv x k): the KCL
        linearised at the last solution, J dV = inj dE."""
        rhs = self.inj @ de
        nu = self.nu
        if self.linear:
            return self.lu.solve(rhs)
        lu = sp.linalg.splu(self.jacobian(self.v))
        x = lu.solve(np.vstack([rhs.real, rhs.imag]))
        return x[:nu] + 1j * x[nu:]

    def _newton(self, v, e_emf, tol, max_iter):
        nu = self.nu
        for _ in range(max_iter):
            f = self.residual(v, e_emf)
            dx = sp.linalg.splu(self.jacobian(v)).solve(-np.concatenate([f.real, f.imag]))
            v = v + dx[:nu] + 1j * dx[nu:]
            self.newton_iterations += 1
            if not np.all(np.isfinite(dx)):
                return None
            if np.max(np.abs(dx)) < tol:
                return v
        return None

    def bus_voltages(self):
        nb = self.mo.y.shape[0]
        out = np.empty(nb, complex)
        out[self.unknown] = self.v
        if self.mo.slack >= 0:
            out[self.mo.slack] = self.mo.slack_v
        return out
