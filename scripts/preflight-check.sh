#!/usr/bin/env bash
# A real-time run with the binaries says before it whether the host is fit, and its summary
# carries the check (`preflight`); the emulator checks too and reports its stamp-to-handling
# spread. Whatever the hour: the run may end early in a bad one, the check's presence may not.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/bins.sh
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
bus=$(private_udp_bus 12)
"$bin"/plant-emulator --bus "$bus" --preflight-s 0.3 --report-json "$out/emu.json" 2> "$out/emu.log" &
emulator=$!
sleep 0.3
"$bin"/controller run --bus "$bus" --duration 0.5 --preflight-s 0.3 --no-telemetry --json > "$out/run.json" 2> "$out/ctl.log" || true
wait "$emulator" || true
fail() { echo "preflight-check: $*"; cat "$out/ctl.log" "$out/emu.log"; exit 1; }
grep -q '"preflight":{"seconds":0.3,' "$out/run.json" || fail "the summary has no preflight: $(cut -c1-300 "$out/run.json")"
grep -q -E '"fit":(true|false)' "$out/run.json" || fail "the preflight has no verdict"
grep -q -E "controller: host check \(0.3 s.*(: fit for|NOT fit for)" "$out/ctl.log" || fail "the controller printed no host check"
grep -q -E "plant-emulator: host check \(0.3 s" "$out/emu.log" || fail "the emulator printed no host check"
grep -q '"stamp_lag_us"' "$out/emu.json" || fail "the emulator's report has no stamp lag"
grep -h "host check" "$out/ctl.log" "$out/emu.log"
grep -h "receive stamp to handling" "$out/emu.log"
echo "preflight-check: both programs checked the host; the summary carries it"
