#!/usr/bin/env bash
# How fast lockstep runs: the 6 s scenario over the UDP bus in lockstep (controller and emulator
# as two processes, as a user runs them) against `controller sim`, each lockstep run between two
# sims (the host's speed drifts within a minute: 0.34-0.59 s for the same sim, seen): wall time of
# each, whether the traces are bit-identical, the ratio lockstep / the mean of the two sims for
# the whole command, the six drives' boot included (the goal: at most 1.6; speed is judged as a
# ratio because the host's hour changes it), the same for the cyclic part alone, and where a
# lockstep cycle goes. A sim's time is its whole command (its start, ~8 ms, included).
# Each run prints the boot's wall time too (the summary's `real.boot_wall_s`); --quirks gives
# every emulated drive those behaviours (e.g. slow-sdo:25: every SDO answer 25 ms late).
# --plant-step S runs both the sims and the emulator at that RK4 step (default the plant's, 0.5 ms;
# 1e-4 is the step the 1.6 goal was set against, five times the plant's work). Then the bus's
# share of a cycle alone (bridge/examples/lockstep_floor.rs: a lockstep cycle's frames, no work on
# either side) and the ratio a lockstep run could reach if its cycle cost only that beyond the sim's.
#   scripts/lockstep-bench.sh [--law ftsm|asstc|pid] [--runs N] [--quirks LIST] [--plant-step S]
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm
runs=3
quirks=()
step=()
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --runs) runs=$2; shift 2 ;;
    --quirks) quirks=(--quirks "$2"); shift 2 ;;
    --plant-step) step=(--plant-step "$2"); shift 2 ;;
    *) echo "lockstep-bench.sh: unknown argument $1 (use --law LAW, --runs N, --quirks LIST, --plant-step S)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
if [ -n "${HIL_BIN_DIR:-}" ]; then
  floor_bin=$HIL_BIN_DIR/examples/lockstep_floor
else
  cargo build --release --locked -q -p bridge --example lockstep_floor
  floor_bin=target/release/examples/lockstep_floor
fi
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bus=$(private_udp_bus 9)
now() { date +%s.%N; }
ratios=() whole_ratios=() boots=() sims=() differs=0
for r in $(seq 1 "$runs"); do
  # A sim, the lockstep run, a sim: all three see the same minutes.
  t0=$(now)
  "$bin"/controller sim --law "$law" "${step[@]}" --trace "$out/sim.csv" > /dev/null
  sim_before=$(awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.3f", a-b}')
  rm -f "$out/ready"
  "$bin"/plant-emulator --bus "$bus" --lockstep --priority 0 "${quirks[@]}" "${step[@]}" --ready-file "$out/ready" 2> "$out/emulator.log" &
  emulator=$!
  until [ -e "$out/ready" ]; do kill -0 "$emulator" 2>/dev/null || { cat "$out/emulator.log"; exit 1; }; sleep 0.02; done
  t0=$(now)
  "$bin"/controller run --bus "$bus" --law "$law" --lockstep --priority 0 --no-telemetry --json \
      --trace "$out/lockstep.csv" > "$out/run.json" 2> "$out/controller.log" || { cat "$out/controller.log"; exit 1; }
  run_s=$(awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.3f", a-b}')
  wait "$emulator" || true
  t0=$(now)
  "$bin"/controller sim --law "$law" "${step[@]}" --trace "$out/sim-after.csv" > /dev/null
  sim_after=$(awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.3f", a-b}')
  sim_s=$(awk -v a="$sim_before" -v b="$sim_after" 'BEGIN{printf "%.3f", (a+b)/2}')
  same=$(cmp -s "$out/sim.csv" "$out/lockstep.csv" && echo "bit-identical to sim" || echo "DIFFERS from sim")
  # Where a lockstep cycle goes: the law, the bus round trip (SYNC out to the sixth TPDO1 in: what
  # is left of the emulator's plant step, which it starts as the sixth RPDO1 comes and the sim
  # does too, and the TPDO1s' way over the bus), the rest (the RPDO1s' way).
  read -r cyclic_s boot_s split < <(python3 -c '
import json, sys
s = json.load(open(sys.argv[1])); l = s["latency_us"]; n = s["cycles"]
mean_us = s["cyclic_wall_s"] / n * 1e6
print("%.3f" % s["cyclic_wall_s"], "%.3f" % s["boot_wall_s"], "a cycle %.0f µs (sim %.0f µs): law p50 %.0f, bus round trip p50 %.0f (the rest of the emulator'"'"'s plant step inside)" % (mean_us, float(sys.argv[2]) / n * 1e6, l["compute"]["p50"], l["bus_rtt"]["p50"]))' "$out/run.json" "$sim_s")
  ratio=$(awk -v a="$cyclic_s" -v b="$sim_s" 'BEGIN{printf "%.2f", a/b}')
  whole=$(awk -v a="$run_s" -v b="$sim_s" 'BEGIN{printf "%.2f", a/b}')
  ratios+=("$ratio") whole_ratios+=("$whole") boots+=("$boot_s") sims+=("$sim_s")
  [ "$same" = "bit-identical to sim" ] || differs=1
  echo "run $r: sim ${sim_before} and ${sim_after} s; lockstep over udp ${run_s} s the whole command (boot included: ${boot_s} s), ${cyclic_s} s the 6000 cycles; trace $same; lockstep/sim $whole whole, $ratio cyclic (against the sims' mean); $split"
done
worst() { printf '%s\n' "$@" | sort -g | tail -1; }
# The bus's share alone, in the same minutes, and the ratio a lockstep run would have were its
# cycle the sim's plus only that (its law and plant step are the sim's; the metrics and the
# trace's row, a few µs of the sim's cycle, run beside the drives' step in lockstep).
floor=$("$floor_bin")
floor_us=$(sed -n 's/.* a cycle mean \([0-9.]*\) µs.*/\1/p' <<< "$floor")
sim_mean=$(printf '%s\n' "${sims[@]}" | awk '{s += $1} END {printf "%.3f", s / NR}')
echo "$floor"
echo "the bus alone: $floor_us µs a cycle, $(awk -v f="$floor_us" 'BEGIN{printf "%.3f", f * 6000e-6}') s over the 6000 cycles: a lockstep run's whole command with only that beyond the sim's would be $(awk -v f="$floor_us" -v s="$sim_mean" 'BEGIN{printf "%.2f", (s + f * 6000e-6) / s}') × the sims' mean ($sim_mean s)"
echo "lockstep/sim, each between two sims: whole command ${whole_ratios[*]} (worst $(worst "${whole_ratios[@]}"); goal at most 1.6), cyclic part ${ratios[*]} (worst $(worst "${ratios[@]}")); the boot ${boots[*]} s${quirks[*]:+ with ${quirks[*]}}${step[*]:+; ${step[*]}}"
[ "$differs" = 0 ] || { echo "lockstep-bench.sh: a lockstep trace differs from the sim's (above)" >&2; exit 1; }
