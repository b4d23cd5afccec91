#!/usr/bin/env bash
# How fast lockstep runs: the 6 s scenario over the UDP bus in lockstep (controller and emulator
# as two processes, as a user runs them) against `controller sim`, wall time of each, the ratio
# to real time, whether the two traces are bit-identical, and the ratio lockstep/sim measured
# in this run (the goal: at most 2; speed is judged as a ratio because the host's hour changes it).
#   scripts/lockstep-bench.sh [--law ftsm|asstc|pid] [--runs N]
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm
runs=3
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --runs) runs=$2; shift 2 ;;
    *) echo "lockstep-bench.sh: unknown argument $1 (use --law LAW, --runs N)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bus="udp:239.74.163.9:$((40000 + $$ % 20000))"
now() { date +%s.%N; }
t0=$(now)
"$bin"/controller sim --law "$law" --trace "$out/sim.csv" > /dev/null
sim_s=$(awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.2f", a-b}')
echo "controller sim --law $law: ${sim_s} s wall for 6 s simulated ($(awk -v s="$sim_s" 'BEGIN{printf "%.1f", 6/s}')x real time)"
for r in $(seq 1 "$runs"); do
  "$bin"/plant-emulator --bus "$bus" --lockstep --priority 0 2> "$out/emulator.log" &
  emulator=$!
  sleep 0.3
  t0=$(now)
  "$bin"/controller run --bus "$bus" --law "$law" --lockstep --priority 0 --no-telemetry --json \
      --trace "$out/lockstep.csv" > "$out/run.json" 2> "$out/controller.log" || { cat "$out/controller.log"; exit 1; }
  run_s=$(awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.2f", a-b}')
  wait "$emulator" || true
  same=$(cmp -s "$out/sim.csv" "$out/lockstep.csv" && echo "bit-identical to sim" || echo "DIFFERS from sim")
  cyclic_s=$(python3 -c 'import json,sys; print("%.2f" % json.load(open(sys.argv[1]))["cyclic_wall_s"])' "$out/run.json")
  echo "run $r: controller run --lockstep over udp: ${run_s} s wall for the whole command, ${cyclic_s} s for the 6000 cycles ($(awk -v s="$cyclic_s" 'BEGIN{printf "%.2f", 6/s}')x real time), trace $same; lockstep/sim $(awk -v a="$cyclic_s" -v b="$sim_s" 'BEGIN{printf "%.2f", a/b}') (cycles), $(awk -v a="$run_s" -v b="$sim_s" 'BEGIN{printf "%.2f", a/b}') (whole command)"
done
