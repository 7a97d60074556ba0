"""The paper case over `perron launch` (4 agent processes + designer, lock-step, CurveZMQ on
127.0.0.1) reaches `perron simulate`'s equilibrium, and a privacy audit of every datagram the
agents sent finds none of the capacities, droops or kappas in any encoding.

Lock-step runs the forward-Euler sampled system x_{k+1} = x_k + h f(x_k) (agent_process.hpp),
which keeps the consensus invariants exactly; its states at t = 80 s differ from the continuous
ones only by the O(h) error of the transients that have decayed by then, so the tolerance is
far below the settling tolerance (1e-3). With --modbus the agents drive `perron plant`'s SunSpec
Modbus devices in lock-step instead of their local plants: the registers' fixed-point resolution
(modbus_device.hpp) then bounds the agreement (TOLERANCE_MODBUS), and the audit is skipped (the
datagrams are the same kind). Without --modbus, the lock-step timeseries also equals, at every
sample, that of `perron simulate` on the same scenario with [communication] period = 0.01 over
ideal links (the agent-level simulator of issue 8): the two run one sampled-data system. Usage: runtime_launch_test.py PERRON [--modbus]"""
import json
import pathlib
import struct
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from runtime_support import PAPER, free_base_port, run, write_fleet  # noqa: E402

PERRON = sys.argv[1]
MODBUS = "--modbus" in sys.argv[2:]
TOLERANCE = 2e-4 if MODBUS else 1e-6


def sampled_oracle(h, steps):
    """The forward-Euler sampled system of the paper case, written here from docs/theory.md and
    control_law.hpp independently of the C++ code: x_{k+1} = x_k + h r(x_k) for the set points,
    E integrated exactly over the ramp of P, load events picked up at the first sample at or
    after their time. Returns {t: [V.., Q.., Vn.., E.., P..]} on every sample."""
    import numpy as np
    import tomllib
    sc = tomllib.loads(PAPER)
    ag = sc["agent"]
    ids = [a["id"] for a in ag]
    n = len(ag)
    kappa = np.array([a["kappa"] for a in ag])
    kq = np.array([a["droop_q"] for a in ag])
    kp = np.array([a["inv_capacity"] for a in ag])
    b = np.array([1.0 if a.get("leader") else 0.0 for a in ag])
    c = sc["control"]
    vr = sc["grid"]["reference_voltage"]
    ins = [[ids.index(l["from"]) for l in sc["link"] if l["to"] == ids[i]] for i in range(n)]

    def weights(v):
        w = np.zeros((n, n))
        for i in range(n):
            s = sum(v[j] ** 2 for j in ins[i])
            for j in ins[i]:
                w[i, j] = v[i] * v[j] / s  # w_ij / l of the minimum-norm design
        return w

    wv, wq, wp = weights(kappa), weights(1 / kq), weights(1 / kp)
    q = np.array([a["q0"] for a in ag])
    p = np.array([a["p0"] for a in ag])
    e = np.array([a["soc0"] for a in ag])
    vn = np.array([a["v0"] for a in ag]) + kq * q
    events = sorted(sc.get("event", []), key=lambda ev: ev["time"])
    out = {}
    for k in range(steps + 1):
        t = round(k * h, 9)
        for ev in [ev for ev in events if ev["time"] <= t + 1e-9 * h]:
            i = ids.index(ev["agent"])
            q[i] += ev["dQ"]
            p[i] += ev["dP"]
            events.remove(ev)
        v = vn - kq * q
        ed = (c["soc_reference"] - e) / kp
        out[t] = np.concatenate([v, q, vn, e, p])
        uq = c["k_reactive"] * (wq @ q - q)
        uv = c["k_voltage"] * (wv @ v - v + b * (kappa * vr - v))
        rp = c["k_power"] * (wp @ p - p) + c["k_energy"] * (wp @ ed - ed)
        e = e - kp / c["time_scale"] * (h * p + 0.5 * h * h * rp)
        vn, q, p = vn + h * (uv + kq * uq), q + h * uq, p + h * rp
    return out


def read_capture(path):
    data = pathlib.Path(path).read_bytes()
    out, at = [], 0
    while at + 4 <= len(data):
        (size,) = struct.unpack_from("<I", data, at)
        out.append(data[at + 4: at + 4 + size])
        at += 4 + size
    assert at == len(data), f"{path}: truncated capture"
    return out


def encodings(x):
    """Decimal text under which the value x could appear anywhere in a datagram (forms of >= 4
    characters; shorter ones occur by chance in binary data)."""
    forms = set()
    for text in {repr(x), f"{x:.17g}", f"{x:.6g}", f"{x:.6f}", f"{x:.3f}", f"{x:.4e}"}:
        if len(text) >= 4:
            forms.add(text.encode())
    return forms


def binary_words(x):
    """binary64 and binary32 of x, both byte orders. Searched at every 4-byte aligned offset,
    where every field of the three layouts starts (wire.hpp, codec.hpp): a search at every
    offset finds exact binary fractions by chance, straddling a counter's zero bytes and a
    clock's low bytes (1.25 is 00 00 00 00 00 00 f4 3f)."""
    return {struct.pack("<d", x), struct.pack(">d", x), struct.pack("<f", x), struct.pack(">f", x)}


def main():
    with tempfile.TemporaryDirectory(prefix="perron-launch-") as d:
        d = pathlib.Path(d)
        extra = {"device": "modbus", "modbus_port_base": free_base_port(4, seed=7)} if MODBUS else {}
        fleet = write_fleet(d, PAPER, period=0.01, lock_step=True, base_port=free_base_port(5),
                            keys="keys", duration=80.0, **extra)
        r = run([PERRON, "keys", "--fleet", fleet], timeout=30)
        assert r.returncode == 0, r.stderr
        assert oct((d / "keys" / "B1.secret").stat().st_mode & 0o777) == "0o600"
        # Bad input: one line naming the file and line, exit 2; nothing is started.
        bad = d / "bad.toml"
        bad.write_text(fleet.read_text() + "peroid = 0.01\n")
        r = run([PERRON, "launch", bad, "--out", d / "bad"], timeout=30)
        line = len(fleet.read_text().splitlines()) + 1
        assert r.returncode == 2 and r.stderr.startswith(f"perron: error: {bad}:{line}: "), r.stderr
        assert "unknown key 'peroid'" in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr
        # `perron plant` reads the fleet with the same reader: the same one-line error.
        r = run([PERRON, "plant", bad, "--log", d / "bad-plant.csv"], timeout=30)
        assert r.returncode == 2 and r.stderr.startswith(f"perron: error: {bad}:{line}: "), r.stderr
        assert "unknown key 'peroid'" in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr
        assert not (d / "bad-plant.csv").exists()
        r = run([PERRON, "agent", "--fleet", fleet, "--id", "B9"], timeout=30)
        assert r.returncode == 2 and "unknown agent 'B9'" in r.stderr, r.stderr
        r = run([PERRON, "launch", fleet, "--out", d / "out", "--timeout", "120", "--capture"],
                timeout=180)
        assert r.returncode == 0, r.stderr
        (d / "scenario.toml").write_text(PAPER)
        r = run([PERRON, "simulate", d / "scenario.toml", "--out", d / "sim", "--no-plots",
                 "--quiet"], timeout=60)
        assert r.returncode == 0, r.stderr
        got = json.loads((d / "out" / "summary.json").read_text())
        want = json.loads((d / "sim" / "summary.json").read_text())
        assert got["run"]["completed"], got["run"]
        for key in ["voltage", "reactive_power", "soc", "active_power"]:
            diff = max(abs(a - b) for a, b in zip(got[key]["final"], want[key]["final"]))
            print(f"{key}: max |launch - simulate| = {diff:.3g}")
            assert diff < TOLERANCE, (key, got[key]["final"], want[key]["final"])
        if not MODBUS:
            # Trajectories: the whole run equals the independently written sampled system.
            oracle = sampled_oracle(0.01, 8000)
            worst = 0.0
            lines = (d / "out" / "timeseries.csv").read_text().splitlines()[1:]
            for line in lines:
                row = [float(x) for x in line.split(",")]
                worst = max(worst, max(abs(a - b) for a, b in zip(row[1:], oracle[round(row[0], 9)])))
            print(f"trajectories: max |launch - sampled oracle| = {worst:.3g} over {len(lines)} rows")
            assert len(lines) == 4001 and worst < 1e-9, worst
            # The same sampled-data system in `perron simulate`'s agent-level simulator (issue 8)
            # at the same period over ideal links: at t_k every agent samples y_k and publishes,
            # every agent then computes r_k from its in-neighbours' step-k messages and holds it
            # over [t_k, t_k+1) (set points ramp, E integrated over the ramp), docs/theory.md 9.1.
            (d / "agents.toml").write_text(
                PAPER + "\n[communication]\nperiod = 0.01\ndelay = 0.0\nloss = 0.0\n")
            r = run([PERRON, "simulate", d / "agents.toml", "--out", d / "agents", "--no-plots",
                     "--quiet"], timeout=60)
            assert r.returncode == 0, r.stderr
            agents = (d / "agents" / "timeseries.csv").read_text().splitlines()
            assert agents[0] == (d / "out" / "timeseries.csv").read_text().splitlines()[0]
            sim_rows = {round(float(x.split(",")[0]), 9): [float(v) for v in x.split(",")[1:]]
                        for x in agents[1:]}
            common, worst = 0, 0.0
            for line in lines:
                row = [float(x) for x in line.split(",")]
                other = sim_rows.get(round(row[0], 9))
                if other is None:
                    continue
                common += 1
                worst = max(worst, max(abs(a - b) for a, b in zip(row[1:], other)))
            print(f"trajectories: max |launch - simulate [communication]| = {worst:.3g} "
                  f"over {common} common samples")
            assert common == 4001 and worst < 1e-9, (common, worst)
        header = (d / "out" / "timeseries.csv").read_text().splitlines()[0]
        assert header == (d / "sim" / "timeseries.csv").read_text().splitlines()[0]
        for agent, stats in got["runtime"].items():
            assert stats["messages_rejected"] == 0, (agent, stats)
            assert stats["lock_step_timeouts"] == 0, (agent, stats)
            assert stats["periods"] == 8001, (agent, stats)
            for k in ["latency_p50", "latency_p99", "missed_periods"]:
                assert k in stats

        if MODBUS:
            return
        # Privacy audit: what each agent handed to the transport (the plaintext inside CurveZMQ).
        secrets = {}
        for block in PAPER.split("[[agent]]")[1:]:
            for line in block.splitlines():
                k, _, v = line.partition("=")
                if k.strip() in ("kappa", "droop_q", "inv_capacity"):
                    x = float(v.split("#")[0])
                    for name, y in ((k.strip(), x), (k.strip() + " inverse", 1 / x)):
                        secrets[(name, y)] = (encodings(y), binary_words(y))
        total = 0
        for cap in sorted((d / "out" / "logs").glob("capture-*.bin")):
            datagrams = read_capture(cap)
            assert datagrams, cap
            total += sum(len(g) for g in datagrams)
            # Datagram by datagram: a receiver sees each one alone (no false hits across the
            # boundary of two datagrams).
            for g in datagrams:
                words = {g[a:a + w] for w in (4, 8) for a in range(0, len(g) - w + 1, 4)}
                for (name, x), (forms, binary) in secrets.items():
                    for f in forms:
                        assert f not in g, f"{cap.name}: {name} = {x} found as {f!r} in {g.hex()}"
                    assert not (binary & words), f"{cap.name}: {name} = {x} in {g.hex()}"
        assert total > 4 * 8000 * 56, total
        print(f"privacy audit: {total} bytes sent by 4 agents, none of {len(secrets)} values found")


if __name__ == "__main__":
    main()
