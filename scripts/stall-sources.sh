#!/usr/bin/env bash
# Which part of the HIL loop's pattern makes the host take the VM away? cyclictest (2 threads,
# FIFO 90, 1 ms, 6 s) counts its cycles over 3 ms alone and beside each load; /proc/stat gives the
# steal. Loads: idle; the real-time HIL run over udp; the lockstep HIL run (the same traffic, no
# deadline); the traffic alone (udp_load: 13 frames per ms to 2 receivers); wake-ups alone (a
# 4 kHz timing loop on each CPU, no traffic); a busy loop on one CPU.
#   scripts/stall-sources.sh [rounds 1]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-1}
command -v cyclictest >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null; }
. scripts/bins.sh
cargo build --release --locked -q -p bridge --example udp_load
out=$(mktemp -d)
trap 'rm -rf "$out"; kill $(jobs -p) 2>/dev/null || true' EXIT
over3ms() { python3 scripts/cyclictest_hist.py "$1" | python3 -c 'import json,sys; print(json.load(sys.stdin)["over_3ms"])'; }
steal() { awk '/^cpu /{print $9, $2+$3+$4+$5+$6+$7+$8+$9}' /proc/stat; }
measure() {  # name, then the load command (run in the background, killed after cyclictest)
  local name=$1; shift
  local s0; s0=$(steal)
  if [ $# -gt 0 ]; then "$@" > "$out/load.log" 2>&1 & local load=$!; sleep 0.3; fi
  cyclictest -m -p 90 -t 2 -a -i 1000 -l 6000 -q -h 10000 > "$out/ct.txt"
  local s1; s1=$(steal)
  if [ $# -gt 0 ]; then kill "$load" 2>/dev/null || true; wait "$load" 2>/dev/null || true; fi
  pkill -f "$bin/plant-emulator --bus udp:239.74.163.99" 2>/dev/null || true
  python3 - "$name" "$(over3ms "$out/ct.txt")" "$s0" "$s1" <<'PY'
import sys
name, n, a, b = sys.argv[1], sys.argv[2], sys.argv[3].split(), sys.argv[4].split()
st = 100 * (int(b[0]) - int(a[0])) / max(1, int(b[1]) - int(a[1]))
print(f"{name:<44} cyclictest cycles over 3 ms: {n:>4}   steal {st:4.1f} %")
PY
}
hil() {  # lockstep or real time HIL run over its own udp group
  local bus; bus=$(private_udp_bus 99)
  "$bin"/plant-emulator --bus $bus --watchdog-periods 100000 "$@" 2>/dev/null &
  sleep 0.3
  "$bin"/controller run --bus $bus --law ftsm --max-missed 100000 --duration 7 --no-telemetry --no-probe "$@" >/dev/null 2>&1 || true
}
timers() { "$bin"/controller loop-bench --cycles 28000 --interval-us 250 --cpu 0 --priority 50 >/dev/null & "$bin"/controller loop-bench --cycles 28000 --interval-us 250 --cpu 1 --priority 50 >/dev/null; wait; }
busy() { timeout 7 taskset -c 1 sh -c 'while :; do :; done'; }
export bin; export -f hil timers busy private_udp_bus
for r in $(seq "$rounds"); do
  echo "== round $r"
  measure "idle"
  measure "HIL real time over udp" bash -c hil
  measure "HIL lockstep over udp (no deadline)" bash -c "hil --lockstep"
  measure "traffic alone: 13 frames/ms to 2 receivers" ./target/release/examples/udp_load 13 2 1000 7
  measure "traffic alone: 13 frames/ms to 1 receiver" ./target/release/examples/udp_load 13 1 1000 7
  measure "traffic alone: 1 frame/ms to 1 receiver" ./target/release/examples/udp_load 1 1 1000 7
  measure "wake-ups alone: 4 kHz timing loop per CPU" bash -c timers
  measure "busy loop on CPU 1" bash -c busy
done
