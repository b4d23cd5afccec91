#!/usr/bin/env bash
# How much of the real-time force step is the emulator's own timing: the 6 s scenario in real
# time over UDP with the drives latching at the kernel's receive stamps (`--latch-at stamp`, the
# default) and at their thread's handling instants (`--latch-at handling`, as before issue 3/4),
# runs interleaved in one hour, against `controller sim` at each run's measured mean feedback age.
#   scripts/latch-compare.sh [--laws "ftsm ftsm-dc"] [--runs N]
# With the demo's tolerances (5 periods: scripts/demo.sh). Prints one line per run: law, latch, host check, overruns, feedback age, the force step and the
# offline force step at that age, and the emulator's stamp-to-handling spread.
set -euo pipefail
cd "$(dirname "$0")/.."
laws="ftsm ftsm-dc"
runs=3
while [ $# -gt 0 ]; do
  case "$1" in
    --laws) laws=$2; shift 2 ;;
    --runs) runs=$2; shift 2 ;;
    *) echo "latch-compare.sh: unknown argument $1 (use --laws \"LAW ...\", --runs N)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bus=$(private_udp_bus 10)
printf "%-8s %-9s %-5s %9s %13s %18s %18s %s\n" law latch fit overruns "age (µs)" "step (N/cycle)" "offline at age" "stamp→handling p50/p99 (µs)"
for r in $(seq 1 "$runs"); do
  for law in $laws; do
    for latch in handling stamp; do
      "$bin"/plant-emulator --bus "$bus" --latch-at "$latch" --preflight-s 0 --watchdog-periods 5 --report-json "$out/emu.json" 2> "$out/emu.log" &
      emulator=$!
      sleep 0.3
      "$bin"/controller run --bus "$bus" --law "$law" --max-missed 5 --no-telemetry --json > "$out/run.json" 2> "$out/ctl.log" || true
      wait "$emulator" || true
      python3 - "$out/run.json" "$out/emu.json" "$bin" "$law" "$latch" <<'EOF'
import json, subprocess, sys
run, emu, bin, law, latch = sys.argv[1:]
s = json.load(open(run))
e = json.load(open(emu))
age_us = s["feedback_age_us"]["mean"]
offline = json.loads(subprocess.run([bin + "/controller", "sim", "--law", law, "--feedback-delay-cycles", "%.4f" % (age_us / 1000.0), "--json"], capture_output=True, text=True, check=True).stdout)
step = s["mean_abs_force_step_n"]
lag = e["stamp_lag_us"]
print("%-8s %-9s %-5s %9d %13.0f %18s %18.0f %.0f/%.0f%s" % (law, latch, s["preflight"]["fit"] if s.get("preflight") else "-", s["overruns"], age_us,
      "%.0f" % step if step is not None else "no data", offline["mean_abs_force_step_n"], lag["sync"].get("p50", 0), lag["rpdo"].get("p99", 0),
      "" if s["completed"] else "  (ended early: %s)" % s["stop_reason"]))
EOF
    done
  done
done
