#!/usr/bin/env bash
# What a stalled live viewer does to a real-time run, in numbers: N pairs of 6 s `controller run`
# over UDP against the emulator, one with no viewer and one served live (`--live`) to a viewer
# that subscribes to every channel, stops reading after 200 messages and drops the connection
# 2 s later (scripts/foxglove_client.js), interleaved; prints each run and the totals: runs
# completed, overruns, bursts the attribution calls ours, early stops (all the host's, or the
# script fails). A benchmark (the host's hour decides the figures), not a test.
#   scripts/live-bench.sh [--pairs N]
set -euo pipefail
cd "$(dirname "$0")/.."
pairs=5
while [ $# -gt 0 ]; do
  case "$1" in
    --pairs) pairs=$2; shift 2 ;;
    *) echo "live-bench.sh: unknown argument $1 (use --pairs N)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
[ -d scripts/node/node_modules/@foxglove/ws-protocol ] || npm ci --prefix scripts/node --no-audit --no-fund --ignore-scripts > /dev/null
export NODE_PATH="$(pwd)/scripts/node/node_modules"
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bus=$(private_udp_bus 47)
addr=127.0.0.1:$((${bus##*:} + 1))
telemetry=hexapod/live-bench-$$
for i in $(seq 1 "$pairs"); do
  for mode in alone stalled; do
    # Watchdogs that ride out the host's stalls (50 periods): whole runs to count over.
    "$bin"/plant-emulator --bus "$bus" --telemetry "$telemetry" --watchdog-periods 50 --ready-file "$out/ready" 2> /dev/null &
    emulator=$!
    wait_for_line "$out/ready" . 10
    live=()
    if [ "$mode" = stalled ]; then
      node scripts/foxglove_client.js "ws://$addr" --topics /controller,/platform,/can,/log,/plant --stall-after 200 --stall-for 2 > /dev/null 2>&1 &
      live=(--live "$addr" --live-wait 30)
    fi
    "$bin"/controller run --bus "$bus" --law ftsm --telemetry "$telemetry" --max-missed 50 --json "${live[@]}" > "$out/$mode-$i.json" 2> /dev/null || true
    wait "$emulator" || true
    wait || true
    rm -f "$out/ready"
  done
done
python3 - "$out" "$pairs" <<'PY'
import json, sys
out, pairs = sys.argv[1], int(sys.argv[2])
totals = {}
for mode in ("alone", "stalled"):
    t = totals[mode] = {"runs": 0, "completed": 0, "cycles": 0, "overruns": 0, "ours": 0, "early": 0}
    for i in range(1, pairs + 1):
        s = json.load(open(f"{out}/{mode}-{i}.json"))
        bursts = s["overrun_bursts"] or []
        ours = sum(1 for b in bursts if b["cause"] == "ours")
        if not s["completed"] and not str(s["stop_attribution"]).startswith("host"):
            sys.exit(f"live-bench: {mode} run {i} ended early, attributed {s['stop_attribution']}")
        print(f"{mode:8} run {i}: {'completed' if s['completed'] else 'ended early (host)'} {s['cycles']} cycles, {s['overruns']} overruns, {ours} bursts ours")
        t["runs"] += 1; t["completed"] += s["completed"]; t["cycles"] += s["cycles"]; t["overruns"] += s["overruns"]; t["ours"] += ours; t["early"] += not s["completed"]
for mode, t in totals.items():
    print(f"{mode:8}: {t['completed']} of {t['runs']} completed ({t['early']} ended early by the host), {t['cycles']} cycles, {t['overruns']} overruns, {t['ours']} bursts ours ({t['ours'] / max(t['cycles'], 1) * 6000:.2f} per 6000 cycles)")
PY
