#!/bin/sh
# 32 agents at 100 Hz for 60 s of real time on this machine (designer + 32 agent processes over
# CurveZMQ on 127.0.0.1): missed periods and message latency per agent, from perron launch's
# summary.json. Usage: bench/runtime_bench.sh [PERRON] [DURATION_S]
set -eu
PERRON=${1:-build/perron}
DURATION=${2:-60}
DIR=$(mktemp -d /tmp/perron-runtime-bench.XXXXXX)
[ "${KEEP:-0}" = 1 ] && echo "keeping $DIR" >&2 || trap 'rm -rf "$DIR"' EXIT
"$PERRON" generate --family small-world --nodes 32 --degree 3 --seed 1 --out "$DIR" --scenario \
  --duration "$DURATION" >/dev/null
BASE=$(/usr/bin/python3 -c "import sys; sys.path.insert(0, '$(dirname "$0")/../tests'); from runtime_support import free_base_port; print(free_base_port(33))")
{ cat "$DIR/scenario.toml"; printf '\n[runtime]\nperiod = 0.01\nlock_step = false\nbase_port = %s\nkeys = "keys"\nduration = %s\n' "$BASE" "$DURATION"; } > "$DIR/fleet.toml"
"$PERRON" launch "$DIR/fleet.toml" --out "$DIR/out" --timeout $((DURATION + 60)) --quiet
/usr/bin/python3 - "$DIR/out/summary.json" <<'PY'
import json, sys
rt = json.load(open(sys.argv[1]))["runtime"]
periods = sum(s["periods"] for s in rt.values())
missed = sum(s["missed_periods"] for s in rt.values())
worst = max(s["missed_fraction"] for s in rt.values())
p99 = max(s["latency_p99"] for s in rt.values())
p50 = sorted(s["latency_p50"] for s in rt.values())[len(rt) // 2]
rej = sum(s["messages_rejected"] for s in rt.values())
print(f"{len(rt)} agents: {periods} periods, {missed} missed ({100*missed/(periods+missed):.3f} %, "
      f"worst agent {100*worst:.3f} %), latency p50 {1e3*p50:.3f} ms, worst p99 {1e3*p99:.3f} ms, "
      f"{rej} rejected")
PY
