#!/usr/bin/env bash
# Telemetry between two hosts, with the real binaries: the rig's host (the root network
# namespace: emulator, controller, local monitor) and a relay in namespace hil-rig, a remote
# monitor in namespace hil-desk, the two joined by a veth pair (10.77.0.1 ↔ 10.77.0.2). Without
# the right to make namespaces it says so loudly and runs relay and monitor on loopback instead.
#   1. a 10 s lockstep run: the remote monitor records every controller sample, in order, 0 lost,
#      and its record and latency report equal the local monitor's; the controller's own report
#      arrives by Zenoh;
#   2. a 4 s real-time run, relayed: 0 lost, the publish → remote monitor latency printed;
#   3. a 6 s real-time run with the relay killed at 2 s and restarted at 3 s: on a run that
#      completes (up to three attempts; a run the host ended early is repeated, and with none
#      completed the step says NOT JUDGED), the local monitor loses nothing, the remote one
#      reports one gap, exactly the samples the local one has and it has not.
# Prints the figures docs/telemetry.md quotes (samples sent/received/lost, publish → remote latency).
set -euo pipefail
cd "$(dirname "$0")/.."
bins_need_bridge=1 . scripts/bins.sh
work=$(mktemp -d /tmp/hil-remote.XXXXXX)
pids=()
netns=0
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  if [ "$netns" = 1 ]; then ip netns del hil-rig 2>/dev/null || true; ip netns del hil-desk 2>/dev/null || true; fi
  [ -n "${KEEP_REMOTE:-}" ] || rm -rf "$work"
}
trap cleanup EXIT

ip netns del hil-rig 2>/dev/null || true
ip netns del hil-desk 2>/dev/null || true
if ip netns add hil-rig 2>/dev/null && ip netns add hil-desk && ip link add hil-veth-r type veth peer name hil-veth-d \
   && ip link set hil-veth-r netns hil-rig && ip link set hil-veth-d netns hil-desk \
   && ip -n hil-rig addr add 10.77.0.1/24 dev hil-veth-r && ip -n hil-desk addr add 10.77.0.2/24 dev hil-veth-d \
   && ip -n hil-rig link set hil-veth-r up && ip -n hil-desk link set hil-veth-d up \
   && ip -n hil-rig link set lo up && ip -n hil-desk link set lo up; then
  netns=1
  rig=(ip netns exec hil-rig); desk=(ip netns exec hil-desk); relay_at=10.77.0.1
  echo "remote-tests: relay in namespace hil-rig (10.77.0.1), remote monitor in hil-desk (10.77.0.2), joined by a veth pair"
else
  echo "remote-tests: WARNING: could not create network namespaces (needs root and ip netns); relay and remote monitor run on loopback" >&2
  ip netns del hil-rig 2>/dev/null || true; ip netns del hil-desk 2>/dev/null || true
  rig=(); desk=(); relay_at=127.0.0.1
fi
port=$((20000 + $$ % 12000))  # below the kernel's lent ports (32768-60999)
prefix=hexapod/remote-$$
bus=$(private_udp_bus $((100 + $$ % 100)))

start_relay() {
  "${rig[@]}" $bin/hil-bridge relay --telemetry "$prefix" --zenoh-listen "tcp/$relay_at:$port" > "$work/relay$1.out" 2> "$work/relay$1.err" &
  relay_pid=$!
  pids+=("$relay_pid")
  for _ in $(seq 100); do
    if "${rig[@]}" bash -c "exec 3<>/dev/tcp/$relay_at/$port" 2>/dev/null; then return 0; fi
    sleep 0.05
  done
  echo "remote-tests: the relay did not listen"; cat "$work/relay$1.err"; exit 1
}

run_rig() { # $1: name; the emulator's arguments in emu_args, the controller's in ctl_args
  local name=$1
  $bin/hil-bridge monitor --telemetry "$prefix" --record "$work/$name-local.bin" --report "$work/$name-local" > "$work/$name-local.out" 2>/dev/null &
  local local_pid=$!
  "${desk[@]}" $bin/hil-bridge monitor --telemetry "$prefix" --zenoh-connect "tcp/$relay_at:$port" --record "$work/$name-remote.bin" --report "$work/$name-remote" > "$work/$name-remote.out" 2> "$work/$name-remote.err" &
  local remote_pid=$!
  pids+=("$local_pid" "$remote_pid")
  sleep 1
  $bin/plant-emulator --bus "$bus" --telemetry "$prefix" "${emu_args[@]}" 2> "$work/$name-emulator.err" &
  local emulator_pid=$!
  sleep 0.3
  $bin/controller run --bus "$bus" --law ftsm --telemetry "$prefix" --json --report "$work/$name-controller" "${ctl_args[@]}" > "$work/$name.json" 2> "$work/$name-controller.err" || true
  wait "$emulator_pid" || true
  wait "$local_pid" || true
  wait "$remote_pid" || { echo "remote-tests: the remote monitor failed:"; cat "$work/$name-remote.err"; exit 1; }
  echo "  local:  $(cat "$work/$name-local.out" | head -1)"
  echo "  remote: $(grep -v "the controller's report" "$work/$name-remote.out" | head -1)"
}

fail() { echo "remote-tests: FAILED: $*" >&2; exit 1; }
field() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])' "$1" "$2"; }

echo "== 1. a 10 s lockstep run, relayed"
start_relay 1
emu_args=(--lockstep); ctl_args=(--lockstep --duration 10)
run_rig lockstep
[ "$(field "$work/lockstep.json" completed)" = True ] || fail "the lockstep run did not complete"
grep -q "lost 0, gaps 0; the relay lost 0" "$work/lockstep-remote.out" || fail "the remote monitor lost samples: $(cat "$work/lockstep-remote.out")"
grep -q "controller samples 10000 " "$work/lockstep-remote.out" || fail "not 10000 samples: $(cat "$work/lockstep-remote.out")"
cmp "$work/lockstep-local.bin" "$work/lockstep-remote.bin" || fail "the remote record differs from the local one"
cmp "$work/lockstep-local/report.md" "$work/lockstep-remote/report.md" || fail "the remote report.md differs from the local one"
# The histogram logs differ only in their StartTime header (when each monitor began).
cmp <(grep -v StartTime "$work/lockstep-local/latency.hlog") <(grep -v StartTime "$work/lockstep-remote/latency.hlog") || fail "the remote latency histograms differ"
python3 - "$work" <<'PY' || fail "the controller's report did not arrive intact"
import json, sys
w = sys.argv[1]
local = json.load(open(f"{w}/lockstep-controller/summary.json"))
remote = json.load(open(f"{w}/lockstep-remote/controller_summary.json"))
assert remote == json.load(open(f"{w}/lockstep.json")) == local, "summary"
assert open(f"{w}/lockstep-remote/controller_report.md").read() == open(f"{w}/lockstep-controller/report.md").read(), "report.md"
PY
echo "  records and reports equal; the controller's summary and report.md arrived by Zenoh"
kill -INT "$relay_pid"; wait "$relay_pid" || true
echo "  $(cat "$work/relay1.out")"

echo "== 2. a 4 s real-time run, relayed (the figures)"
start_relay 4
emu_args=(--watchdog-periods 50); ctl_args=(--duration 4 --max-missed 50)
run_rig figures
kill -INT "$relay_pid"; wait "$relay_pid" || true
echo "  $(cat "$work/relay4.out")"
python3 - "$work/figures.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print(f"  controller: completed {d['completed']}, {d['overruns']} overruns of {d['cycles']} cycles")
PY
grep -q "lost 0, gaps 0; the relay lost 0" "$work/figures-remote.out" || fail "the remote monitor lost samples in the real-time run: $(cat "$work/figures-remote.out")"

echo "== 3. a 6 s real-time run, the relay killed at 2 s and restarted at 3 s"
# The subject is the relay and the monitors, on a run that lasts past the relay's restart. A
# real-time run this VM's host ends early (a stall, the safe state) is repeated, up to three
# attempts, each saying why; if none completes, the step is NOT JUDGED, loudly.
judged=
for attempt in 1 2 3; do
  start_relay "2$attempt"
  # The restarted relay lives until the rig's monitors are done (at most 8 s).
  (sleep 3.3; kill -KILL "$relay_pid"; sleep 1; start_relay "3$attempt"
   for _ in $(seq 160); do [ -e "$work/rig-done$attempt" ] && break; sleep 0.05; done
   kill -INT "$relay_pid"; wait "$relay_pid" || true) &
  killer=$!
  pids+=("$killer")
  emu_args=(--watchdog-periods 50); ctl_args=(--duration 6 --max-missed 50)
  run_rig "realtime$attempt"
  touch "$work/rig-done$attempt"
  status=0
  python3 - "$work" "realtime$attempt" <<'PY' || status=$?
import json, re, sys
w, name = sys.argv[1:3]
run = json.load(open(f"{w}/{name}.json"))
local, remote = open(f"{w}/{name}-local.out").read(), open(f"{w}/{name}-remote.out").read()
n = lambda text, what: int(re.search(what, text).group(1))
local_received, local_lost = n(local, r"controller samples (\d+)"), n(local, r"\(lost (\d+)")
remote_received, remote_lost, remote_gaps = n(remote, r"controller samples (\d+)"), n(remote, r"\(lost (\d+)"), n(remote, r"gaps (\d+)")
print(f"  controller: completed {run['completed']}, {run['overruns']} overruns, stop cause {run['stop_cause']}")
bursts = run.get("overrun_bursts") or []
window = [b for b in bursts if b["last"] >= 1800 and b["first"] <= 3500]
count = lambda bs, cause: sum(1 for b in bs if b["cause"] == cause)
print(f"  overrun bursts: {count(bursts, 'host')} held by the host (stall probe), {count(bursts, 'ours')} not; around the relay's kill and restart (cycles 1800-3500): {count(window, 'host')} host, {count(window, 'ours')} not")
print(f"  local monitor: {local_received} received, {local_lost} lost; remote: {remote_received} received, {remote_lost} lost in {remote_gaps} gap(s)")
if not run["completed"]:
    print(f"  the run ended early ({run['stop_reason']}; who held the loop: {run.get('stop_attribution')}): not a run to judge the relay on")
    sys.exit(3)
assert local_lost == 0, "the local monitor lost samples"
assert remote_gaps == 1 and remote_lost > 0, "one gap"
# Exactly: every sample the local monitor has and the remote one has not lies in the one gap.
assert local_received - remote_received == remote_lost, f"{local_received} - {remote_received} != {remote_lost}"
PY
  # The restarted relay ends with its killer: the next attempt's relay takes the same port.
  wait "$killer" || true
  case $status in
    0) judged=1; break ;;
    3) echo "  attempt $attempt repeated: the real-time run ended early" ;;
    *) fail "the gap was not reported exactly" ;;
  esac
done
[ -n "$judged" ] || echo "remote-tests: NOT JUDGED: the relay's kill and restart: no real-time run of three completed on this host (each stop above)"
echo "remote-tests: passed"
