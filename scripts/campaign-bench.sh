#!/usr/bin/env bash
# How fast a campaign runs: N runs of one law's scenario on all cores (the masses of
# protocol/campaigns/nominal-20.toml, that law alone), beside `controller sim` of that law at the
# default plant step and at 0.1 ms (ten RK4 steps per period, the default before 2026-12-25),
# side by side in this minute: runs per second, the time 10 000 runs would take at that rate (the
# goal: at most 10 minutes), a run's cost inside the campaign against one sim (both cores busy),
# and the sims' ratio (what the step saves).
#   scripts/campaign-bench.sh [--law ftsm|ftsm-dc|asstc|pid] [--runs N] [--duration S]
set -euo pipefail
cd "$(dirname "$0")/.."
law=ftsm runs=400 duration=6
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --runs) runs=$2; shift 2 ;;
    --duration) duration=$2; shift 2 ;;
    *) echo "campaign-bench.sh: unknown argument $1 (use --law LAW, --runs N, --duration S)" >&2; exit 2 ;;
  esac
done
. scripts/bins.sh
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
now() { date +%s.%N; }
timed() {
  local t0; t0=$(now)
  "$@" > /dev/null 2> "$out/err" || { cat "$out/err" >&2; echo "campaign-bench.sh: '$*' failed" >&2; exit 1; }
  awk -v a="$(now)" -v b="$t0" 'BEGIN{printf "%.3f", a-b}'
}
sed "s/^laws = .*/laws = [\"$law\"]/" protocol/campaigns/nominal-20.toml > "$out/spec.toml"
sim=(sim --law "$law" --duration "$duration")
sim_default=$(timed "$bin"/controller "${sim[@]}")
sim_old=$(timed "$bin"/controller "${sim[@]}" --plant-step 1e-4)
campaign_s=$(timed "$bin"/controller campaign --spec "$out/spec.toml" --runs "$runs" --duration "$duration" --out "$out/campaign")
sim_default_after=$(timed "$bin"/controller "${sim[@]}")
rows=$(($(wc -l < "$out/campaign/runs.csv") - 1))
[ "$rows" = "$runs" ] || { echo "campaign-bench.sh: $rows rows for $runs runs" >&2; exit 1; }
awk -v n="$runs" -v c="$campaign_s" -v a="$sim_default" -v b="$sim_default_after" -v o="$sim_old" -v law="$law" -v d="$duration" -v cpus="$(nproc)" 'BEGIN {
  rate = n / c; sim = (a + b) / 2
  printf "campaign: %d runs of %s (%s s each) in %.1f s on %d CPUs: %.1f runs/s; 10 000 runs at this rate: %.1f min (goal at most 10)\n", n, law, d, c, cpus, rate, 10000 / rate / 60
  printf "controller sim: %.3f s and %.3f s at the default plant step, %.3f s at 0.1 ms: the default saves %.1fx; a run inside the campaign costs %.2fx a sim (per CPU)\n", a, b, o, o / sim, c * cpus / n / sim
}'
