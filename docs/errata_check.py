#!/usr/bin/env python3
"""Independent numerical check of the errata listed in docs/theory.md.

Reproduces, with numpy/scipy only, each correction to Zhang, Liu, Chen,
"Distributed Multiconsensus Control of BESSs Based on Centrality of
Eigenvectors" (IEEE TCAS-II) on the 4-agent example graph:

  E0  Assumption 1 must mean strongly connected (weakly connected -> no
      positive Perron vector, the weight design has no positive solution)
  E1  sign of the pinning term in the voltage law
  E2  missing 1/rho in the SoC / active-power law
  E3  SoC reference: per-agent E_0i preserves SoC differences, common E_0 balances
  E4  second-order gain condition (Yu, Chen, Cao, Automatica 2010) and the
      gain-swapped form

Run:  /usr/bin/python3 docs/errata_check.py   (exit status 1 if a check fails)

This file does not use the perron library; it is an oracle written from the
equations in docs/theory.md.
"""

import sys

import numpy as np
from scipy.linalg import expm, null_space

# ---------------------------------------------------------------------------
# Example: links j -> i (agent i receives agent j's state), z_ij = 1.
LINKS = [(1, 2), (2, 3), (3, 4), (4, 1), (1, 3)]
N = 4
KAPPA = np.array([1.12, 1.05, 1.01, 1.10])
KQ = np.array([0.9, 0.45, 0.8, 0.66])
KP = KQ.copy()
TOL = 1e-9

failures = []


def check(cond, what):
    if not cond:
        failures.append(what)


def adjacency(links, n):
    z = np.zeros((n, n))
    for j, i in links:
        z[i - 1, j - 1] = 1.0
    return z


def spectral_radius(m):
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def design_weights(z, v, lam):
    """Closed form of Lemma 1: w_ij = lam v_i v_j / sum_{k in N_i} v_k^2."""
    w = np.zeros_like(z)
    for i in range(z.shape[0]):
        nbr = np.nonzero(z[i])[0]
        s = np.sum(v[nbr] ** 2)
        w[i, nbr] = lam * v[i] * v[nbr] / s
    return w


def design_weights_pinv(z, v, lam):
    """Paper's route: one unknown per link, M_hat w = lam v, w = pinv(M_hat) lam v."""
    links = [(i, j) for i in range(z.shape[0]) for j in range(z.shape[1]) if z[i, j]]
    m_hat = np.zeros((z.shape[0], len(links)))
    for col, (i, j) in enumerate(links):
        m_hat[i, col] = v[j]
    sol = np.linalg.pinv(m_hat) @ (lam * v)
    w = np.zeros_like(z)
    for col, (i, j) in enumerate(links):
        w[i, j] = sol[col]
    return w


def max_real(m):
    return float(np.max(np.linalg.eigvals(m).real))


def gain_bound(lap):
    """max_j Im(mu)^2 / (-Re(mu) |mu|^2) over the non-zero eigenvalues mu of -lap."""
    mu = np.linalg.eigvals(-lap)
    mu = mu[np.abs(mu) > 1e-9]
    return float(np.max(mu.imag ** 2 / (-mu.real * np.abs(mu) ** 2)))


def soc_matrix(lap, kp, ke, t_scale):
    """State x = (Ed, P): dEd/dt = P/T, dP/dt = -kP lap P - kE lap Ed."""
    n = lap.shape[0]
    return np.block([[np.zeros((n, n)), np.eye(n) / t_scale],
                     [-ke * lap, -kp * lap]])


def soc_closed_loop_max_real(lap, kp, ke, t_scale):
    """Largest real part of the closed-loop spectrum without the double zero
    eigenvalue of the consensus mode (drop the two eigenvalues of least modulus)."""
    s = np.linalg.eigvals(soc_matrix(lap, kp, ke, t_scale))
    s = s[np.argsort(np.abs(s))][2:]
    return float(np.max(s.real))


def random_strong_digraph(rng, n, p):
    while True:
        z = (rng.random((n, n)) < p).astype(float)
        np.fill_diagonal(z, 0.0)
        reach = np.linalg.matrix_power(np.eye(n) + z, n - 1)
        if np.all(reach > 0):
            return z


def row(label, value, note=""):
    if isinstance(value, float):
        value = f"{value:.4f}"
    print(f"  {label:<52} {value:>12}  {note}")


def main():
    z = adjacency(LINKS, N)
    rho = spectral_radius(z)
    eye = np.eye(N)

    print("perron errata check (4-agent example, links 1->2 2->3 3->4 4->1 1->3)")
    print("-" * 78)
    row("rho(Z)", rho)

    # Perron vector of Z; convention check against networkx (optional).
    evals, evecs = np.linalg.eig(z)
    k = int(np.argmax(evals.real))
    pv = np.abs(evecs[:, k].real)
    pv /= np.linalg.norm(pv)
    try:
        import networkx as nx
        g = nx.DiGraph([(j, i) for j, i in LINKS])
        c = nx.eigenvector_centrality_numpy(g)
        cv = np.array([c[i] for i in range(1, N + 1)])
        cv /= np.linalg.norm(cv)
        diff = float(np.max(np.abs(cv - pv)))
        row("|Perron vector(Z) - networkx centrality|", f"{diff:.1e}")
        check(diff < 1e-6, "Perron vector convention vs networkx")
    except ImportError:
        row("networkx convention check", "skipped")

    # Weight design: closed form == pinv solution, certificate.
    print("weight design (Lemma 1, lambda = rho)")
    for name, v in (("v = kappa", KAPPA), ("v = 1/KQ", 1 / KQ)):
        w = design_weights(z, v, rho)
        wp = design_weights_pinv(z, v, rho)
        dev = float(np.max(np.abs(w - wp)))
        res = float(np.max(np.abs(w @ v - rho * v) / (rho * v)))
        row(f"{name}: max|closed form - pinv|", f"{dev:.1e}")
        row(f"{name}: max rel residual |Wv - rho v|", f"{res:.1e}")
        row(f"{name}: min weight, Perron root of W",
            f"{w[z > 0].min():.4f}, {spectral_radius(w):.4f}")
        check(dev < TOL and res < TOL and w[z > 0].min() > 0
              and abs(spectral_radius(w) - rho) < 1e-9, f"weight design {name}")

    # E0: strong connectivity.
    print("E0  Assumption 1 = strongly connected")
    # weakly connected only: cycle 1->2->3->1 plus 4->1 (agent 4 receives nothing)
    zw = adjacency([(1, 2), (2, 3), (3, 1), (4, 1)], N)
    ev, evec = np.linalg.eig(zw)
    pw = np.abs(evec[:, int(np.argmax(ev.real))].real)
    nzero = int(np.sum(pw < 1e-12 * pw.max()))
    row("cycle 1-2-3 + 4->1: rho(Z), zero Perron entries",
        f"{spectral_radius(zw):.4f}, {nzero}/4", "(agent 4 receives nothing)")
    check(nzero > 0, "E0 reducible example")
    # ... but strong connectivity is not necessary: 1<->2, 3<->4, 2->3 (one root
    # component, every agent has an in-neighbour) still gives a valid design and
    # a simple zero eigenvalue of I - W/rho.
    zr = adjacency([(1, 2), (2, 1), (3, 4), (4, 3), (2, 3)], N)
    rr = float(np.max(np.linalg.eigvals(zr).real))
    vr_ = np.array([1.0, 2.0, 0.5, 1.5])
    wr = design_weights(zr, vr_, rr)
    lr = np.sort(np.abs(np.linalg.eigvals(eye - wr / rr)))
    row("1<->2, 3<->4, 2->3: design residual, 2nd |eig L|",
        f"{np.max(np.abs(wr @ vr_ - rr * vr_)):.0e}, {lr[1]:.4f}",
        "(sufficient, not necessary)")
    check(lr[1] > 1e-3, "E0 rooted reducible example")

    # E1: pinning sign (agent 1 pinned, b_11 = 1, kV = 1).
    print("E1  voltage pinning sign (agent 1 pinned, b11 = 1, kV = 1)")
    wv = design_weights(z, KAPPA, rho)
    b = np.diag([1.0, 0.0, 0.0, 0.0])
    paper = max_real(wv / rho - eye + b)
    fixed = max_real(wv / rho - eye - b)
    row("paper  +b(V - kappa Vr): max Re eig", paper, "unstable" if paper > 0 else "")
    row("fixed  +b(kappa Vr - V): max Re eig", fixed, "Hurwitz" if fixed < 0 else "")
    vr = 1.0
    vstar = np.linalg.solve(eye + b - wv / rho, b @ (KAPPA * vr))
    err = float(np.max(np.abs(vstar - KAPPA * vr)))
    row("fixed: max|V* - kappa Vr|", f"{err:.1e}")
    check(paper > 0 and fixed < 0 and err < TOL, "E1 pinning sign")

    # E2: missing 1/rho in the SoC law (weights for v = 1/KP).
    print("E2  missing 1/rho (weights for v = 1/KP)")
    wp = design_weights(z, 1 / KP, rho)
    no_rho = max_real(wp - eye)
    with_rho = max_real(wp / rho - eye)
    row("paper  W - I: max Re eig (= rho - 1)", no_rho, "unstable")
    row("fixed  W/rho - I: max Re eig", with_rho, "simple zero (consensus)")
    check(abs(no_rho - (rho - 1)) < 1e-9 and abs(with_rho) < 1e-9, "E2 missing 1/rho")

    # E3: SoC reference.
    lap = eye - wp / rho
    kp, ke, t_scale = 1.0, 1.0, 1.0
    print(f"E3  SoC reference (kP = {kp:g}, kE = {ke:g}, T = {t_scale:g} s, t = 200 s, expm)")
    e_init = np.array([0.9, 0.6, 0.75, 0.5])
    # left Perron vector u of W; choose P(0) with u^T P(0) = 0 so the common
    # power tends to zero and E stays bounded (the homogeneous linear model).
    u = null_space(lap.T)[:, 0]
    u = u / u.sum()
    p0 = np.array([0.2, -0.1, 0.1, -0.2])
    v1 = 1 / KP
    p0 = p0 - (u @ p0) / (u @ v1) * v1
    phi = expm(soc_matrix(lap, kp, ke, t_scale) * 200.0)
    row("initial SoC spread max(E) - min(E)", float(np.ptp(e_init)))
    spreads = {}
    for name, e0 in (("paper  E_0i = E_i(0)", e_init), ("fixed  common E_0 = 1", np.ones(N))):
        ed0 = (e0 - e_init) / KP
        x = phi @ np.concatenate([ed0, p0])
        e_end = e0 - KP * x[:N]
        spreads[name] = float(np.ptp(e_end))
        diffs = float(np.max(np.abs((e_end - e_end[0]) - (e_init - e_init[0]))))
        row(f"{name}: final spread", f"{spreads[name]:.1e}",
            f"max|dE(t)-dE(0)| = {diffs:.1e}")
    check(abs(spreads["paper  E_0i = E_i(0)"] - np.ptp(e_init)) < 1e-6
          and spreads["fixed  common E_0 = 1"] < 1e-6, "E3 SoC reference")

    # E4: second-order gain condition.
    bound = gain_bound(lap)
    print(f"E4  gain condition kP^2 T / kE > {bound:.4f} (T = 1 s)")
    mu = np.linalg.eigvals(-lap)
    mu = sorted(mu[np.abs(mu) > 1e-9], key=lambda c: (c.real, c.imag))
    row("non-zero mu of -(I - W/rho)",
        ", ".join(f"{c.real:.4f}{c.imag:+.4f}i" for c in mu))
    row("bound max Im(mu)^2 / (-Re(mu)|mu|^2)", bound)
    for kp, ke in ((1.0, 1.0), (1.0, 5.0)):
        s = soc_closed_loop_max_real(lap, kp, ke, 1.0)
        yu = kp * kp / ke > bound
        swapped = ke * ke / kp > bound
        actual = s < 0
        row(f"(kP, kE) = ({kp:g}, {ke:g}): closed-loop max Re eig", s,
            f"{'converges' if actual else 'diverges'}; "
            f"Yu: {'conv' if yu else 'div'}; swapped: {'conv' if swapped else 'div'}")
        check(yu == actual, f"E4 Yu verdict ({kp}, {ke})")
    check(soc_closed_loop_max_real(lap, 1.0, 5.0, 1.0) > 0
          and 25.0 / 1.0 > bound, "E4 swapped form gives a wrong verdict at (1,5)")

    # Random digraphs: the condition against closed-loop eigenvalues.
    rng = np.random.default_rng(20240601)
    trials, mism, swapped_wrong, skipped = 300, 0, 0, 0
    for _ in range(trials):
        n = int(rng.integers(3, 9))
        zr = random_strong_digraph(rng, n, 0.35)
        v = rng.uniform(0.5, 2.0, n)
        rr = spectral_radius(zr)
        lr = np.eye(n) - design_weights(zr, v, rr) / rr
        bd = gain_bound(lr)
        kp, ke = rng.uniform(0.1, 2.0), rng.uniform(0.1, 5.0)
        margin = kp * kp / ke - bd
        if abs(margin) < 1e-6:
            skipped += 1
            continue
        actual = soc_closed_loop_max_real(lr, kp, ke, 1.0) < 0
        mism += (margin > 0) != actual
        swapped_wrong += (ke * ke / kp > bd) != actual
    row(f"random strong digraphs ({trials}, n = 3..8): Yu mismatches", f"{mism}",
        f"(swapped form wrong: {swapped_wrong}, near-boundary skipped: {skipped})")
    check(mism == 0, "E4 random digraphs")

    print("-" * 78)
    if failures:
        print("FAILED: " + "; ".join(failures))
        return 1
    print("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
