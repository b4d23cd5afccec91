#!/usr/bin/env bash
# What writing MCAP costs `controller sim`: the same 6 s run with and without --mcap (both write
# the CSV trace, which --mcap needs kept anyway), interleaved, N pairs; prints each pair's wall
# times and the ratio of the medians (goal: at most 1.20).
#   scripts/mcap-overhead.sh [--law LAW] [--pairs N]
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm-dc pairs=10
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --pairs) pairs=$2; shift 2 ;;
    *) echo "mcap-overhead.sh: unknown argument $1 (use --law LAW, --pairs N)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
seconds() { local t0 t1; t0=$(date +%s%N); "$@" > /dev/null; t1=$(date +%s%N); echo $(( (t1 - t0) / 1000 )); }
plain=() with=()
for i in $(seq 1 "$pairs"); do
  p=$(seconds "$bin"/controller sim --law "$law" --trace "$out/trace.csv")
  w=$(seconds "$bin"/controller sim --law "$law" --trace "$out/trace.csv" --mcap "$out/run.mcap")
  plain+=("$p") with+=("$w")
  echo "pair $i: without $((p / 1000)) ms, with --mcap $((w / 1000)) ms"
done
median() { printf '%s\n' "$@" | sort -n | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }
mp=$(median "${plain[@]}") mw=$(median "${with[@]}")
echo "median: without $((mp / 1000)) ms, with --mcap $((mw / 1000)) ms: ratio $(awk -v a="$mw" -v b="$mp" 'BEGIN { printf "%.2f", a / b }') ($(stat -c %s "$out/run.mcap") bytes of MCAP)"
