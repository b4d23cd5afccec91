#!/usr/bin/env bash
# The frame decoders under a long property-test run: CANopen frames (arbitrary ids, DLCs, data,
# flags), python-can datagrams (arbitrary bytes), SDO server requests (arbitrary payloads).
#   scripts/fuzz.sh [CASES=1000000]   (per decoder; no panic allowed, every decoded frame round-trips)
set -euo pipefail
cd "$(dirname "$0")/.."
cases=${1:-1000000}
start=$(date +%s)
HIL_FUZZ_CASES=$cases cargo test --release --locked -p bridge --lib -- \
  canopen::tests::decoder_never_panics python_can::tests::decoder_never_panics sdo::tests::server_answers_any_request_without_panicking
echo "fuzz: $cases cases per decoder, 3 decoders, $(( $(date +%s) - start )) s"
