#!/usr/bin/env bash
# The live view (`--live`) and the recordings, checked by Foxglove's own TypeScript client and
# reader, not ours (scripts/test.sh):
#  1. `controller sim --live --pace 1` watched by scripts/foxglove_client.js (@foxglove/ws-protocol):
#     /controller and /platform decoded by the advertised schemas, every cycle equal to the trace;
#  2. a 6 s real-time `controller run --live` against the emulator over UDP, watched the same way:
#     at least 95 % of the cycles, each equal to the trace's row, and exactly what the server had
#     (its loss counted: the viewer misses what the controller says it lost before the server);
#     /can every SYNC, /log the drives' boot-ups and "Operation enabled" as they happened (a
#     run the host ends early is checked as far as it went and repeated, at most 3 times);
#  3. the same run with a viewer that subscribes, stops reading and drops the connection, beside
#     one with no viewer: the live view loses no sample while it stalls, and neither run ends
#     early but by the host; their overruns and attribution printed side by side (over many
#     pairs: scripts/live-bench.sh);
#  4. a second server on an address in use is refused, naming it;
#  5. the MCAP files of a sim and of a real-time run (the run with no viewer in 3) read by
#     @mcap/core's indexed reader (the Foxglove app's), every channel decoded; a whole 6 s
#     real-time run's file under 4 MB.
# Installs the node packages (scripts/node, pinned by its package-lock.json) when missing.
# Usage: live-check.sh PYTHON (a python with the mcap packages: scripts/test.sh's venv).
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:?usage: live-check.sh PYTHON}
. scripts/bins.sh
if ! command -v npm > /dev/null; then
  echo "live-check: installing Node.js (Debian)"
  apt-get -o DPkg::Lock::Timeout=300 update -qq
  DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq nodejs npm > /dev/null
fi
if [ ! -d scripts/node/node_modules/@foxglove/ws-protocol ]; then
  echo "live-check: installing the node packages (npm ci)"
  npm ci --prefix scripts/node --no-audit --no-fund --ignore-scripts > /dev/null
fi
export NODE_PATH="$(pwd)/scripts/node/node_modules"
out=target/live
rm -rf "$out" && mkdir -p "$out"
bus=$(private_udp_bus 41)
port=$((${bus##*:} + 1))
addr=127.0.0.1:$port
telemetry=hexapod/live-check-$$
client() { # NAME [client options]: a viewer in the background; its pid in $viewer
  local name=$1; shift
  node scripts/foxglove_client.js "ws://$addr" --topics /controller,/platform,/can,/log --out "$out/$name.jsonl" "$@" > "$out/$name.client" 2> "$out/$name.client.err" &
  viewer=$!
}
finish_client() { # NAME: waits for the viewer, prints what it received
  wait "$viewer" || { echo "live-check: the viewer of $1 failed:"; cat "$out/$1.client.err"; exit 1; }
  echo "live-check: $1: the viewer received $(cat "$out/$1.client")"
}

echo "== controller sim --live --pace 1, watched by Foxglove's client"
client sim
"$bin"/controller sim --law ftsm-dc --live "$addr" --live-wait 30 --pace 1 --trace "$out/sim.csv" > /dev/null 2> "$out/sim.err"
finish_client sim
"$python" scripts/check_live.py "$out/sim.jsonl" "$out/sim.csv" --min-share 1

# The subject is the live view, not the watchdogs: watchdogs that ride out this VM's host stalls
# (50 periods; the demo's default is 5), so that a run is whole in most hours.
tolerance=50
real_run() { # NAME [controller options]: a 6 s real-time run over UDP against the emulator
  local name=$1; shift
  "$bin"/plant-emulator --bus "$bus" --telemetry "$telemetry" --watchdog-periods "$tolerance" --ready-file "$out/$name.ready" 2> "$out/$name.emulator.err" &
  local emulator=$!
  wait_for_line "$out/$name.ready" . 10
  local status=0
  "$bin"/controller run --bus "$bus" --law ftsm --telemetry "$telemetry" --max-missed "$tolerance" --trace "$out/$name.csv" --json "$@" > "$out/$name.json" 2> "$out/$name.err" || status=$?
  wait "$emulator" || true
  [ "$status" = 0 ] || echo "live-check: $name ended early: $(tail -1 "$out/$name.err")"
  grep -h '^controller: live:' "$out/$name.err" || true
}

echo "== controller run --live (6 s, real time over UDP), watched by Foxglove's client"
# A run the host ends early (its stop attributed to the host: evidence apart from what the viewer
# got) is checked as far as it went and repeated, at most 3 times, for a whole one.
for attempt in 1 2 3; do
  client run
  real_run run --live "$addr" --live-wait 30
  finish_client run
  served=$(sed -n 's/^controller: live: served controller samples \([0-9]*\) (lost before the server \([0-9]*\)).*/\1/p' "$out/run.err")
  lost=$(sed -n 's/^controller: live: served controller samples \([0-9]*\) (lost before the server \([0-9]*\)).*/\2/p' "$out/run.err")
  [ -n "$served" ] || { echo "live-check: the controller did not say what its live view served"; cat "$out/run.err"; exit 1; }
  "$python" scripts/check_live.py "$out/run.jsonl" "$out/run.csv" --served "$served" --lost "$lost" --bus
  completed=$("$python" -c "import json, sys; s = json.load(open(sys.argv[1])); print('yes' if s['completed'] else 'host' if str(s['stop_attribution']).startswith('host') else 'ours')" "$out/run.json")
  [ "$completed" != ours ] || { echo "live-check: the watched run ended early, not by the host: $(tail -1 "$out/run.err")"; exit 1; }
  [ "$completed" = host ] || break
  echo "live-check: attempt $attempt: the host ended the watched run early (its stop attributed to the host): repeated for a whole run"
done
[ "$completed" = yes ] || echo "live-check: NOT JUDGED on a whole run: the host ended every attempt early (each checked as far as it went)"

echo "== a viewer that stalls and goes, beside a run with none"
# What the attribution says of a run, in words; fails on an early stop that is not the host's.
attribution() {
  "$python" - "$1" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
bursts = s["overrun_bursts"] or []
ours = [b for b in bursts if b["cause"] == "ours"]
print(f"live-check: {sys.argv[1]}: {'completed' if s['completed'] else 'ended early: ' + str(s['stop_reason'])} {s['cycles']} cycles, {s['overruns']} overruns in {len(bursts)} bursts, {len(ours)} of them ours")
# A bad hour of the host may end a run early: then the stop is the host's, never ours.
if not s["completed"] and not str(s["stop_attribution"]).startswith("host"):
    sys.exit(f"live-check: {sys.argv[1]}: ended early, attributed {s['stop_attribution']}")
EOF
}
real_run alone --mcap "$out/run.mcap"
attribution "$out/alone.json"
client stalled --stall-after 200 --stall-for 2
real_run stalled --live "$addr" --live-wait 30
finish_client stalled
attribution "$out/stalled.json"
# The server never held the telemetry side up: it lost no sample while the viewer stalled.
grep -q '^controller: live: served controller samples [0-9]* (lost before the server 0)' "$out/stalled.err" || { echo "live-check: with a stalled viewer the live view lost samples:"; grep '^controller: live:' "$out/stalled.err"; exit 1; }
echo "live-check: a stalled viewer cost the telemetry side no sample (the overruns beside, in numbers over many pairs: scripts/live-bench.sh)"

echo "== a second server on an address in use"
# The first holds the address while it waits for a viewer that never comes (killed after).
"$bin"/controller sim --duration 1 --live "$addr" --live-wait 60 > /dev/null 2> "$out/first.err" &
first=$!
wait_for_line "$out/first.err" "live: ws://$addr" 30
if "$bin"/controller sim --duration 1 --live "$addr" > /dev/null 2> "$out/second.err"; then
  echo "live-check: a second server on $addr was not refused"; exit 1
fi
grep -q -- "--live $addr: cannot serve there" "$out/second.err" || { echo "live-check: the refusal does not name $addr:"; cat "$out/second.err"; exit 1; }
echo "live-check: refused: $(tail -1 "$out/second.err")"
kill "$first" && wait "$first" || true

echo "== recordings read by @mcap/core (Foxglove's reader)"
"$bin"/controller sim --law ftsm-dc --mcap "$out/sim.mcap" > /dev/null
node scripts/read_mcap.js "$out/sim.mcap"
# The run with no viewer above wrote its recording (run ended early in a bad hour: its size is
# judged only for a whole run).
node scripts/read_mcap.js "$out/run.mcap"
size=$(stat -c %s "$out/run.mcap")
cycles=$("$python" -c "import json, sys; print(json.load(open(sys.argv[1]))['cycles'])" "$out/alone.json")
echo "live-check: a real-time run's run.mcap: $size bytes for $cycles cycles"
[ "$cycles" -lt 6000 ] || [ "$size" -lt 4000000 ] || { echo "live-check: $out/run.mcap of a 6 s run is 4 MB or more"; exit 1; }
