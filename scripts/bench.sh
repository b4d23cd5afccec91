#!/usr/bin/env bash
# What the OS can do, next to what the controller's loop gets: Debian's cyclictest and the
# controller's timing loop, one after the other in one run, with the same SCHED_FIFO priority,
# interval and cycle count. Prints both percentile rows (µs) and their ratios. Then the HIL loop
# itself (controller and emulator over the udp bus, real time) with cyclictest running
# concurrently (2 threads, one per CPU, one priority above the loop): its stalls over 3 ms beside
# the loop against alone, and the loop's wake-up against the concurrent probe's.
#   scripts/bench.sh [--cycles 20000] [--priority 80] [--interval-us 1000]
set -euo pipefail
cd "$(dirname "$0")/.."
cycles=20000
priority=80
interval=1000
while [ $# -gt 0 ]; do
  case "$1" in
    --cycles) cycles=$2; shift 2 ;;
    --priority) priority=$2; shift 2 ;;
    --interval-us) interval=$2; shift 2 ;;
    *) echo "bench.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
if ! command -v cyclictest >/dev/null 2>&1; then
  echo "bench: installing rt-tests (cyclictest)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null
fi
. scripts/bins.sh
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
echo "bench: cyclictest -m -p $priority -i $interval -l $cycles (histogram to 10 ms)"
cyclictest -m -p "$priority" -i "$interval" -l "$cycles" -q -h 10000 > "$out/cyclictest.txt"
echo "bench: controller loop-bench --cycles $cycles --interval-us $interval --priority $priority"
"$bin"/controller loop-bench --cycles "$cycles" --interval-us "$interval" --priority "$priority" --json > "$out/loop.json"
python3 - "$out" <<'PY'
import json, subprocess, sys
out = sys.argv[1]
ct = json.loads(subprocess.check_output(["python3", "scripts/cyclictest_hist.py", f"{out}/cyclictest.txt"]))
loop = json.load(open(f"{out}/loop.json"))["latency_us"]["wakeup"]
cell = lambda v: f"{v:9.1f}" if v is not None else f"{'>10000':>9}"
print(f"\nwake-up latency, µs ({ct['total']} cycles each)")
print(f"{'':22}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}")
print(f"{'cyclictest':22}" + "".join(cell(ct[k]) for k in ("p50", "p99", "p999", "max")))
print(f"{'controller loop':22}" + "".join(f"{loop[k]:9.1f}" for k in ("p50", "p99", "p999", "max")))
print(f"{'ratio loop/cyclictest':22}" + "".join(f"{loop[k] / ct[k]:9.2f}" if ct[k] else f"{'-':>9}" for k in ("p50", "p99", "p999", "max")))
PY

# --- the HIL loop with cyclictest concurrently -------------------------------------------------
seconds=$(( cycles * interval / 1000000 ))
[ "$seconds" -ge 2 ] || seconds=2
probe_loops=$(( seconds * 1000000 / interval ))
echo
echo "bench: cyclictest alone, 2 threads, ${seconds} s"
cyclictest -m -p $((priority + 1)) -t 2 -a -i "$interval" -l "$probe_loops" -q -h 10000 > "$out/probe-alone.txt"
bus=$(private_udp_bus 96)
"$bin"/plant-emulator --bus $bus --watchdog-periods 100000 2> "$out/emulator.log" &
emu=$!
sleep 0.5
echo "bench: the same cyclictest beside a ${seconds} s real-time HIL run (controller run --bus $bus)"
cyclictest -m -p $((priority + 1)) -t 2 -a -i "$interval" -l "$probe_loops" -q -h 10000 > "$out/probe-beside.txt" &
ct=$!
"$bin"/controller run --bus $bus --law ftsm --duration "$seconds" --rate $((1000000 / interval)) --priority "$priority" \
  --max-missed 100000 --no-telemetry --json > "$out/hil.json" 2> "$out/hil.log" || true
wait $ct
kill $emu 2>/dev/null || true
wait $emu 2>/dev/null || true
python3 - "$out" <<'PY'
import json, subprocess, sys
out = sys.argv[1]
hist = lambda name: json.loads(subprocess.check_output(["python3", "scripts/cyclictest_hist.py", f"{out}/{name}"]))
alone, probe = hist("probe-alone.txt"), hist("probe-beside.txt")
try:
    hil = json.load(open(f"{out}/hil.json"))
except Exception:
    print(open(f"{out}/hil.log").read()[-400:])
    sys.exit(1)
loop = hil["latency_us"]["wakeup"]
print(f"\ncyclictest wake-ups over 3 ms: alone {alone['over_3ms']}, beside the HIL loop {probe['over_3ms']}")
print(f"{'wake-up, µs':22}{'p50':>9}{'p99':>9}{'p99.9':>9}")
print(f"{'cyclictest beside':22}" + "".join(f"{probe[k]:9.1f}" for k in ("p50", "p99", "p999")))
print(f"{'HIL loop':22}" + "".join(f"{loop[k]:9.1f}" for k in ("p50", "p99", "p999")))
print(f"{'ratio loop/cyclictest':22}" + "".join(f"{loop[k] / probe[k]:9.2f}" if probe[k] else f"{'-':>9}" for k in ("p50", "p99", "p999")))
b = hil.get("overrun_bursts") or []
print(f"HIL run: {hil['overruns']} overruns ({hil.get('missed_periods', 0)} missed periods) in {len(b)} bursts, "
      f"{sum(1 for x in b if x['cause'] == 'host')} the host's, {sum(1 for x in b if x['cause'] == 'ours')} ours; "
      f"steal {hil.get('steal_percent') or 0:.1f} %; missed feedback {hil['missed_feedback']}; "
      f"{'completed' if hil['completed'] else 'ended early: ' + str(hil['stop_reason'])}")
PY
