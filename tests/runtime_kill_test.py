"""kill -9 of one agent mid-run (real time, CurveZMQ, 127.0.0.1): its out-neighbour sees it
missing within the staleness timeout, the designer declares it gone and re-designs, the three
left re-converge among themselves; restarted, it rejoins (new incarnation) and the fleet of four
re-converges; then the designer is killed and the agents run on their last rows to the end.
Every process is bounded (--duration, timeouts, kill at the end).

Paper case without its load events. B2 is killed: B1 -> B3 -> B4 -> B1 stays strongly connected,
so the re-designed rows of the three keep the Perron-vector property and they reach consensus
(V_i -> kappa_i Vr, KQ_i Q_i equal). Usage: runtime_kill_test.py PERRON"""
import csv
import json
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from runtime_support import PAPER, free_base_port, run, write_fleet  # noqa: E402

PERRON = str(pathlib.Path(sys.argv[1]).resolve())
PERIOD, STALE = 0.02, 0.5
KILL_AT, RESTART_AT, DESIGNER_GONE_AT, END = 5.0, 11.0, 15.0, 22.0
KAPPA = {"B1": 1.12, "B2": 1.05, "B3": 1.01, "B4": 1.1}
KQ = {"B1": 0.9, "B2": 0.45, "B3": 0.8, "B4": 0.66}


def rows(path):
    with open(path) as f:
        return [r for r in csv.DictReader(f) if r.get("revision")]


def spread(last):
    v_err = max(abs(float(r["V"]) - KAPPA[a]) for a, r in last.items())
    kq = [KQ[a] * float(r["Q"]) for a, r in last.items()]
    return v_err, max(kq) - min(kq)


def main():
    scenario = PAPER.split("[[event]]")[0]
    with tempfile.TemporaryDirectory(prefix="perron-kill-") as d:
        d = pathlib.Path(d)
        fleet = write_fleet(d, scenario, period=PERIOD, lock_step=False,
                            base_port=free_base_port(5, seed=11), keys="keys",
                            staleness_timeout=STALE, duration=END + 5)
        assert run([PERRON, "keys", "--fleet", fleet], timeout=30).returncode == 0
        procs = {}

        def start(name, extra):
            extra = [str(x) for x in extra]
            log = open(d / f"{name}.stderr", "a")
            procs[name] = subprocess.Popen([PERRON] + extra, stdout=log, stderr=log, cwd=d)

        start("designer", ["designer", "--fleet", fleet, "--log", d / "designer.jsonl",
                           "--duration", str(END + 10)])
        t0 = time.monotonic()
        for a in KAPPA:
            start(a, ["agent", "--fleet", fleet, "--id", a, "--log", d / f"{a}.csv",
                      "--duration", str(END)])
        try:
            time.sleep(KILL_AT)
            procs["B2"].send_signal(signal.SIGKILL)
            procs["B2"].wait(timeout=5)
            kill_time = time.monotonic() - t0
            time.sleep(RESTART_AT - KILL_AT)
            survivors = {a: rows(d / f"{a}.csv")[-1] for a in ("B1", "B3", "B4")}
            start("B2r", ["agent", "--fleet", fleet, "--id", "B2", "--log", d / "B2r.csv",
                          "--duration", str(END - RESTART_AT)])
            # Then the designer dies: the agents keep their last rows to the end.
            time.sleep(DESIGNER_GONE_AT - RESTART_AT)
            procs["designer"].send_signal(signal.SIGKILL)
            procs["designer"].wait(timeout=5)
            for a in ("B1", "B3", "B4", "B2r"):
                procs[a].wait(timeout=END + 20)
                assert procs[a].returncode == 0, (a, (d / f"{a}.stderr").read_text())
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.terminate()
                    try:
                        p.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        p.kill()

        # B3 (B2's out-neighbour) misses B2 within the staleness timeout (+ two periods).
        b3 = rows(d / "B3.csv")
        # Detection: B2's messages go stale in B3's mailbox (missing > 0) or the designer's
        # re-design drops B2 from B3's row (a newer revision), whichever comes first.
        # (From 1 s on: the first steps may run before every neighbour's first message is in.)
        settled = [r for r in b3 if float(r["time"]) >= 1.0]
        rev0 = int(settled[0]["revision"])
        assert int(settled[0]["missing"]) == 0
        first_missing = next(float(r["time"]) for r in settled
                             if int(r["missing"]) > 0 or int(r["revision"]) > rev0)
        first_row = float(b3[0]["time"])
        print(f"B2 killed at ~{kill_time:.2f} s; B3 first misses it at plant time {first_missing:.2f} s")
        # Plant time and the wall clock share t0 up to the agents' start-up delay (< 2 s).
        assert kill_time - 2.0 <= first_missing - first_row <= kill_time + STALE + 2 * PERIOD + 0.5

        events = [json.loads(l) for l in (d / "designer.jsonl").read_text().splitlines()]
        stale = [e for e in events if e["event"] == "stale" and e["agent"] == "B2"]
        joins = [e for e in events if e["event"] == "join" and e["agent"] == "B2"]
        assert stale, events
        assert len(joins) >= 2, events  # the first start and the restart
        assert stale[0]["present"] == ["B1", "B3", "B4"], stale[0]
        # After the re-design B3's row no longer names B2: nothing missing, a newer revision.
        later = [r for r in b3 if float(r["time"]) > first_missing + STALE + 1.0]
        assert later and int(later[0]["missing"]) == 0 and int(later[0]["revision"]) > rev0

        v_err, q_spread = spread(survivors)
        print(f"three agents before the restart: max |V - kappa| = {v_err:.2e}, KQ Q spread = {q_spread:.2e}")
        # 6 s after the kill the voltages are still settling (the voltage loop's decay rate).
        assert v_err < 1e-2 and q_spread < 1e-3
        # Every agent ran to its horizon on the rows it had when the designer died.
        for a in ("B1", "B3", "B4", "B2r"):
            log = rows(d / f"{a}.csv")
            tail = [r for r in log if float(r["time"]) >= float(log[-1]["time"]) - 4.0]
            assert len({r["revision"] for r in tail}) == 1 and int(tail[-1]["missing"]) == 0, a
        final = {a: rows(d / f"{a}.csv")[-1] for a in ("B1", "B3", "B4")}
        final["B2"] = rows(d / "B2r.csv")[-1]
        v_err, q_spread = spread(final)
        print(f"four agents after the rejoin: max |V - kappa| = {v_err:.2e}, KQ Q spread = {q_spread:.2e}")
        assert v_err < 1e-3 and q_spread < 1e-3
        for a in ("B1", "B3", "B4", "B2r"):
            st = json.loads((d / f"{a}.json").read_text())
            print(a, {k: st[k] for k in ("periods", "missed_periods", "latency_p99", "messages_rejected")})


if __name__ == "__main__":
    main()
