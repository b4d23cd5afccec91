#!/usr/bin/env bash
# The project's test command (README "Run the tests"; .ci/run calls exactly this).
#  1. cargo test --workspace (the vcan and python-can tests are #[ignore] there: they need a CAN
#     kernel or a python-can peer, and are run explicitly below, never silently skipped)
#  2. frames both ways with a real python-can peer, and the controller against python-canopen
#     LocalNode drives (a venv made here from PyPI)
#  3. telemetry relayed over Zenoh between two network namespaces (scripts/remote-tests.sh), and
#     the parameter sweep as HyperQueue tasks against the sweep run at once
#  4. SocketCAN on vcan0 and two emulated SJA1000s for real, in a guest kernel (scripts/vcan-tests.sh)
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo test (workspace)"
# Fault tests that repeat an attempt (only on measured host-stall evidence) log it here.
export HIL_RETRY_LOG="$(pwd)/target/test-retries.log"
mkdir -p target && : > "$HIL_RETRY_LOG"
cargo test --workspace --locked 2>&1
if [ -s "$HIL_RETRY_LOG" ]; then
  echo "== repeated test attempts (host-stall evidence)"
  cat "$HIL_RETRY_LOG"
else
  echo "== no test attempt was repeated"
fi

echo "== python-can peer on the UDP multicast bus"
venv=target/pyvenv
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import can, msgpack, canopen, hyperqueue" 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q python-can msgpack canopen hyperqueue
fi
HIL_PYTHON="$(pwd)/$venv/bin/python" cargo test --locked -p bridge --test python_can -- --ignored 2>&1

echo "== python-canopen LocalNode drives (an independent CANopen stack) on the UDP multicast bus"
HIL_PYTHON="$(pwd)/$venv/bin/python" cargo test --locked -p hil-tests --test python_canopen -- --ignored --nocapture 2>&1

echo "== telemetry between hosts over Zenoh (two network namespaces)"
scripts/remote-tests.sh

echo "== the parameter sweep as HyperQueue tasks (one per grid point, then a merge) = the sweep at once"
grid=(--laws ftsm,ftsm-dc --delays 0,1 --mass-scales 0.8,1 --duration 1.5)
rm -rf target/sweep-hq
"$venv/bin/python" scripts/sweep-hq.py --workdir target/sweep-hq -- "${grid[@]}" > target/sweep-hq.log 2>&1 || { cat target/sweep-hq.log; exit 1; }
target/release/controller sweep "${grid[@]}" --csv target/sweep-direct.csv > /dev/null
cmp target/sweep-hq/sweep.csv target/sweep-direct.csv && echo "sweep-hq: $(($(wc -l < target/sweep-direct.csv) - 1)) rows, equal to the one-process sweep"

echo "== SocketCAN on vcan0 (guest kernel)"
scripts/vcan-tests.sh
