#!/usr/bin/env bash
# Commissioning at a real bus's timing, repeated: six emulated drives out of the box, each
# answering LSS after its own delay up to SPREAD ms (a new seed each round), commissioned by
# `controller commission` over a private UDP bus in real time; every round must give the six
# legs their node ids. Prints each round's wall time and LSS counts, then the tally.
#   scripts/commission-repeat.sh [ROUNDS=20] [SPREAD_MS=5]
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/bins.sh
rounds=${1:-20}
spread=${2:-5}
work=$(mktemp -d)
trap 'kill "${emulator:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
echo "quirks = [\"lss-spread:$spread\"]" > "$work/spread.toml"
passed=0
slowest=0
for round in $(seq 1 "$rounds"); do
  bus=$(private_udp_bus $((100 + round)))
  "$bin/plant-emulator" --bus "$bus" --unconfigured --drive-profile "$work/spread.toml" --lss-answer-seed "$round" --watchdog-periods 100000 > "$work/emulator.log" 2>&1 &
  emulator=$!
  # On the bus once it says so (it checks the host for a second first).
  wait_for_line "$work/emulator.log" 'drives on'
  start=$(date +%s%N)
  if "$bin/controller" commission --bus "$bus" --bus-config protocol/bus-commission.toml > "$work/out.txt" 2>&1; then status=0; else status=$?; fi
  ms=$((($(date +%s%N) - start) / 1000000))
  kill "$emulator" 2>/dev/null || true
  wait "$emulator" 2>/dev/null || true
  given=$(grep -c 'given its node id by LSS' "$work/out.txt" || true)
  if [ "$status" = 0 ] && [ "$given" = 6 ]; then passed=$((passed + 1)); verdict=ok; else verdict=FAILED; fi
  [ "$ms" -gt "$slowest" ] && slowest=$ms
  echo "round $round: $verdict in $ms ms; $(grep '^LSS:' "$work/out.txt" || tail -1 "$work/out.txt")"
done
echo "commission-repeat: $passed of $rounds rounds commissioned all six (answers spread up to $spread ms), the slowest in $slowest ms"
[ "$passed" = "$rounds" ]
