#!/usr/bin/env bash
# Soak: the HIL loop for a long real-time run with the monitor recording every sample.
#   scripts/soak.sh [SECONDS=600] [--bus SPEC] [--max-missed N=100] [--out DIR]
# Prints the monitor's counts (every sample must arrive: lost 0) and writes both reports.
# The soak tests the telemetry path over a long real-time run, so by default it tolerates up to
# 100 consecutive missed feedback cycles (this shared VM stalls for several ms at times; with the
# production default of 3 such a stall ends the run in the safe state). Missed cycles are counted.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=600
bus=auto
out=out/soak
max_missed=100
while [ $# -gt 0 ]; do
  case "$1" in
    --bus) bus=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --max-missed) max_missed=$2; shift 2 ;;
    *) seconds=$1; shift ;;
  esac
done
bins_need_bridge=1 . scripts/bins.sh
mkdir -p "$out"
prefix="hexapod/soak-$$"
"$bin"/hil-bridge monitor --telemetry "$prefix" --duration $((seconds + 30)) \
  --record "$out/monitor.bin" --report "$out/monitor-report" > "$out/monitor.txt" 2> "$out/monitor-status.txt" &
monitor=$!
sleep 0.5
"$bin"/plant-emulator --bus "$bus" --telemetry "$prefix" 2> "$out/emulator.log" &
emulator=$!
sleep 0.3
status=0
"$bin"/controller run --bus "$bus" --duration "$seconds" --telemetry "$prefix" --json --max-missed "$max_missed" \
  --report "$out/controller-report" > "$out/controller.json" 2> "$out/controller.log" || status=$?
wait "$emulator" || true
wait "$monitor" || true
cat "$out/monitor.txt"
python3 - "$out" "$seconds" <<'PY'
import json, sys
out, seconds = sys.argv[1], int(sys.argv[2])
c = json.load(open(f"{out}/controller.json"))
m = json.load(open(f"{out}/monitor-report/monitor.json"))
latency = json.load(open(f"{out}/monitor-report/latency.json"))
print(f"controller: {c['cycles']} cycles, completed {c['completed']} ({c['stop_reason']}), overruns {c['overruns']}, missed feedback {c['missed_feedback']}")
print(f"monitor: {m['controller_samples']} controller samples, lost {m['controller_samples_lost']}; {m['plant_samples']} plant samples, lost {m['plant_samples_lost']}")
print(latency["verdict"])
ok = c["completed"] and m["controller_samples_lost"] == 0 and m["controller_samples"] == c["cycles"] == seconds * 1000
print("soak: every sample recorded" if ok else "soak: SAMPLES MISSING")
sys.exit(0 if ok else 1)
PY
exit $status
