#!/usr/bin/env bash
# The product's main job (README, first command): build, pick the bus, start the six emulated
# drives, run the 1 kHz controller on the paper's scenario over the bus, print the Table 3
# analogue next to the paper's and the latency percentiles, and say where plots and reports went.
#   scripts/demo.sh [--law ftsm|ftsm-dc|asstc|pid|all] [--bus auto|udp|socketcan:IFACE] [--lockstep] [--strict] [--no-keep-awake] [--out DIR]
# Works without root (real-time scheduling is then refused with a warning and the run goes on).
#
# It answers in every hour of a shared host. Both programs check the host before the run (the
# stall probes alone for a second) and say whether it is fit. A drive whose command is 5 periods
# old reacts at that instant (it faults and brakes its leg), and the controller stops after 5
# missed periods, so a host stall ends in the safe state rather than with a stale force on the
# plant. When a real-time run ends early and the stall probes attribute the stop to the host,
# the demo says so with the evidence, runs the same law in lockstep over the same bus (the
# controller's timing, not the host's clock) and prints Table 3 from that run, marked
# "(lockstep)". Exit status: 0 when the product behaved as designed (a host-attributed safe stop
# included), 1 when a stop was ours or a step failed.
# --strict: the production tolerances (3 periods), no lockstep fallback, and exit 1 whenever a
# real-time run ended early.
# Both programs keep the CPUs from halting while they run (--keep-awake: in a VM a halted vCPU
# waits for the host to wake it); --no-keep-awake lets them halt, for comparison.
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm
bus=auto
lockstep=()
out=out/demo
tolerance=5
strict=
keep_awake=(--keep-awake)
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --bus) bus=$2; shift 2 ;;
    --lockstep) lockstep=(--lockstep); shift ;;
    --strict) tolerance=3; strict=1; shift ;;
    --no-keep-awake) keep_awake=(); shift ;;
    --out) out=$2; shift 2 ;;
    *) echo "demo.sh: unknown argument $1 (use --law LAW, --bus SPEC, --lockstep, --strict, --no-keep-awake, --out DIR)" >&2; exit 2 ;;
  esac
done
case "$law" in all) laws=(ftsm ftsm-dc asstc pid) ;; ftsm|ftsm-dc|asstc|pid) laws=("$law") ;; *) echo "demo.sh: --law must be ftsm, ftsm-dc, asstc, pid or all" >&2; exit 2 ;; esac

echo "== building"
. scripts/bins.sh
mkdir -p "$out"
emulator_pid=
cleanup() { [ -n "$emulator_pid" ] && kill -INT "$emulator_pid" 2>/dev/null && wait "$emulator_pid" 2>/dev/null; true; }
trap cleanup EXIT INT TERM

# The drives and the controller each on a CPU of their own (as on a rig: the drives are other
# hardware), so neither program's cycle waits behind the other's; the stall probes of both still
# watch every CPU. On one CPU, no pinning.
emulator_cpu=() controller_cpu=()
cpus=()
IFS=, read -r -a parts <<< "$(awk '/^Cpus_allowed_list:/ {print $2}' /proc/self/status 2>/dev/null || true)"
for p in "${parts[@]}"; do
  if [[ $p =~ ^([0-9]+)-([0-9]+)$ ]]; then
    for ((c = BASH_REMATCH[1]; c <= BASH_REMATCH[2]; c++)); do cpus+=("$c"); done
  elif [[ $p =~ ^[0-9]+$ ]]; then
    cpus+=("$p")
  fi
done
if [ ${#cpus[@]} -ge 2 ]; then
  emulator_cpu=(--cpu "${cpus[0]}") controller_cpu=(--cpu "${cpus[1]}")
fi

# One run of law $1 with the emulator; $2: a name for its files; the rest: extra options of both.
# Sets $status (the controller's exit status).
run_law() {
  local l=$1 name=$2
  shift 2
  # Each paced cycle's instants, for `controller sim --replay-timing` (lockstep has no clock).
  local emulator_timing=() controller_timing=()
  if [[ " $* " != *" --lockstep "* ]]; then
    emulator_timing=(--timing "$out/emulator-$name-timing.csv") controller_timing=(--timing "$out/$name/timing.csv")
  fi
  "$bin"/plant-emulator --bus "$bus" "$@" "${emulator_cpu[@]}" "${keep_awake[@]}" "${emulator_timing[@]}" --watchdog-periods "$tolerance" --report-json "$out/emulator-$name.json" 2> "$out/emulator-$name.log" &
  emulator_pid=$!
  sleep 0.3
  status=0
  "$bin"/controller run --bus "$bus" --law "$l" "$@" "${controller_cpu[@]}" "${keep_awake[@]}" --max-missed "$tolerance" "${controller_timing[@]}" --json \
      --plot "$out/$name" --trace "$out/$name/trace.csv" --report "$out/$name/report" --mcap "$out/$name/run.mcap" --bus-pcap "$out/$name/bus.pcap" \
      > "$out/$name.json" 2> "$out/controller-$name.log" || status=$?
  wait "$emulator_pid" 2>/dev/null || true
  emulator_pid=
  if [ ! -s "$out/$name.json" ]; then
    echo "controller run ($name) failed:"; cat "$out/controller-$name.log"; exit 1
  fi
}

# A summary's string field (the JSON is one line, keys unique).
field() { grep -o "\"$2\":\"[^\"]*\"" "$1" | head -1 | sed "s/^\"$2\":\"//; s/\"\$//"; }

summaries=()
failed=0
for l in "${laws[@]}"; do
  echo "== $l: plant-emulator and controller on --bus $bus ${lockstep[*]:-}"
  run_law "$l" "$l" "${lockstep[@]}"
  grep -h "host check" "$out/controller-$l.log" | sed 's/^/   /' || true
  grep -h -E "auto:|warning" "$out/controller-$l.log" | sort -u || true
  if [ "$status" = 0 ]; then
    echo "   $l: the run completed"
    summaries+=("$out/$l.json")
    continue
  fi
  reason=$(field "$out/$l.json" stop_reason)
  by=$(field "$out/$l.json" stop_attribution)
  echo "   $l: the run ended early in the safe state: $reason"
  echo "   who held the loop: ${by:-no stall probes ran}"
  # The drives' side: their stall probe on the CPU they were pinned to (nothing of the
  # controller runs there) witnesses the host by the same rule.
  if [[ "$by" != host:* ]] && [ -s "$out/emulator-$l.json" ]; then
    drives_by=$("$bin"/controller attribute "$out/$l.json" --drives "$out/emulator-$l.json" || true)
    echo "   $drives_by"
    case "$drives_by" in "drives' side (CPU "*"): host:"*) by="host: on the drives' side, ${drives_by#*: host: }" ;; esac
  fi
  if [ -n "$strict" ] || [ ${#lockstep[@]} -gt 0 ]; then
    failed=1
    summaries+=("$out/$l.json")
    continue
  fi
  case "$by" in
    host:*)
      echo "   the host stalled, not the product: $l again in lockstep over $bus for Table 3"
      run_law "$l" "$l-lockstep" --lockstep
      if [ "$status" != 0 ]; then
        echo "   $l in lockstep ended early too: $(field "$out/$l-lockstep.json" stop_reason)"
        failed=1
      fi
      summaries+=("$out/$l-lockstep.json")
      ;;
    *)
      echo "   the stop is not attributed to the host: it is ours (or the peer's)"
      # The drives' side of it: how late the emulator got to the frames the kernel stamped, and
      # its own stall probes (below the controller's priority) around the stop, on the same clock.
      grep -h -o -E "receive stamp to handling: .*|stall probes beside the drives: .*|the longest SYNC handling: .*|the drives' thread used .*" "$out/emulator-$l.log" | sed "s/^/   emulator: /" || true
      grep -h -o -E "the slowest cycle, .*" "$out/controller-$l.log" | sed "s/^/   controller: /" || true
      python3 - "$out/$l.json" "$out/emulator-$l.json" <<'PY' || true
import json, sys
run, emu = (json.load(open(p)) for p in sys.argv[1:3])
stop = run.get("stop_at_ns")
if stop is None:
    sys.exit()
period = 1e9 / run["rate_hz"]
near = [s for s in emu.get("probe_stalls", []) if s["at_ns"] <= stop + period and s["at_ns"] + s["late_ns"] >= stop - 10 * period]
if near:
    # On the controller's CPU its loop runs above these probes: there a hold may be the loop's.
    held = ", ".join("%.1f ms on CPU %s, %.1f ms before the stop" % (s["late_ns"] / 1e6, s["cpu"], (stop - s["at_ns"]) / 1e6) for s in near)
    print("   emulator: its stall probes (below the controller's loop) were held in the ten periods before the stop: %s" % held)
else:
    print("   emulator: no stall probe beside the drives was held in the ten periods before the stop either")
print("   emulator: a drive's longest time without a command while enabled: %.1f ms" % (emu.get("max_command_gap_us", 0) / 1e3))
if run.get("steal_percent") is not None:
    print("   host: steal time over the run %.1f %% (the hypervisor running others on our vCPUs: slower, not stalled)" % run["steal_percent"])
PY
      failed=1
      summaries+=("$out/$l.json")
      ;;
  esac
done
"$bin"/controller report "${summaries[@]}"
for s in "${summaries[@]}"; do
  name=$(basename "$s" .json)
  [ -f "$out/$name/report/report.md" ] && echo "$name latency report: $(grep -m1 '^\*\*' "$out/$name/report/report.md" | tr -d '*')"
done
echo "latency reports: $out/<law>/report/report.html (a browser); recordings: $out/<law>/run.mcap (Foxglove, Lichtblick, PlotJuggler), $out/<law>/bus.pcap (Wireshark)"
echo "plots: $out/<law>/*.svg|png, per-cycle traces: $out/<law>/trace.csv, summaries: $out/<law>.json (a lockstep fallback: <law>-lockstep)"
exit $failed
