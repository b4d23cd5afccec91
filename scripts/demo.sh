#!/usr/bin/env bash
# The product's main job (README, first command): build, pick the bus, start the six emulated
# drives, run the 1 kHz controller on the paper's scenario over the bus, print the Table 3
# analogue next to the paper's and the latency percentiles, and say where plots and reports went.
#   scripts/demo.sh [--law ftsm|ftsm-dc|asstc|pid|all] [--bus auto|udp|socketcan:IFACE] [--lockstep] [--strict] [--no-keep-awake] [--actuator NAME|FILE] [--out DIR]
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
# --actuator NAME|FILE: the emulated drives through that actuator (rigs/actuators/; README,
# Actuators as they are); a drive whose i²t trips stops the rig, as designed.
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm
bus=auto
lockstep=()
out=out/demo
tolerance=5
strict=
keep_awake=(--keep-awake)
actuator=()
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --bus) bus=$2; shift 2 ;;
    --lockstep) lockstep=(--lockstep); shift ;;
    --strict) tolerance=3; strict=1; shift ;;
    --no-keep-awake) keep_awake=(); shift ;;
    --actuator) actuator=(--actuator "$2"); shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "demo.sh: unknown argument $1 (use --law LAW, --bus SPEC, --lockstep, --strict, --no-keep-awake, --actuator NAME|FILE, --out DIR)" >&2; exit 2 ;;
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
# Sets $status (the controller's exit status). The controller starts when the emulator's drives
# are on the bus (its --ready-file), not after a guessed sleep.
run_law() {
  local l=$1 name=$2
  shift 2
  # Each paced cycle's instants, for `controller sim --replay-timing` (lockstep has no clock).
  local emulator_timing=() controller_timing=()
  if [[ " $* " != *" --lockstep "* ]]; then
    emulator_timing=(--timing "$out/emulator-$name-timing.csv") controller_timing=(--timing "$out/$name/timing.csv")
  fi
  local ready="$out/emulator-$name.ready"
  rm -f "$ready" "$out/$name.json" "$out/emulator-$name.json"
  "$bin"/plant-emulator --bus "$bus" "$@" "${actuator[@]}" "${emulator_cpu[@]}" "${keep_awake[@]}" "${emulator_timing[@]}" --watchdog-periods "$tolerance" --report-json "$out/emulator-$name.json" --ready-file "$ready" 2> "$out/emulator-$name.log" &
  emulator_pid=$!
  # The drives come up after the emulator's host check (1 s); 30 s is for a broken start.
  local deadline=$((SECONDS + 30))
  until [ -e "$ready" ]; do
    if ! kill -0 "$emulator_pid" 2>/dev/null || [ "$SECONDS" -ge "$deadline" ]; then
      echo "plant-emulator ($name) did not bring its drives up:"; cat "$out/emulator-$name.log"; exit 1
    fi
    sleep 0.02
  done
  status=0
  "$bin"/controller run --bus "$bus" --law "$l" "$@" "${controller_cpu[@]}" "${keep_awake[@]}" --max-missed "$tolerance" "${controller_timing[@]}" --json \
      --plot "$out/$name" --trace "$out/$name/trace.csv" --report "$out/$name/report" --mcap "$out/$name/run.mcap" --bus-pcap "$out/$name/bus.pcap" \
      > "$out/$name.json" 2> "$out/controller-$name.log" || status=$?
  wait "$emulator_pid" 2>/dev/null || true
  emulator_pid=
}

# What each run shows and what comes next is `controller judge-run`'s (controller/src/demo_verdict.rs):
# its exit status 0: the run's Table 3 stands; 1: printed, but the demo fails; 3: a host-attributed
# safe stop, so the same law again in lockstep gives Table 3; 4: nothing to judge, the demo stops.
judge_flags=()
[ -n "$strict" ] && judge_flags+=(--strict)
[ ${#lockstep[@]} -gt 0 ] && judge_flags+=(--lockstep)
steps="$out/steps.jsonl"
: > "$steps"
summaries=()
for l in "${laws[@]}"; do
  echo "== $l: plant-emulator and controller on --bus $bus ${lockstep[*]:-}"
  run_law "$l" "$l" "${lockstep[@]}"
  next=0
  "$bin"/controller judge-run --law "$l" --summary "$out/$l.json" --status "$status" --bus "$bus" "${judge_flags[@]}" \
      --controller-log "$out/controller-$l.log" --drives "$out/emulator-$l.json" --emulator-log "$out/emulator-$l.log" --record "$steps" || next=$?
  case "$next" in
    0|1) summaries+=("$out/$l.json") ;;
    3)
      run_law "$l" "$l-lockstep" --lockstep
      fallback=0
      "$bin"/controller judge-run --law "$l" --summary "$out/$l-lockstep.json" --status "$status" --fallback \
          --controller-log "$out/controller-$l-lockstep.log" --record "$steps" || fallback=$?
      [ "$fallback" = 4 ] && exit 1
      summaries+=("$out/$l-lockstep.json")
      ;;
    *) exit 1 ;;
  esac
done
"$bin"/controller report "${summaries[@]}"
for s in "${summaries[@]}"; do
  name=$(basename "$s" .json)
  [ -f "$out/$name/report/report.md" ] && echo "$name latency report: $(grep -m1 '^\*\*' "$out/$name/report/report.md" | tr -d '*')"
done
echo "latency reports: $out/<law>/report/report.html (a browser); recordings: $out/<law>/run.mcap (Foxglove, Lichtblick, PlotJuggler), $out/<law>/bus.pcap (Wireshark)"
echo "plots: $out/<law>/*.svg|png, per-cycle traces: $out/<law>/trace.csv, summaries: $out/<law>.json (a lockstep fallback: <law>-lockstep)"
# The demo's exit status from the steps judged: 0 when the product behaved as designed.
exec "$bin"/controller judge-run --conclude "$steps"
