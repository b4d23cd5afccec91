#!/usr/bin/env bash
# Which part of a real-time run's timing made how much of its force step: replays the run's
# recorded timing offline (`controller sim --replay-timing`), as it was and with each jitter
# source taken out in turn, beside the plain offline sim at the run's measured feedback age.
#   scripts/demo.sh --law ftsm-dc --out DIR && scripts/replay-attribution.sh DIR [--law LAW] [--replay-law LAW]
# DIR: a demo's output (DIR/LAW/timing.csv, DIR/emulator-LAW-timing.csv, DIR/LAW.json).
# --replay-law: replay the run's timing with another law (default: the run's).
set -euo pipefail
cd "$(dirname "$0")/.."
dir= law=ftsm-dc replay_law=
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --replay-law) replay_law=$2; shift 2 ;;
    -*) echo "replay-attribution.sh: unknown argument $1 (use DIR, --law LAW, --replay-law LAW)" >&2; exit 2 ;;
    *) dir=$1; shift ;;
  esac
done
[ -n "$dir" ] || { echo "replay-attribution.sh: give a demo's output folder (scripts/demo.sh --out DIR)" >&2; exit 2; }
replay_law=${replay_law:-$law}
for f in "$dir/$law/timing.csv" "$dir/emulator-$law-timing.csv" "$dir/$law.json"; do
  [ -s "$f" ] || { echo "replay-attribution.sh: $f is missing: not a real-time demo run of $law (lockstep records no timing)" >&2; exit 1; }
done
grep -q '"completed":true' "$dir/$law.json" || { echo "replay-attribution.sh: $dir/$law.json: the run ended early (a lockstep fallback's figures are not a real-time run's): nothing to attribute" >&2; exit 1; }
. scripts/bins.sh
# A summary's number (the JSON is one line, keys unique).
num() { grep -o "\"$2\":[-0-9.e]*" "$1" | head -1 | cut -d: -f2; }
run_json="$dir/$law.json"
step=$(num "$run_json" mean_abs_force_step_n)
# The summary's mean age the law was told (µs).
age=$(grep -o '"feedback_age_us":{"mean":[0-9.e]*' "$run_json" | head -1 | sed 's/.*"mean"://')
echo "run: $law in real time, $(num "$run_json" overruns) overruns, $(num "$run_json" missed_feedback) missed feedback, mean feedback age $(awk -v a="$age" 'BEGIN { printf "%.0f µs", a }')"
grep -h "host check" "$dir/controller-$law.log" | sed 's/^/  /' || true
printf "%-60s %10s %8s\n" "$replay_law: replayed with" "N/cycle" "÷ run"
printf "%-60s %10.0f %8s\n" "(the run itself, $law)" "$step" "1.00"
tmp=$(mktemp)
trap 'rm -f "$tmp"' EXIT
for remove in "" told-age age-error latch actuation resolution misses told-age,latch told-age,age-error,latch,actuation,resolution,misses; do
  "$bin"/controller sim --law "$replay_law" --json --replay-timing "$dir/$law/timing.csv" --drive-timing "$dir/emulator-$law-timing.csv" ${remove:+--replay-remove "$remove"} > "$tmp"
  s=$(num "$tmp" mean_abs_force_step_n)
  printf "%-60s %10.0f %8.2f\n" "${remove:-the recorded timing}${remove:+ taken out}" "$s" "$(awk -v a="$s" -v b="$step" 'BEGIN { print a / b }')"
done
# The plain offline sim at the run's mean age (in periods).
delay=$(awk -v a="$age" 'BEGIN { printf "%.4f", a / 1000 }')
"$bin"/controller sim --law "$replay_law" --json --feedback-delay-cycles "$delay" > "$tmp"
s=$(num "$tmp" mean_abs_force_step_n)
printf "%-60s %10.0f %8.2f\n" "offline sim at $delay periods (no replay)" "$s" "$(awk -v a="$s" -v b="$step" 'BEGIN { print a / b }')"
