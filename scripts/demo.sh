#!/usr/bin/env bash
# The product's main job (README, first command): build, pick the bus, start the six emulated
# drives, run the 1 kHz controller on the paper's scenario over the bus, print the Table 3
# analogue next to the paper's and the latency percentiles, and say where plots and reports went.
#   scripts/demo.sh [--law ftsm|ftsm-dc|asstc|pid|all] [--bus auto|udp|socketcan:IFACE] [--lockstep] [--strict] [--out DIR]
# Works without root (real-time scheduling is then refused with a warning and the run goes on).
# The demo lets a drive miss up to 150 periods (drive watchdog and controller alike) before the
# safe stop, because shared VMs hold processes for several milliseconds at times; --strict uses
# the production defaults (3 periods), with which such a stall ends the run in the safe state.
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm
bus=auto
lockstep=()
out=out/demo
tolerance=150
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --bus) bus=$2; shift 2 ;;
    --lockstep) lockstep=(--lockstep); shift ;;
    --strict) tolerance=3; shift ;;
    --out) out=$2; shift 2 ;;
    *) echo "demo.sh: unknown argument $1 (use --law LAW, --bus SPEC, --lockstep, --strict, --out DIR)" >&2; exit 2 ;;
  esac
done
case "$law" in all) laws=(ftsm ftsm-dc asstc pid) ;; ftsm|ftsm-dc|asstc|pid) laws=("$law") ;; *) echo "demo.sh: --law must be ftsm, ftsm-dc, asstc, pid or all" >&2; exit 2 ;; esac

echo "== building"
. scripts/bins.sh
mkdir -p "$out"
emulator_pid=
cleanup() { [ -n "$emulator_pid" ] && kill -INT "$emulator_pid" 2>/dev/null && wait "$emulator_pid" 2>/dev/null; true; }
trap cleanup EXIT INT TERM

summaries=()
failed=0
for l in "${laws[@]}"; do
  echo "== $l: plant-emulator and controller on --bus $bus ${lockstep[*]:-}"
  "$bin"/plant-emulator --bus "$bus" "${lockstep[@]}" --watchdog-periods "$tolerance" 2> "$out/emulator-$l.log" &
  emulator_pid=$!
  sleep 0.3
  status=0
  "$bin"/controller run --bus "$bus" --law "$l" "${lockstep[@]}" --max-missed "$tolerance" --json \
      --plot "$out/$l" --trace "$out/$l/trace.csv" --report "$out/$l/report" > "$out/$l.json" 2> "$out/controller-$l.log" || status=$?
  wait "$emulator_pid" 2>/dev/null || true
  emulator_pid=
  if [ ! -s "$out/$l.json" ]; then
    echo "controller run ($l) failed:"; cat "$out/controller-$l.log"; exit 1
  fi
  if [ "$status" != 0 ]; then
    failed=1
    echo "controller run ($l) ended early: $(grep -o 'safe state: .*' "$out/controller-$l.log" || true)"
  fi
  grep -h -E "auto:|warning" "$out/controller-$l.log" | sort -u || true
  summaries+=("$out/$l.json")
done
"$bin"/controller report "${summaries[@]}"
for l in "${laws[@]}"; do
  [ -f "$out/$l/report/report.md" ] && echo "$l latency report: $(grep -m1 '^\*\*' "$out/$l/report/report.md" | tr -d '*')"
done
echo "plots: $out/<law>/*.svg|png, latency reports: $out/<law>/report/, per-cycle traces: $out/<law>/trace.csv, summaries: $out/<law>.json"
exit $failed
