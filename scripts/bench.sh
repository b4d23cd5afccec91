#!/usr/bin/env bash
# What the OS can do, next to what the controller's loop gets: Debian's cyclictest and the
# controller's timing loop, one after the other in one run, with the same SCHED_FIFO priority,
# interval and cycle count. Prints both percentile rows (µs) and their ratios.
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
