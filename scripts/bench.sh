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
cargo build --release --locked -q -p controller
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
echo "bench: cyclictest -m -p $priority -i $interval -l $cycles (histogram to 10 ms)"
cyclictest -m -p "$priority" -i "$interval" -l "$cycles" -q -h 10000 > "$out/cyclictest.txt"
echo "bench: controller loop-bench --cycles $cycles --interval-us $interval --priority $priority"
./target/release/controller loop-bench --cycles "$cycles" --interval-us "$interval" --priority "$priority" --json > "$out/loop.json"
python3 - "$out" <<'PY'
import json, sys
out = sys.argv[1]
counts, overflow = {}, 0
for line in open(f"{out}/cyclictest.txt"):
    if line.startswith("#"):
        if "Histogram Overflows" in line:
            overflow = int(line.split(":")[1].split()[0])
        continue
    parts = line.split()
    if len(parts) >= 2 and parts[0].isdigit():
        counts[int(parts[0])] = int(parts[1])
total = sum(counts.values()) + overflow
def pct(q):
    need, acc = q * total, 0
    for us in sorted(counts):
        acc += counts[us]
        if acc >= need:
            return float(us)
    return float("inf")
mx = max((us for us, c in counts.items() if c), default=0)
# Beyond the 10 ms histogram the exact maximum is unknown: shown as >10000.
ct = {"p50": pct(0.5), "p99": pct(0.99), "p999": pct(0.999), "max": float("nan") if overflow else float(mx)}
loop = json.load(open(f"{out}/loop.json"))["latency_us"]["wakeup"]
print(f"\nwake-up latency, µs ({total} cycles each)")
print(f"{'':22}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}")
print(f"{'cyclictest':22}" + "".join(f"{ct[k]:9.1f}" if ct[k] == ct[k] else f"{'>10000':>9}" for k in ("p50", "p99", "p999", "max")))
print(f"{'controller loop':22}" + "".join(f"{loop[k]:9.1f}" for k in ("p50", "p99", "p999", "max")))
print(f"{'ratio loop/cyclictest':22}" + "".join(f"{loop[k] / ct[k]:9.2f}" if ct[k] == ct[k] and ct[k] else f"{'-':>9}" for k in ("p50", "p99", "p999", "max")))
PY

# --- the HIL loop with cyclictest concurrently -------------------------------------------------
seconds=$(( cycles * interval / 1000000 ))
[ "$seconds" -ge 2 ] || seconds=2
probe_loops=$(( seconds * 1000000 / interval ))
over3ms() { awk '/^[0-9]/{for(i=2;i<=NF;i++) if ($1+0 > 3000) n+=$i} /Overflows/{split($0,a,":"); split(a[2],b," "); for(i in b) o+=b[i]} END{print n+o}' "$1"; }
echo
echo "bench: cyclictest alone, 2 threads, ${seconds} s"
cyclictest -m -p $((priority + 1)) -t 2 -a -i "$interval" -l "$probe_loops" -q -h 10000 > "$out/probe-alone.txt"
bus=udp:239.74.163.96:46003
./target/release/plant-emulator --bus $bus --watchdog-periods 100000 2> "$out/emulator.log" &
emu=$!
sleep 0.5
echo "bench: the same cyclictest beside a ${seconds} s real-time HIL run (controller run --bus $bus)"
cyclictest -m -p $((priority + 1)) -t 2 -a -i "$interval" -l "$probe_loops" -q -h 10000 > "$out/probe-beside.txt" &
ct=$!
./target/release/controller run --bus $bus --law ftsm --duration "$seconds" --rate $((1000000 / interval)) --priority "$priority" \
  --max-missed 100000 --no-telemetry --json > "$out/hil.json" 2> "$out/hil.log" || true
wait $ct
kill $emu 2>/dev/null || true
wait $emu 2>/dev/null || true
python3 - "$out" "$(over3ms "$out/probe-alone.txt")" "$(over3ms "$out/probe-beside.txt")" <<'PY'
import json, sys
out, alone, beside = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
def pcts(path):
    counts, overflow = {}, 0
    for line in open(path):
        if line.startswith("#"):
            if "Histogram Overflows" in line:
                overflow = sum(int(x) for x in line.split(":")[1].split())
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            counts[int(parts[0])] = sum(int(x) for x in parts[1:])
    total = sum(counts.values()) + overflow
    def pct(q):
        need, acc = q * total, 0
        for us in sorted(counts):
            acc += counts[us]
            if acc >= need:
                return float(us)
        return float("inf")
    return {"p50": pct(0.5), "p99": pct(0.99), "p999": pct(0.999)}
try:
    hil = json.load(open(f"{out}/hil.json"))
except Exception:
    print(open(f"{out}/hil.log").read()[-400:])
    sys.exit(1)
loop, probe = hil["latency_us"]["wakeup"], pcts(f"{out}/probe-beside.txt")
print(f"\ncyclictest wake-ups over 3 ms: alone {alone}, beside the HIL loop {beside}")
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
