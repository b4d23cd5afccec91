#!/usr/bin/env bash
# Commissioning a new rig, as the README tells it, with the binaries: six emulated drives out of
# the box (no node ids, serials 0x1001..0x1006) on a private UDP bus; `controller commission`
# gives them their node ids by LSS; a second run changes nothing; `controller check` finds all
# six at their ids; a lockstep run over them completes. Fails on any step.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/bins.sh
bus=$(private_udp_bus $((100 + RANDOM % 100)))
work=$(mktemp -d)
trap 'kill "${emulator:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
"$bin/plant-emulator" --bus "$bus" --unconfigured --lockstep --watchdog-periods 100000 > "$work/emulator.log" 2>&1 &
emulator=$!
wait_for_line "$work/emulator.log" 'drives on'   # it checks the host for a second first
echo "== controller commission (first run)"
"$bin/controller" commission --bus "$bus" --bus-config protocol/bus-commission.toml --store | tee "$work/first.txt"
[ "$(grep -c 'given its node id by LSS' "$work/first.txt")" = 6 ] || { echo "commission-demo: six drives should have been given node ids"; exit 1; }
echo "== controller commission (second run: nothing to do)"
"$bin/controller" commission --bus "$bus" --bus-config protocol/bus-commission.toml | tee "$work/second.txt"
[ "$(grep -c 'already at its node id' "$work/second.txt")" = 6 ] || { echo "commission-demo: the second run changed something"; exit 1; }
echo "== controller check"
"$bin/controller" check --bus "$bus" --bus-config protocol/bus-commission.toml > "$work/check.txt"
grep '^node' "$work/check.txt"
[ "$(grep -c '^node [1-6] (leg [1-6])' "$work/check.txt")" = 6 ] || { echo "commission-demo: check did not find six drives"; cat "$work/check.txt"; exit 1; }
echo "== controller run --lockstep (1 s)"
"$bin/controller" run --bus "$bus" --bus-config protocol/bus-commission.toml --lockstep --duration 1 --json > "$work/run.json"
python3 -c "import json; s=json.load(open('$work/run.json')); assert s['completed'], s.get('stop_reason'); print('lockstep run: completed, no stop')"
wait "$emulator" || { echo "commission-demo: the emulator failed"; cat "$work/emulator.log"; exit 1; }
echo "commission-demo: commissioned, checked and run"
