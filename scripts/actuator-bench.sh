#!/usr/bin/env bash
# What the actuators cost: `controller sim --actuator NAME` against `controller sim` (the ideal
# plant), side by side, each actuator run between two ideal ones (the host's speed drifts within a
# minute), for one law that runs to the end on both (asstc by default: law (20) trips the
# preset's drives at about 3.3 s, and a run cut short is no measure of the cost): the wall time of
# each and the ratio to the two ideal runs' mean (the goal for ballscrew-servo: at most 1.5).
#   scripts/actuator-bench.sh [--law ftsm|ftsm-dc|asstc|pid] [--runs N] [--actuator NAME|FILE]
set -euo pipefail
cd "$(dirname "$0")/.."
law=asstc runs=3 actuator=ballscrew-servo
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --runs) runs=$2; shift 2 ;;
    --actuator) actuator=$2; shift 2 ;;
    *) echo "actuator-bench.sh: unknown argument $1 (use --law LAW, --runs N, --actuator NAME|FILE)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
now() { date +%s.%N; }
timed() {
  local t0; t0=$(now)
  "$@" > /dev/null || { echo "actuator-bench.sh: '$*' did not run to the end (above): its time is no measure" >&2; exit 1; }
  awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.3f", a-b}'
}
ratios=()
for r in $(seq 1 "$runs"); do
  before=$(timed "$bin"/controller sim --law "$law")
  with=$(timed "$bin"/controller sim --law "$law" --actuator "$actuator")
  after=$(timed "$bin"/controller sim --law "$law")
  ratio=$(awk -v w="$with" -v a="$before" -v b="$after" 'BEGIN{printf "%.2f", w/((a+b)/2)}')
  ratios+=("$ratio")
  echo "run $r: ideal ${before} s and ${after} s, --actuator $actuator ${with} s: ratio $ratio"
done
worst=$(printf '%s\n' "${ratios[@]}" | sort -g | tail -1)
echo "controller sim --actuator $actuator / controller sim ($law): ${ratios[*]} (worst $worst; goal at most 1.5)"
