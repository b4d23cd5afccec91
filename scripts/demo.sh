#!/usr/bin/env bash
# The product's main job (README, first command): build, run the paper's scenario, print the
# Table 3 analogue next to the paper's, and say where the plots went.
#   scripts/demo.sh [--law ftsm|asstc|pid|all] [--out DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
law=all
out=out/demo
while [ $# -gt 0 ]; do
  case "$1" in
    --law) law=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "demo.sh: unknown argument $1 (use --law LAW, --out DIR)" >&2; exit 2 ;;
  esac
done
cargo build --release --locked -q -p controller -p plant-emulator
mkdir -p "$out"
echo "== paper scenario, offline closed loop at 1 kHz (controller sim --law $law)"
./target/release/controller sim --law "$law" --plot "$out/sim"
./target/release/controller sim --law "$law" --json > "$out/sim-summary.json"
echo "summary: $out/sim-summary.json"
